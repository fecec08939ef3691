//! `sf-rssm eval-wm`: open-loop prediction on held-out bags, the paper's Figure 3 quantities.
//!
//! For each evaluation window (C context steps then H steps inside one episode), the fast branch's posterior
//! runs over the context, then its prior imagines H steps driven by the recorded actions. Reported: per-pixel
//! squared image error (pixels in [0, 1]) at horizons 1, 5, 15 and 50, the reward error over the horizon, and
//! the mean prior-posterior KL of the fast branch over the whole window (posterior throughout).
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use tch::{Device, Kind, Tensor};

use crate::data::dataset::Dataset;
use crate::model::dists::categorical_kl;
use crate::run::load_run;

pub const HORIZONS: [usize; 4] = [1, 5, 15, 50];

#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub checkpoint: PathBuf,
    pub bags: Vec<PathBuf>,
    pub context: usize,
    pub horizon: usize,
    pub windows: usize,
    pub out: PathBuf,
    pub device: Device,
    pub role: String,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub model: String,
    pub windows: usize,
    pub context: usize,
    pub horizon: usize,
    /// (horizon, mean squared error per pixel) for each reported horizon within `horizon`.
    pub image_mse: Vec<(usize, f64)>,
    pub reward_abs_error: f64,
    pub kl_prior_posterior: f64,
}

/// Starts of windows of `length` steps that stay inside one episode, spread evenly, at most `count`.
pub fn window_starts(dataset: &Dataset, length: usize, count: usize) -> Vec<usize> {
    let first = &dataset.steps.is_first;
    let valid: Vec<usize> = (0..dataset.len().saturating_sub(length - 1))
        .filter(|&s| !first[s + 1..s + length].iter().any(|f| *f))
        .collect();
    if valid.len() <= count {
        return valid;
    }
    (0..count).map(|i| valid[i * valid.len() / count]).collect()
}

pub fn evaluate(options: &EvalOptions) -> Result<EvalReport> {
    let loaded = load_run(&options.checkpoint, options.device)?;
    let (model, config) = (&loaded.model, &loaded.config);
    let size = config.model.image_size as u32;
    let dataset = Dataset::load(&options.bags, &options.role, Some((size, size)))?;
    let length = options.context + options.horizon;
    let starts = window_starts(&dataset, length, options.windows);
    if starts.is_empty() {
        bail!(
            "no episode in the bags is {length} steps long (context {} + horizon {})",
            options.context,
            options.horizon
        );
    }
    let batch = dataset.windows(&starts, length).to_tensors(dataset.height, dataset.width, options.device);
    let (c, h) = (options.context as i64, options.horizon as i64);
    let report = tch::no_grad(|| -> Result<EvalReport> {
        // KL over the whole window with the posterior.
        let full = model.observe_batch(&batch, false);
        let kl = categorical_kl(&full.fast_posterior, &full.fast_prior).mean(Kind::Float).double_value(&[]);
        // Open loop: posterior over the context, then the prior with the recorded actions.
        let context = model.observe_batch(&batch.narrow(0, c), false);
        let mut state = context.last;
        let mut predicted_frames = Vec::new();
        let mut rewards = Vec::new();
        for i in 0..h {
            state = model.rssm.imagine_step(&state, &batch.actions.select(1, c - 1 + i), false);
            let features = state.fast.features();
            predicted_frames.push(model.decode(&features));
            rewards.push(model.reward_mean(&features));
        }
        let predicted = Tensor::stack(&predicted_frames, 1); // [b, h, 64, 64, 3] in [0, 1]
        let real = batch.images.narrow(1, c, h).to_kind(Kind::Float) / 255.0;
        let mse = (&predicted - &real).square().mean_dim([0, 2, 3, 4].as_slice(), false, Kind::Float); // [h]
        let image_mse = HORIZONS
            .iter()
            .filter(|&&k| k <= options.horizon)
            .map(|&k| (k, mse.double_value(&[k as i64 - 1])))
            .collect();
        let reward_error =
            (Tensor::stack(&rewards, 1) - batch.rewards.narrow(1, c, h)).abs().mean(Kind::Float).double_value(&[]);
        std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;
        write_strip(&options.out.join("openloop.png"), &real.get(0), &predicted.get(0))?;
        Ok(EvalReport {
            model: loaded.id.clone(),
            windows: starts.len(),
            context: options.context,
            horizon: options.horizon,
            image_mse,
            reward_abs_error: reward_error,
            kl_prior_posterior: kl,
        })
    })?;
    std::fs::write(options.out.join("eval.json"), serde_json::to_string_pretty(&report)?)?;
    std::fs::write(options.out.join("eval.md"), format_table(&report))?;
    Ok(report)
}

pub fn format_table(r: &EvalReport) -> String {
    let mut header = String::from("| model | windows | KL prior-posterior | reward abs error |");
    let mut rule = String::from("|---|---|---|---|");
    let mut row = format!("| {} | {} | {:.3} | {:.4} |", r.model, r.windows, r.kl_prior_posterior, r.reward_abs_error);
    for (k, v) in &r.image_mse {
        header.push_str(&format!(" image MSE h={k} |"));
        rule.push_str("---|");
        row.push_str(&format!(" {v:.5} |"));
    }
    format!("{header}\n{rule}\n{row}\n")
}

/// Two rows of frames, real above predicted, at up to 10 horizons spread over the rollout.
fn write_strip(path: &Path, real: &Tensor, predicted: &Tensor) -> Result<()> {
    let (h, side) = (real.size()[0], real.size()[1]);
    let columns: Vec<i64> = if h <= 10 { (0..h).collect() } else { (0..10).map(|i| i * (h - 1) / 9).collect() };
    let gap = 2u32;
    let side_u = side as u32;
    let width = columns.len() as u32 * (side_u + gap) + gap;
    let mut strip = image::RgbImage::from_pixel(width, 2 * side_u + 3 * gap, image::Rgb([255, 255, 255]));
    for (col, &t) in columns.iter().enumerate() {
        for (row, frames) in [real, predicted].iter().enumerate() {
            let pixels = (frames.get(t).clamp(0.0, 1.0) * 255.0).to_kind(Kind::Uint8).contiguous();
            let bytes: Vec<u8> = Vec::<u8>::try_from(pixels.flatten(0, -1))?;
            let (x0, y0) = (gap + col as u32 * (side_u + gap), gap + row as u32 * (side_u + gap));
            for (i, px) in bytes.chunks_exact(3).enumerate() {
                let (x, y) = (i as u32 % side_u, i as u32 / side_u);
                strip.put_pixel(x0 + x, y0 + y, image::Rgb([px[0], px[1], px[2]]));
            }
        }
    }
    strip.save(path).with_context(|| format!("writing {}", path.display()))
}
