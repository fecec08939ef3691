//! `sf-rssm evaluate`: scores policies (a learned run and baselines) on a list of scenarios x conditions with
//! the CARLA-style reward and the driving metrics, the analogue of the paper's Table 1.
//!
//! Every policy drives the same held-out bridge seeds in each cell (paired), through the real bridge and node in
//! lockstep. Writes `OUT/evaluation.md` (the table), `OUT/evaluation.json` (every number, with each episode),
//! `OUT/evaluation.png` (the CARLA return of each policy per cell) and `OUT/logs/`. The JSON is rewritten after
//! every cell, and a cell it already holds (same policy, episodes and seed) is not driven again, so an interrupted
//! evaluation continues.
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{Context as _, Result, anyhow, bail};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::launch::{Launcher, default_bridge};
use crate::policy::PolicyKind;
use crate::train::metrics::font_available;

/// The options of `sf-rssm evaluate`, as its command line takes them.
#[derive(Debug, Clone, clap::Args)]
pub struct EvaluateOptions {
    /// A training run (or campaign/run) whose greedy policy is scored as `learned`.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Baselines scored beside it: random, scripted (the lane keeper), zero, cruise, expert.
    #[arg(long, value_delimiter = ',', value_enum)]
    pub policies: Vec<PolicyKind>,
    /// Scenarios: a highway-env id (roundabout-v0), sumo:NETWORK (sumo:highway-ramp), or a user's SUMO file
    /// (sumo:FILE.net.xml, sumo:FILE.sumocfg).
    #[arg(long, value_delimiter = ',', required = true)]
    pub scenarios: Vec<String>,
    /// Camera conditions (default, hard_rain_noon, mid_rain_sunset, wet_cloudy_noon, wet_cloudy_sunset, variable).
    #[arg(long, value_delimiter = ',', default_value = "default")]
    pub conditions: Vec<String>,
    /// Episodes per policy and cell.
    #[arg(long, default_value_t = 10)]
    pub episodes: u32,
    #[arg(long, default_value_t = 150)]
    pub episode_steps: u32,
    /// The first bridge seed of every cell: held out from training (campaigns collect below 2,000,000).
    #[arg(long, default_value_t = 2_000_000)]
    pub seed: u64,
    /// The baselines' steering range [rad] (the learned policy has its run's); default: each scenario's
    /// (`scenario_max_steer`).
    #[arg(long)]
    pub max_steer: Option<f64>,
    /// A YAML file of bridge settings (configs/bridge/*.yaml) for every cell, e.g. the camera a learned run was
    /// trained with; the scenario, condition, seed and episode flags override it.
    #[arg(long)]
    pub bridge_config: Option<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    /// The simulator bridge to run (default: the venv's sim-bridge beside this build).
    #[arg(long, default_value_os_t = default_bridge())]
    pub bridge: PathBuf,
}

/// One policy's episodes in one cell, summarised.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Score {
    pub scenario: String,
    pub condition: String,
    pub policy: String,
    pub episodes: usize,
    /// The cell's first bridge seed.
    pub seed: u64,
    pub carla_return_mean: f64,
    /// Half the width of a normal 95% interval of the mean over episodes.
    pub carla_return_ci95: f64,
    /// The fraction of episodes that ended neither in a collision nor off the road (the goal or the time limit).
    pub crash_free: f64,
    pub mean_speed: f64,
    pub distance_m: f64,
    pub collisions_per_km: f64,
    pub offroad: usize,
    pub goal_reached: usize,
    pub carla_returns: Vec<f64>,
    /// A baseline's steering range [rad]; None for the learned policy (its run's own).
    #[serde(default)]
    pub max_steer: Option<f64>,
    /// The bridge settings file every cell ran with, as given.
    #[serde(default)]
    pub bridge_config: Option<String>,
    /// The cell's bridge summary (its episodes, one record each), relative to the evaluation's folder.
    #[serde(default)]
    pub summary: PathBuf,
}

/// The `wide_steer` model preset's steering range [rad]: curves, roundabouts and junction turns take up to about
/// 0.5 rad (a 5 m car at 0.1 rad turns on a 50 m radius).
pub const WIDE_MAX_STEER: f64 = 0.6;

/// Scenarios whose roads bend gently enough for the highway range (`DEFAULT_MAX_STEER`, 0.1 rad).
const STRAIGHT_SCENARIOS: &[&str] =
    &["highway-v0", "highway-fast-v0", "merge-v0", "exit-v0", "two-way-v0", "sumo:highway-ramp"];

/// The baselines' steering range on `scenario` where `--max-steer` does not set it: the highway range on the
/// motorways, the wide one everywhere else, a user's own SUMO network included (it may hold any junction), so that
/// no baseline is scored with its wheels held to 0.1 rad on a curved road (even the expert then leaves the track).
pub fn scenario_max_steer(scenario: &str) -> f64 {
    if STRAIGHT_SCENARIOS.contains(&scenario) { crate::vehicle::DEFAULT_MAX_STEER } else { WIDE_MAX_STEER }
}

/// The bridge flags of a scenario as `evaluate` names them.
pub fn scenario_flags(scenario: &str) -> Result<Vec<String>> {
    let flags = match scenario.strip_prefix("sumo:") {
        Some("") => bail!("scenario {scenario:?} names no SUMO network"),
        Some(file) if file.ends_with(".net.xml") || file.ends_with(".net.xml.gz") => ["--net", file],
        Some(file) if file.ends_with(".sumocfg") => ["--sumocfg", file],
        Some(network) => ["--scenario", network],
        None if scenario.is_empty() => bail!("an empty scenario"),
        None => return Ok(["--backend", "highway", "--scenario", scenario].map(String::from).to_vec()),
    };
    Ok(["--backend", "sumo"].into_iter().chain(flags).map(String::from).collect())
}

fn policy_name(kind: PolicyKind) -> String {
    clap::ValueEnum::to_possible_value(&kind).map(|v| v.get_name().to_string()).unwrap_or_default()
}

/// A score from a bridge summary's episodes.
fn score(
    scenario: &str,
    condition: &str,
    policy: &str,
    seed: u64,
    max_steer: Option<f64>,
    bridge_config: Option<String>,
    summary: &serde_json::Value,
) -> Score {
    let episodes = summary["episodes"].as_array().cloned().unwrap_or_default();
    let field = |key: &str| episodes.iter().map(|e| e[key].as_f64().unwrap_or(f64::NAN)).collect::<Vec<f64>>();
    let count = |key: &str| episodes.iter().filter(|e| e[key].as_bool() == Some(true)).count();
    let returns = field("carla_return");
    let n = returns.len().max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let variance = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let km = field("distance_m").iter().sum::<f64>() / 1000.0;
    let crashes = count("crashed");
    let clean =
        episodes.iter().filter(|e| e["crashed"].as_bool() != Some(true) && e["offroad"].as_bool() != Some(true));
    Score {
        scenario: scenario.to_string(),
        condition: condition.to_string(),
        policy: policy.to_string(),
        episodes: episodes.len(),
        seed,
        carla_return_mean: mean,
        carla_return_ci95: 1.96 * (variance / n).sqrt(),
        crash_free: clean.count() as f64 / n,
        mean_speed: field("mean_speed").iter().sum::<f64>() / n,
        distance_m: km * 1000.0 / n,
        collisions_per_km: if km > 0.0 { crashes as f64 / km } else { f64::NAN },
        offroad: count("offroad"),
        goal_reached: count("goal_reached"),
        carla_returns: returns,
        max_steer,
        bridge_config,
        summary: PathBuf::new(), // named by `evaluate`, which knows where the cell's bridge wrote it
    }
}

/// Drives every policy on every scenario x condition; writes the table, the JSON and the PNG.
pub fn evaluate(options: &EvaluateOptions, stop: &AtomicBool) -> Result<Vec<Score>> {
    // (name, node arguments, whether it is a baseline that takes the scenario's steering range)
    let mut drivers: Vec<(String, Vec<String>, bool)> = Vec::new();
    if let Some(run) = &options.checkpoint {
        if !run.join("config.yaml").is_file() {
            bail!("--checkpoint {}: not a training run (no config.yaml)", run.display());
        }
        let args = vec!["--checkpoint".into(), run.display().to_string(), "--greedy".into()];
        drivers.push(("learned".into(), args, false));
    }
    for &kind in &options.policies {
        drivers.push((policy_name(kind), vec!["--policy".to_string(), policy_name(kind)], true));
    }
    if drivers.is_empty() {
        bail!("nothing to score: give --checkpoint RUN, --policies, or both");
    }
    if options.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if !options.bridge.exists() {
        bail!("the bridge {} does not exist: run scripts/setup.sh, or pass --bridge", options.bridge.display());
    }
    if let Some(file) = &options.bridge_config
        && !file.is_file()
    {
        bail!("--bridge-config {}: no such file", file.display());
    }
    let flags = options.scenarios.iter().map(|s| scenario_flags(s)).collect::<Result<Vec<_>>>()?;
    std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;
    let json = options.out.join("evaluation.json");
    let before: Vec<Score> = match std::fs::read_to_string(&json) {
        Ok(text) => serde_json::from_str(&text).with_context(|| format!("reading {}", json.display()))?,
        Err(_) => Vec::new(),
    };
    let bridge_config = options.bridge_config.as_ref().map(|file| file.display().to_string());
    let every_bridge = bridge_config.iter().flat_map(|file| ["--config".to_string(), file.clone()]).collect();
    let launcher = Launcher::new(&options.bridge, every_bridge, options.out.join("logs"), stop)?;
    let cells = options.scenarios.len() * options.conditions.len() * drivers.len();
    let mut scores = Vec::new();
    for (scenario, scenario_flags) in options.scenarios.iter().zip(&flags) {
        for condition in &options.conditions {
            for (policy, node_args, baseline) in &drivers {
                let max_steer = baseline.then(|| options.max_steer.unwrap_or_else(|| scenario_max_steer(scenario)));
                let done = before.iter().find(|s| {
                    (&s.scenario, &s.condition, &s.policy) == (scenario, condition, policy)
                        && (s.episodes, s.seed, s.max_steer) == (options.episodes as usize, options.seed, max_steer)
                        && s.bridge_config == bridge_config
                });
                let name = format!("{}_{condition}_{policy}", file_safe(scenario));
                let summary_file = launcher.summary_file(&name);
                let summary_in_out = summary_file.strip_prefix(&options.out).unwrap_or(&summary_file).to_path_buf();
                if let Some(score) = done {
                    eprintln!(
                        "[evaluate] {}/{cells}: {policy} on {scenario}, {condition}: scored before",
                        scores.len() + 1
                    );
                    // Scores from before the field was recorded name their summary now.
                    scores.push(Score { summary: summary_in_out, ..score.clone() });
                    continue;
                }
                let steering = max_steer.map(|rad| format!(", steering within {rad} rad")).unwrap_or_default();
                eprintln!("[evaluate] {}/{cells}: {policy} on {scenario}, {condition}{steering}", scores.len() + 1);
                let mut node_args = node_args.clone();
                if let Some(rad) = max_steer {
                    node_args.extend(["--max-steer".to_string(), rad.to_string()]);
                }
                let mut bridge_args = scenario_flags.clone();
                bridge_args.extend(
                    [
                        "--condition",
                        condition,
                        "--episode-steps",
                        &options.episode_steps.to_string(),
                        "--seed",
                        &options.seed.to_string(),
                        "--max-episodes",
                        &options.episodes.to_string(),
                    ]
                    .map(String::from),
                );
                let summary = launcher.drive(&name, &node_args, &bridge_args)?;
                let cell = score(scenario, condition, policy, options.seed, max_steer, bridge_config.clone(), &summary);
                scores.push(Score { summary: summary_in_out, ..cell });
                std::fs::write(&json, serde_json::to_string_pretty(&scores)?)?;
            }
        }
    }
    std::fs::write(&json, serde_json::to_string_pretty(&scores)?)?;
    std::fs::write(options.out.join("evaluation.md"), format_table(&scores))?;
    plot(&scores, &options.out.join("evaluation.png"))?;
    Ok(scores)
}

/// A scenario as part of a file name (a SUMO file's path becomes its name).
fn file_safe(scenario: &str) -> String {
    let name = Path::new(scenario.strip_prefix("sumo:").unwrap_or(scenario))
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' }).collect()
}

/// The Markdown table: one row per scenario, condition and policy.
pub fn format_table(scores: &[Score]) -> String {
    let mut text = String::from(
        "| scenario | condition | policy | episodes | CARLA return [95% CI] | crash-free | speed m/s | distance m | \
         collisions/km | off road | goal |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in scores {
        let _ = writeln!(
            text,
            "| {} | {} | {} | {} | {:.1} [{:.1}, {:.1}] | {:.0}% | {:.1} | {:.0} | {:.2} | {} | {} |",
            s.scenario,
            s.condition,
            s.policy,
            s.episodes,
            s.carla_return_mean,
            s.carla_return_mean - s.carla_return_ci95,
            s.carla_return_mean + s.carla_return_ci95,
            100.0 * s.crash_free,
            s.mean_speed,
            s.distance_m,
            s.collisions_per_km,
            s.offroad,
            s.goal_reached
        );
    }
    text
}

/// One panel per scenario x condition, a bar per policy (its mean CARLA return, with the 95% interval).
fn plot(scores: &[Score], png: &Path) -> Result<()> {
    let mut cells: Vec<(String, Vec<&Score>)> = Vec::new();
    for s in scores {
        let cell = format!("{} / {}", s.scenario, s.condition);
        match cells.iter_mut().find(|(name, _)| *name == cell) {
            Some((_, list)) => list.push(s),
            None => cells.push((cell, vec![s])),
        }
    }
    let with_text = font_available();
    let cols = 3.min(cells.len()).max(1);
    let rows = cells.len().div_ceil(cols);
    let root = BitMapBackend::new(png, (360 * cols as u32, 260 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
    for (area, (cell, list)) in root.split_evenly((rows, cols)).iter().zip(&cells) {
        let hi = list.iter().map(|s| s.carla_return_mean + s.carla_return_ci95).fold(0.0, f64::max);
        let lo = list.iter().map(|s| s.carla_return_mean - s.carla_return_ci95).fold(0.0, f64::min);
        let pad = ((hi - lo) * 0.05).max(1.0);
        let mut builder = ChartBuilder::on(area);
        builder.margin(8).x_label_area_size(if with_text { 24 } else { 0 }).y_label_area_size(if with_text {
            48
        } else {
            0
        });
        if with_text {
            builder.caption(cell, ("sans-serif", 14));
        }
        let mut chart = builder
            .build_cartesian_2d(0.0..list.len() as f64, (lo - pad)..(hi + pad))
            .map_err(|e| anyhow!("plot: {e}"))?;
        if with_text {
            let names: Vec<&str> = list.iter().map(|s| s.policy.as_str()).collect();
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(list.len() * 2 + 1)
                .x_label_formatter(&|x| {
                    let i = x.floor() as usize;
                    if (x - i as f64 - 0.5).abs() < 0.01 {
                        names.get(i).unwrap_or(&"").to_string()
                    } else {
                        String::new()
                    }
                })
                .y_labels(5)
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(|e| anyhow!("plot: {e}"))?;
        }
        for (i, s) in list.iter().enumerate() {
            let (x0, x1) = (i as f64 + 0.15, i as f64 + 0.85);
            let colour = Palette99::pick(i).mix(0.8);
            chart
                .draw_series([Rectangle::new([(x0, 0.0), (x1, s.carla_return_mean)], colour.filled())])
                .map_err(|e| anyhow!("plot: {e}"))?;
            let (a, b) = (s.carla_return_mean - s.carla_return_ci95, s.carla_return_mean + s.carla_return_ci95);
            chart
                .draw_series([PathElement::new([(i as f64 + 0.5, a), (i as f64 + 0.5, b)], BLACK)])
                .map_err(|e| anyhow!("plot: {e}"))?;
        }
    }
    root.present().map_err(|e| anyhow!("writing {}: {e}", png.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenarios_name_their_backend_and_file() {
        let f = |s: &str| scenario_flags(s).unwrap().join(" ");
        assert_eq!(f("roundabout-v0"), "--backend highway --scenario roundabout-v0");
        assert_eq!(f("sumo:highway-ramp"), "--backend sumo --scenario highway-ramp");
        assert_eq!(f("sumo:/x/spider.net.xml"), "--backend sumo --net /x/spider.net.xml");
        assert_eq!(f("sumo:city.sumocfg"), "--backend sumo --sumocfg city.sumocfg");
        assert!(scenario_flags("sumo:").is_err() && scenario_flags("").is_err());
    }

    #[test]
    fn curved_scenarios_and_user_networks_get_the_wide_steering_range() {
        for curved in ["racetrack-v0", "roundabout-v0", "intersection-v0", "sumo:urban-grid", "sumo:/x/city.net.xml"] {
            assert_eq!(scenario_max_steer(curved), WIDE_MAX_STEER, "{curved}");
        }
        assert_eq!(scenario_max_steer("highway-fast-v0"), crate::vehicle::DEFAULT_MAX_STEER);
        let (_, preset) = crate::config::PRESETS.iter().find(|(name, _)| *name == "wide_steer").unwrap();
        let preset: serde_yaml::Value = serde_yaml::from_str(preset).unwrap();
        assert_eq!(preset["action"]["max_steer"].as_f64(), Some(WIDE_MAX_STEER), "the wide_steer preset's range");
    }

    #[test]
    fn a_score_counts_crashes_per_km_and_the_interval_of_the_mean() {
        let summary = serde_json::json!({"episodes": [
            {"carla_return": 10.0, "distance_m": 500.0, "mean_speed": 10.0, "crashed": true, "offroad": false},
            {"carla_return": 30.0, "distance_m": 1500.0, "mean_speed": 20.0, "crashed": false, "offroad": true,
             "goal_reached": false},
        ]});
        let s = score("a", "default", "scripted", 7, None, None, &summary);
        assert_eq!((s.episodes, s.offroad, s.goal_reached), (2, 1, 0));
        assert!((s.carla_return_mean - 20.0).abs() < 1e-9 && s.crash_free == 0.0, "one crash, one off the road");
        assert!((s.collisions_per_km - 0.5).abs() < 1e-9 && (s.distance_m - 1000.0).abs() < 1e-9);
        // sample std of {10, 30} is 14.14; 1.96 x 14.14 / sqrt(2) = 19.6
        assert!((s.carla_return_ci95 - 19.6).abs() < 1e-6, "{}", s.carla_return_ci95);
        assert!((s.mean_speed - 15.0).abs() < 1e-9);
    }

    #[test]
    fn the_table_has_a_row_per_score() {
        let summary = serde_json::json!({"episodes": [{"carla_return": 5.0, "distance_m": 100.0, "mean_speed": 8.0}]});
        let table = format_table(&[
            score("a", "default", "random", 0, None, None, &summary),
            score("b", "fog", "zero", 0, None, None, &summary),
        ]);
        assert_eq!(table.lines().count(), 4);
        assert!(table.contains("| b | fog | zero | 1 | 5.0 [5.0, 5.0] | 100% | 8.0 | 100 |"), "{table}");
    }
}
