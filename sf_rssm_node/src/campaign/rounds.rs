//! The campaign's table of rounds: one `RoundResult` per evaluated round, scored from the bridge's summary of
//! its greedy episodes, kept in `rounds.csv` (read back to resume), drawn into `rounds.png` and shown as markdown.
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context as _, Result, anyhow, bail};

use crate::train::metrics::{self, MetricsLog};

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RoundResult {
    pub round: u32,
    /// What collected this round's data: `random`, `scripted+noise0.3`, `prefill:N files`, `learned`, ...
    pub collector: String,
    pub env_steps: u64,
    pub train_steps: u64,
    pub model: String,
    pub episodes: usize,
    /// The bridge's configured reward.
    pub return_mean: f64,
    pub return_std: f64,
    pub length_mean: f64,
    /// Episodes that ended in a collision or off the road.
    pub crashes: usize,
    /// The CARLA-style return, whatever reward the bridge trained with.
    pub carla_return_mean: f64,
    pub distance_mean_m: f64,
    pub speed_mean: f64,
    /// Wall-clock seconds of the campaign so far (collection, training and evaluation).
    pub wall_s: f64,
}

pub(super) fn read_rounds(path: &Path) -> Result<Vec<RoundResult>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    if lines.next() != Some(CSV_HEADER) {
        bail!(
            "{}: written by another version of sf-rssm (its header differs); move it away to start over",
            path.display()
        );
    }
    lines.filter(|l| !l.trim().is_empty()).map(parse_row).collect()
}

const CSV_HEADER: &str = "round,collector,env_steps,train_steps,model,episodes,return_mean,return_std,length_mean,crashes,\
carla_return_mean,distance_mean_m,speed_mean,wall_s";

fn parse_row(line: &str) -> Result<RoundResult> {
    let f: Vec<&str> = line.split(',').collect();
    let bad = || anyhow!("rounds.csv: bad row {line:?}");
    if f.len() != 14 {
        return Err(bad());
    }
    let number = |i: usize| f[i].parse::<f64>().map_err(|_| bad());
    Ok(RoundResult {
        round: f[0].parse().map_err(|_| bad())?,
        collector: f[1].to_string(),
        env_steps: f[2].parse().map_err(|_| bad())?,
        train_steps: f[3].parse().map_err(|_| bad())?,
        model: f[4].to_string(),
        episodes: f[5].parse().map_err(|_| bad())?,
        return_mean: number(6)?,
        return_std: number(7)?,
        length_mean: number(8)?,
        crashes: f[9].parse().map_err(|_| bad())?,
        carla_return_mean: number(10)?,
        distance_mean_m: number(11)?,
        speed_mean: number(12)?,
        wall_s: number(13)?,
    })
}

impl RoundResult {
    /// The row's fields in `CSV_HEADER`'s order, as the CSV and the summary table show them.
    fn fields(&self) -> [String; 14] {
        [
            self.round.to_string(),
            self.collector.clone(),
            self.env_steps.to_string(),
            self.train_steps.to_string(),
            self.model.clone(),
            self.episodes.to_string(),
            format!("{:.4}", self.return_mean),
            format!("{:.4}", self.return_std),
            format!("{:.2}", self.length_mean),
            self.crashes.to_string(),
            format!("{:.4}", self.carla_return_mean),
            format!("{:.2}", self.distance_mean_m),
            format!("{:.3}", self.speed_mean),
            format!("{:.1}", self.wall_s),
        ]
    }
}

pub(super) fn write_rounds(path: &Path, rounds: &[RoundResult]) -> Result<()> {
    let mut text = format!("{CSV_HEADER}\n");
    for r in rounds {
        let _ = writeln!(text, "{}", r.fields().join(","));
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// One evaluation's episodes, from a bridge summary.
pub(super) struct Evaluation {
    pub(super) returns: Vec<f64>,
    pub(super) lengths: Vec<f64>,
    pub(super) crashes: usize,
    pub(super) carla_returns: Vec<f64>,
    pub(super) distances: Vec<f64>,
    pub(super) speeds: Vec<f64>,
}

pub(super) fn evaluation(summary: &serde_json::Value) -> Evaluation {
    let episodes = summary["episodes"].as_array().cloned().unwrap_or_default();
    let field = |key: &str| episodes.iter().filter_map(|e| e[key].as_f64()).collect::<Vec<f64>>();
    Evaluation {
        returns: field("episode_return"),
        lengths: field("length"),
        // Ended early, but not at the scenario's goal (an intersection's exit, the end of a SUMO route).
        crashes: episodes
            .iter()
            .filter(|e| e["terminated"].as_bool() == Some(true) && e["goal_reached"].as_bool() != Some(true))
            .count(),
        carla_returns: field("carla_return"),
        distances: field("distance_m"),
        speeds: field("mean_speed"),
    }
}

pub(super) fn mean_std(x: &[f64]) -> (f64, f64) {
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64;
    (mean, var.sqrt())
}

pub(super) fn plot_rounds(out: &Path, rounds: &[RoundResult]) -> Result<()> {
    let series = out.join("logs").join("rounds.jsonl");
    let _ = std::fs::remove_file(&series);
    let mut log = MetricsLog::open(&series)?;
    for r in rounds {
        let values = [
            ("eval_return".to_string(), r.return_mean),
            ("eval_length".to_string(), r.length_mean),
            ("env_steps".to_string(), r.env_steps as f64),
        ];
        log.write(r.round as u64, &values.into_iter().collect())?;
    }
    metrics::plot(&series, &out.join("rounds.png"), &["eval_return", "eval_length", "env_steps"])
}

/// The summary table of a campaign, in markdown: the CSV's columns.
pub fn format_rounds(rounds: &[RoundResult]) -> String {
    let columns: Vec<&str> = CSV_HEADER.split(',').collect();
    let mut out = format!("| {} |\n|{}\n", columns.join(" | "), "---|".repeat(columns.len()));
    for r in rounds {
        let _ = writeln!(out, "| {} |", r.fields().join(" | "));
    }
    out
}
