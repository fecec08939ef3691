//! Metrics as JSON lines, and the PNG of their curves (one panel per loss term).
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context as _, Result, anyhow};
use plotters::prelude::*;

/// Appends one JSON object per line.
pub struct MetricsLog {
    file: std::fs::File,
}

impl MetricsLog {
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(MetricsLog { file })
    }

    pub fn write(&mut self, step: u64, values: &BTreeMap<String, f64>) -> Result<()> {
        let mut object = serde_json::Map::new();
        object.insert("step".into(), step.into());
        for (k, v) in values {
            object
                .insert(k.clone(), serde_json::Number::from_f64(*v).map(Into::into).unwrap_or(serde_json::Value::Null));
        }
        writeln!(self.file, "{}", serde_json::Value::Object(object))?;
        self.file.flush()?;
        Ok(())
    }
}

/// Reads the series of a metrics file: name -> (step, value), skipping lines that do not parse.
pub fn read_series(path: &Path) -> Result<BTreeMap<String, Vec<(f64, f64)>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut series: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for line in text.lines() {
        let Ok(serde_json::Value::Object(object)) = serde_json::from_str::<serde_json::Value>(line) else { continue };
        let Some(step) = object.get("step").and_then(|s| s.as_f64()) else { continue };
        for (k, v) in &object {
            if let (true, Some(v)) = (k != "step", v.as_f64()) {
                series.entry(k.clone()).or_default().push((step, v));
            }
        }
    }
    Ok(series)
}

/// DejaVu Sans from the system (Debian's fonts-dejavu-core), registered once; without it panels have no text.
pub fn font_available() -> bool {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let Ok(bytes) = std::fs::read("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf") else { return false };
        plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into_boxed_slice())).is_ok()
    })
}

/// Plots the named series of a metrics file into a PNG, one panel each.
pub fn plot(metrics: &Path, png: &Path, names: &[&str]) -> Result<()> {
    let series = read_series(metrics)?;
    let panels: Vec<(&str, &Vec<(f64, f64)>)> =
        names.iter().filter_map(|n| series.get(*n).map(|s| (*n, s))).filter(|(_, s)| !s.is_empty()).collect();
    if panels.is_empty() {
        return Ok(());
    }
    let with_text = font_available();
    let cols = 3.min(panels.len());
    let rows = panels.len().div_ceil(cols);
    let root = BitMapBackend::new(png, (360 * cols as u32, 240 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
    for (area, (name, points)) in root.split_evenly((rows, cols)).iter().zip(panels) {
        let (x0, x1) = (points.first().map(|p| p.0).unwrap_or(0.0), points.last().map(|p| p.0).unwrap_or(1.0).max(1.0));
        let lo = points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let hi = points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.05).max(1e-6);
        let mut builder = ChartBuilder::on(area);
        builder.margin(8).x_label_area_size(if with_text { 24 } else { 0 }).y_label_area_size(if with_text {
            48
        } else {
            0
        });
        if with_text {
            builder.caption(name, ("sans-serif", 16));
        }
        let mut chart = builder.build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad)).map_err(|e| anyhow!("plot: {e}"))?;
        if with_text {
            chart
                .configure_mesh()
                .x_labels(4)
                .y_labels(4)
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(|e| anyhow!("plot: {e}"))?;
        }
        chart.draw_series(LineSeries::new(points.iter().copied(), &BLUE)).map_err(|e| anyhow!("plot: {e}"))?;
    }
    root.present().map_err(|e| anyhow!("writing {}: {e}", png.display()))?;
    Ok(())
}
