//! Dataset loading: steps per second from bags into memory and peak memory against the raw pixel bytes.
//! Run by `benchmarks/bags.py` in a process of its own, so the peak is the loader's; prints one JSON object.
//!
//!     cargo bench --bench load -- BAG_OR_DIR...
use std::path::PathBuf;
use std::time::Instant;

use sf_rssm_node::data::dataset::Dataset;

/// Peak resident memory of this process (VmHWM), in bytes.
fn peak_rss() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<u64>().ok())
        .map(|kb| kb * 1024)
        .unwrap_or(0)
}

fn main() {
    let paths: Vec<PathBuf> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).map(PathBuf::from).collect();
    assert!(!paths.is_empty(), "usage: cargo bench --bench load -- BAG_OR_DIR...");
    let before = peak_rss();
    let start = Instant::now();
    let dataset = Dataset::load(&paths, "ego", None).expect("loading");
    let seconds = start.elapsed().as_secs_f64();
    let peak = peak_rss();
    println!(
        "{{\"steps\": {}, \"seconds\": {:.4}, \"steps_per_s\": {:.1}, \"raw_pixel_bytes\": {}, \"peak_rss_bytes\": {}, \"baseline_rss_bytes\": {}, \"messages\": {}}}",
        dataset.len(),
        seconds,
        dataset.len() as f64 / seconds,
        dataset.steps.images.len(),
        peak,
        before,
        dataset.stats.messages
    );
}
