//! A training run's folder: the resolved config, the latest weights and optimiser state, numbered snapshots, metrics.
//!
//! ```text
//! RUN/config.yaml             the resolved config (the node reads model sizes from here)
//! RUN/model.safetensors       latest weights        RUN/optimizer.safetensors  Adam moments and step
//! RUN/progress.json           step count, bags      RUN/checkpoints/model_NNNNNNN.safetensors
//! RUN/metrics.jsonl           one line per log step RUN/losses.png             the loss curves
//! ```
//! A checkpoint is committed by progress.json: its files are written in full first, as `.pending-STEP-NAME` beside
//! their places, then progress.json is replaced, then they are renamed into place ([`save`]). So a trainer killed
//! at any moment leaves the old checkpoint or the new one, never a torn or mixed one ([`recover`] finishes or drops
//! what it left), and a reader ([`load_run`], the node's hot reload) takes the committed step's files.
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use tch::Device;
use tch::nn::VarStore;

use crate::config::Config;
use crate::model::behavior::{Behavior, BehaviorState};
use crate::model::world_model::WorldModel;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Progress {
    pub step: u64,
    pub bags: Vec<String>,
    /// Return normalisation and curiosity maxima of behaviour learning, when it runs.
    #[serde(default)]
    pub behavior: Option<BehaviorState>,
    /// Environment steps in the training data (the t of the curiosity decay).
    #[serde(default)]
    pub env_steps: u64,
}

#[derive(Debug, Clone)]
pub struct RunDir(pub PathBuf);

impl RunDir {
    pub fn config(&self) -> PathBuf {
        self.0.join("config.yaml")
    }
    pub fn model(&self) -> PathBuf {
        self.0.join("model.safetensors")
    }
    /// The Adam state of one network: `optimizer.safetensors` (world model), `optimizer_actor...`, ...
    pub fn optimizer(&self, network: &str) -> PathBuf {
        match network {
            "world_model" => self.0.join("optimizer.safetensors"),
            other => self.0.join(format!("optimizer_{other}.safetensors")),
        }
    }
    pub fn progress(&self) -> PathBuf {
        self.0.join("progress.json")
    }
    pub fn metrics(&self) -> PathBuf {
        self.0.join("metrics.jsonl")
    }
    pub fn plot(&self) -> PathBuf {
        self.0.join("losses.png")
    }
    pub fn snapshot(&self, step: u64) -> PathBuf {
        self.0.join("checkpoints").join(format!("model_{step:07}.safetensors"))
    }

    /// Where `file` of the checkpoint at `step` waits, written in full, until the step is committed and the file
    /// renamed into place. The name keeps the extension: tch picks the weight format from it.
    fn pending(&self, file: &Path, step: u64) -> PathBuf {
        let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        file.with_file_name(format!("{PENDING}{step}-{name}"))
    }

    /// `file` as of the committed `step`: its pending copy while the trainer has not renamed it into place yet.
    fn committed(&self, file: &Path, step: u64) -> PathBuf {
        Some(self.pending(file, step)).filter(|p| p.is_file()).unwrap_or_else(|| file.to_path_buf())
    }

    /// A model id for diagnostics and bags: the run folder's name and the step.
    pub fn model_id(&self, step: u64) -> String {
        let name = self.0.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        format!("{name}@{step}")
    }
}

const PENDING: &str = ".pending-";

/// Writes a file through `write`, then flushes it to disk.
fn write_flushed(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    write(path)?;
    std::fs::File::open(path).and_then(|f| f.sync_all()).with_context(|| format!("flushing {}", path.display()))
}

fn flush_folder(folder: &Path) -> Result<()> {
    std::fs::File::open(folder).and_then(|f| f.sync_all()).with_context(|| format!("flushing {}", folder.display()))
}

/// Writes through a temporary file in the same folder, flushed to disk, then renames it over `path` and flushes
/// the folder: a killed trainer or a power cut leaves the old file or the new one, never a torn one.
fn atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".tmp-{name}"));
    write_flushed(&tmp, write)?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    flush_folder(path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")))
}

/// An optimiser whose state a run keeps beside the weights.
pub trait OptimizerState {
    fn save(&self, path: &Path) -> Result<()>;
}

/// Saves config, weights, each named optimiser and the progress as one checkpoint at `progress.step`; `snapshot`
/// also keeps a numbered copy of the weights. See the module's notes for how it survives a kill.
pub fn save(
    run: &RunDir,
    vs: &VarStore,
    optimizers: &[(&str, &dyn OptimizerState)],
    config: &Config,
    progress: &Progress,
    snapshot: bool,
) -> Result<()> {
    std::fs::create_dir_all(run.0.join("checkpoints")).with_context(|| format!("creating {}", run.0.display()))?;
    let step = progress.step;
    write_flushed(&run.pending(&run.config(), step), |p| {
        std::fs::write(p, config.to_yaml()?).with_context(|| p.display().to_string())
    })?;
    let model = run.pending(&run.model(), step);
    write_flushed(&model, |p| vs.save(p).map_err(|e| anyhow!("{}: {e}", p.display())))?;
    for (network, adam) in optimizers {
        write_flushed(&run.pending(&run.optimizer(network), step), |p| adam.save(p))?;
    }
    if snapshot {
        write_flushed(&run.pending(&run.snapshot(step), step), |p| {
            std::fs::copy(&model, p).map(drop).with_context(|| format!("writing the snapshot {}", p.display()))
        })?;
        flush_folder(&run.0.join("checkpoints"))?;
    }
    flush_folder(&run.0)?;
    atomically(&run.progress(), |p| {
        std::fs::write(p, serde_json::to_string_pretty(progress)?).with_context(|| p.display().to_string())
    })?;
    settle(run, step).map(drop)
}

/// Finishes or drops a checkpoint that a killed trainer left half-saved: the pending files of the committed step
/// (progress.json's) are renamed into place, those of a step never committed are removed. Returns how many of each.
pub fn recover(run: &RunDir) -> Result<(usize, usize)> {
    settle(run, load_progress(run)?.step)
}

/// Renames the pending files of `step` into place and removes every other pending or temporary file (of a kill);
/// returns how many pending files it renamed and how many it removed.
fn settle(run: &RunDir, step: u64) -> Result<(usize, usize)> {
    let (mut renamed, mut dropped) = (0, 0);
    for folder in [run.0.clone(), run.0.join("checkpoints")] {
        let Ok(entries) = std::fs::read_dir(&folder) else { continue };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let ours = format!("{PENDING}{step}-");
            if let Some(target) = name.strip_prefix(&ours) {
                let to = folder.join(target);
                std::fs::rename(entry.path(), &to)
                    .with_context(|| format!("renaming {} to {}", entry.path().display(), to.display()))?;
                renamed += 1;
            } else if name.starts_with(PENDING) || name.starts_with(".tmp-") {
                std::fs::remove_file(entry.path()).with_context(|| format!("removing {}", entry.path().display()))?;
                dropped += usize::from(name.starts_with(PENDING));
            }
        }
        flush_folder(&folder)?;
    }
    Ok((renamed, dropped))
}

pub fn load_progress(run: &RunDir) -> Result<Progress> {
    let text =
        std::fs::read_to_string(run.progress()).with_context(|| format!("{}: not a run folder", run.0.display()))?;
    serde_json::from_str(&text).map_err(|e| anyhow!("{}: corrupt progress: {e}", run.progress().display()))
}

/// Why a weights file cannot be loaded into a model.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{}: no such checkpoint", .0.display())]
    Missing(PathBuf),
    #[error("{}: not a safetensors checkpoint: {detail}", path.display())]
    NotSafetensors { path: PathBuf, detail: String },
    #[error("{}: checkpoint does not match the config: {count} parameters missing (first: {first})", path.display())]
    MissingParameters { path: PathBuf, count: usize, first: String },
    #[error(
        "{}: saved before the dynamics cell embedded the latent and the action apart (fast.input, not \
         fast.stoch_input and fast.action_input): train the run again with this version",
        path.display()
    )]
    JointCellInput { path: PathBuf },
    #[error("{}: checkpoint does not match the config: {name} is {file:?} in the file, {model:?} in the model", path.display())]
    WrongShape { path: PathBuf, name: String, file: Vec<i64>, model: Vec<i64> },
}

/// Loads weights into a model built from `config`, with a clear error when the file does not fit it.
pub fn load_weights(vs: &mut VarStore, path: &Path) -> Result<(), CheckpointError> {
    load_weights_except(vs, path, |_| false).map(|_| ())
}

/// Like [`load_weights`], but variables that `may_be_missing` accepts may be absent from the file: they keep
/// their initial values and their names are returned.
pub fn load_weights_except(
    vs: &mut VarStore,
    path: &Path,
    may_be_missing: impl Fn(&str) -> bool,
) -> Result<Vec<String>, CheckpointError> {
    if !path.is_file() {
        return Err(CheckpointError::Missing(path.to_path_buf()));
    }
    let saved = tch::Tensor::read_safetensors(path)
        .map_err(|e| CheckpointError::NotSafetensors { path: path.to_path_buf(), detail: e.to_string() })?;
    let saved: std::collections::HashMap<String, tch::Tensor> = saved.into_iter().collect();
    let mut vars: Vec<(String, tch::Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let (allowed, missing): (Vec<&String>, Vec<&String>) =
        vars.iter().map(|(n, _)| n).filter(|n| !saved.contains_key(*n)).partition(|n| may_be_missing(n));
    if let Some(first) = missing.first() {
        if saved.contains_key("fast.input.linear.weight") {
            return Err(CheckpointError::JointCellInput { path: path.to_path_buf() });
        }
        return Err(CheckpointError::MissingParameters {
            path: path.to_path_buf(),
            count: missing.len(),
            first: first.to_string(),
        });
    }
    let kept: Vec<String> = allowed.into_iter().cloned().collect();
    for (name, var) in vars.iter_mut() {
        let Some(value) = saved.get(name.as_str()) else { continue };
        if value.size() != var.size() {
            return Err(CheckpointError::WrongShape {
                path: path.to_path_buf(),
                name: name.clone(),
                file: value.size(),
                model: var.size(),
            });
        }
        tch::no_grad(|| var.copy_(value));
    }
    Ok(kept)
}

/// A trained world model read back from a run folder (or a snapshot file inside one), on `device`.
pub struct LoadedModel {
    pub config: Config,
    pub vs: VarStore,
    pub model: WorldModel,
    /// The actor and critics, when the run learned behaviour.
    pub behavior: Option<Behavior>,
    pub progress: Progress,
    pub id: String,
}

pub fn load_run(path: &Path, device: Device) -> Result<LoadedModel> {
    let run = if path.is_dir() {
        RunDir(path.to_path_buf())
    } else {
        let run_dir = path
            .parent()
            .and_then(Path::parent)
            .ok_or_else(|| anyhow!("{}: not inside a run folder", path.display()))?;
        RunDir(run_dir.to_path_buf())
    };
    let snapshot = (!path.is_dir()).then_some(path);
    // The trainer may rename a pending file into place between finding it and reading it: then read again.
    load_committed(&run, snapshot, device).or_else(|_| load_committed(&run, snapshot, device))
}

/// The run's committed checkpoint (or one of its snapshots).
fn load_committed(run: &RunDir, snapshot: Option<&Path>, device: Device) -> Result<LoadedModel> {
    let progress = load_progress(run)?;
    let config = Config::from_yaml_file(&run.committed(&run.config(), progress.step))?;
    let weights = snapshot.map_or_else(|| run.committed(&run.model(), progress.step), Path::to_path_buf);
    // A config that asks for far more than the weights file holds is not this run's: refuse it before building
    // a model of that size (float32 weights, the estimate within a fifth, slack for the file's header).
    let file_bytes = std::fs::metadata(&weights).map(|m| m.len()).unwrap_or(0) as f64;
    let parameters = config.model.approximate_parameters();
    if parameters * 4.0 > 2.0 * file_bytes + 1e6 {
        bail!(
            "{}: the config asks for about {parameters:.1e} parameters, {} holds at most {:.1e}",
            run.config().display(),
            weights.display(),
            file_bytes / 4.0
        );
    }
    let mut vs = VarStore::new(device);
    let model = WorldModel::new(&vs.root(), &config.model);
    let behavior = config.behavior.enabled.then(|| Behavior::new(&vs.root(), &config.model, &config.behavior));
    load_weights(&mut vs, &weights)?;
    // A snapshot is labelled with its own step (model_NNNNNNN), not the run's latest.
    let step = if snapshot.is_none() { Some(progress.step) } else { snapshot_step(&weights) };
    let id = step.map_or_else(|| format!("{}", weights.display()), |step| run.model_id(step));
    Ok(LoadedModel { id, config, vs, model, behavior, progress })
}

/// The step of a snapshot file `model_NNNNNNN.safetensors`.
fn snapshot_step(path: &Path) -> Option<u64> {
    path.file_stem()?.to_str()?.strip_prefix("model_")?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::VarStore;

    fn progress(step: u64) -> Progress {
        Progress { step, bags: vec![], behavior: None, env_steps: 0 }
    }

    fn first_weight(model: &LoadedModel) -> f64 {
        let vars = model.vs.variables();
        let name = vars.keys().min().expect("a variable");
        vars[name].flatten(0, -1).double_value(&[0])
    }

    /// A trainer killed after committing step 2 (progress.json says 2) but before renaming its files, with a
    /// step 3 begun: readers take step 2's pending weights, `recover` moves them into place and drops step 3's.
    #[test]
    fn a_save_killed_between_commit_and_renames_is_read_and_finished_as_committed() {
        let _rng = crate::test_support::hold_rng();
        let dir = tempfile::tempdir().expect("a temp dir");
        let run = RunDir(dir.path().to_path_buf());
        let config = Config::resolve(&["debug".to_string()], &[]).expect("the debug preset");
        let vs = VarStore::new(Device::Cpu);
        let _model = WorldModel::new(&vs.root(), &config.model);
        let _behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
        let set_all =
            |value: f64| tch::no_grad(|| vs.variables().values().for_each(|t| drop(t.shallow_clone().fill_(value))));
        set_all(1.0);
        save(&run, &vs, &[], &config, &progress(1), true).expect("saved");
        assert!(run.snapshot(1).is_file() && !run.pending(&run.model(), 1).exists());
        set_all(2.0);
        vs.save(run.pending(&run.model(), 2)).expect("step 2's weights");
        std::fs::copy(run.config(), run.pending(&run.config(), 2)).expect("step 2's config");
        atomically(&run.progress(), |p| Ok(std::fs::write(p, serde_json::to_string(&progress(2))?)?)).expect("commit");
        set_all(3.0);
        vs.save(run.pending(&run.model(), 3)).expect("step 3's weights, never committed");

        let loaded = load_run(dir.path(), Device::Cpu).expect("loads");
        assert_eq!((first_weight(&loaded), loaded.id.ends_with("@2")), (2.0, true));
        assert_eq!(recover(&run).expect("recovers"), (2, 1));
        assert!(
            std::fs::read_dir(dir.path())
                .expect("listed")
                .flatten()
                .all(|e| !e.file_name().to_string_lossy().starts_with('.'))
        );
        assert_eq!(first_weight(&load_run(dir.path(), Device::Cpu).expect("loads")), 2.0);
        let snapshot = load_run(&run.snapshot(1), Device::Cpu).expect("the snapshot loads");
        assert_eq!((first_weight(&snapshot), snapshot.id.ends_with("@1")), (1.0, true));
    }

    #[test]
    fn a_snapshot_is_labelled_with_its_own_step() {
        let run = RunDir(PathBuf::from("runs/r7"));
        assert_eq!(snapshot_step(&run.snapshot(500)), Some(500));
        assert_eq!(snapshot_step(&run.model()), None);
        assert_eq!(run.model_id(500), "r7@500");
    }
}
