//! A training run's folder: the resolved config, the latest weights and optimiser state, numbered snapshots, metrics.
//!
//! ```text
//! RUN/config.yaml             the resolved config (the node reads model sizes from here)
//! RUN/model.safetensors       latest weights        RUN/optimizer.safetensors  Adam moments and step
//! RUN/progress.json           step count, bags      RUN/checkpoints/model_NNNNNNN.safetensors
//! RUN/metrics.jsonl           one line per log step RUN/losses.png             the loss curves
//! ```
//! Files are written to a temporary name and renamed, so a killed trainer never leaves a half checkpoint.
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, anyhow};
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

    /// A model id for diagnostics and bags: the run folder's name and the step.
    pub fn model_id(&self, step: u64) -> String {
        let name = self.0.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        format!("{name}@{step}")
    }
}

/// Writes through a temporary file in the same folder, flushed to disk, then renames it over `path` and flushes
/// the folder: a killed trainer or a power cut leaves the old file or the new one, never a torn one. The temporary
/// name keeps the extension: tch picks the weight format from it.
fn atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".tmp-{name}"));
    write(&tmp)?;
    std::fs::File::open(&tmp).and_then(|f| f.sync_all()).with_context(|| format!("flushing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    if let Some(folder) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::File::open(folder)
            .and_then(|f| f.sync_all())
            .with_context(|| format!("flushing {}", folder.display()))?;
    }
    Ok(())
}

/// An optimiser whose state a run keeps beside the weights.
pub trait OptimizerState {
    fn save(&self, path: &Path) -> Result<()>;
}

/// Saves config, weights, each named optimiser and the progress; `snapshot` also keeps a numbered copy.
pub fn save(
    run: &RunDir,
    vs: &VarStore,
    optimizers: &[(&str, &dyn OptimizerState)],
    config: &Config,
    progress: &Progress,
    snapshot: bool,
) -> Result<()> {
    std::fs::create_dir_all(run.0.join("checkpoints")).with_context(|| format!("creating {}", run.0.display()))?;
    atomically(&run.config(), |p| std::fs::write(p, config.to_yaml()?).with_context(|| p.display().to_string()))?;
    atomically(&run.model(), |p| vs.save(p).map_err(|e| anyhow!("{}: {e}", p.display())))?;
    for (network, adam) in optimizers {
        atomically(&run.optimizer(network), |p| adam.save(p))?;
    }
    atomically(&run.progress(), |p| {
        std::fs::write(p, serde_json::to_string_pretty(progress)?).with_context(|| p.display().to_string())
    })?;
    if snapshot {
        std::fs::copy(run.model(), run.snapshot(progress.step)).context("writing the snapshot")?;
    }
    Ok(())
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
    let (run, weights) = if path.is_dir() {
        (RunDir(path.to_path_buf()), RunDir(path.to_path_buf()).model())
    } else {
        let run_dir = path
            .parent()
            .and_then(Path::parent)
            .ok_or_else(|| anyhow!("{}: not inside a run folder", path.display()))?;
        (RunDir(run_dir.to_path_buf()), path.to_path_buf())
    };
    let config = Config::from_yaml_file(&run.config())?;
    let mut vs = VarStore::new(device);
    let model = WorldModel::new(&vs.root(), &config.model);
    let behavior = config.behavior.enabled.then(|| Behavior::new(&vs.root(), &config.model, &config.behavior));
    load_weights(&mut vs, &weights)?;
    let progress = load_progress(&run)?;
    // A snapshot is labelled with its own step (model_NNNNNNN), not the run's latest.
    let step = if path.is_dir() { Some(progress.step) } else { snapshot_step(&weights) };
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

    #[test]
    fn a_snapshot_is_labelled_with_its_own_step() {
        let run = RunDir(PathBuf::from("runs/r7"));
        assert_eq!(snapshot_step(&run.snapshot(500)), Some(500));
        assert_eq!(snapshot_step(&run.model()), None);
        assert_eq!(run.model_id(500), "r7@500");
    }
}
