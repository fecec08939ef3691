//! Updates per second for a preset on random data (no bag reading): one update is what `sf-rssm train` does per
//! step (the world-model loss over a batch of sequences, backward, Adam; then, with `behavior.enabled`, the actor
//! and critic in imagination). Run by `benchmarks/world_model.py` and `benchmarks/update_speed.py`; prints one JSON
//! object.
//!
//!     cargo bench --bench update -- PRESET[,PRESET...] [UPDATES] [KEY=VALUE ...] [--precision=fp32|bf16|auto]
use std::time::Instant;

use clap::ValueEnum;
use sf_rssm_node::config::Config;
use sf_rssm_node::model::precision::{self, Precision};
use sf_rssm_node::model::world_model::{MEASUREMENTS, SequenceBatch};
use sf_rssm_node::train::trainer::Learner;
use tch::{Device, Kind, Tensor};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let presets: Vec<String> =
        args.first().map(|p| p.split(',').map(String::from).collect()).unwrap_or_else(|| vec!["cpu".into()]);
    let updates: usize = args.get(1).and_then(|n| n.parse().ok()).unwrap_or(5);
    let overrides: Vec<String> = args.iter().skip(2).cloned().collect();
    let asked = std::env::args().find_map(|a| a.strip_prefix("--precision=").map(String::from));
    let precision = Precision::from_str(asked.as_deref().unwrap_or("fp32"), true).expect("fp32, bf16 or auto");
    let precision = precision.resolve(Device::Cpu);
    let config = Config::resolve(&presets, &overrides).expect("config");
    sf_rssm_node::train::allocator::keep_buffers();
    let mut learner = Learner::new(&config, Device::Cpu);
    let (b, t, s) = (config.train.batch as i64, config.train.length as i64, config.model.image_size);
    let is_first = Tensor::zeros([b, t], (Kind::Bool, Device::Cpu));
    let _ = is_first.narrow(1, 0, 1).fill_(1);
    let batch = SequenceBatch {
        images: Tensor::randint(256, [b, t, s, s, 3], (Kind::Uint8, Device::Cpu)),
        actions: Tensor::rand([b, t, 2], (Kind::Float, Device::Cpu)) * 2.0 - 1.0,
        rewards: Tensor::rand([b, t], (Kind::Float, Device::Cpu)),
        is_first,
        is_terminal: Tensor::zeros([b, t], (Kind::Bool, Device::Cpu)),
        measurements: Tensor::randn([b, t, MEASUREMENTS], (Kind::Float, Device::Cpu)),
    };
    let mut step = 0;
    let mut update = || {
        precision::with_precision(precision, || learner.update(&batch, None, 1e5, step))
            .expect("a finite loss on random data");
        step += 1;
    };
    update(); // warm-up
    let start = Instant::now();
    for _ in 0..updates {
        update();
    }
    let seconds = start.elapsed().as_secs_f64();
    let params: usize = learner.vs.variables().values().map(|t| t.numel()).sum();
    println!(
        "{{\"presets\": \"{}\", \"updates\": {updates}, \"seconds\": {seconds:.4}, \"updates_per_s\": {:.4}, \"parameters\": {params}, \"threads\": {}, \"precision\": \"{precision:?}\"}}",
        presets.join(","),
        updates as f64 / seconds,
        tch::get_num_threads()
    );
}
