//! What sf-rssm reads from disk, fuzzed with the mutator of `msgs/tests/mutation`: a bag the node recorded from the
//! bridge (as written, zstd chunks, and rewritten uncompressed so that mutations reach the records and payloads)
//! through `bag info`, `bag check`, `bag recover` and `Dataset::load`; model configs; and the three files of a
//! checkpoint through `load_run`, what a hot-reloading node calls. Each must read its input or reject it with an
//! error, never panic.
#[path = "../../msgs/tests/mutation/mod.rs"]
mod mutation;

use std::path::{Path, PathBuf};

use sf_rssm_node::config::Config;
use sf_rssm_node::data::bag::Bag;
use sf_rssm_node::data::dataset::Dataset;
use sf_rssm_node::data::inspect;
use sf_rssm_node::data::recover::{recover, rewrite};
use sf_rssm_node::data::writer::write_options;
use sf_rssm_node::model::behavior::Behavior;
use sf_rssm_node::model::world_model::WorldModel;
use sf_rssm_node::run::{self, Progress, RunDir};
use tch::Device;
use tch::nn::VarStore;

/// 12 steps of highway-fast-v0 at 16x16 pixels, recorded by `sf-rssm drive --record` from `sim-bridge`.
const RECORDING: &str = "tests/fixtures/recorded_16x16.mcap";

fn recording() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(RECORDING)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), String> {
    std::fs::write(path, bytes).map_err(|e| format!("writing {}: {e}", path.display()))
}

/// Every bag reader on mutations of `seed`: accepted when the dataset loads. Whatever `recover` writes must be a
/// whole bag again.
fn fuzz_bag(name: &str, seed: &[u8]) {
    let dir = tempfile::tempdir().expect("a temp dir");
    let (input, output) = (dir.path().join("in.mcap"), dir.path().join("out.mcap"));
    mutation::fuzz(name, seed, 1, 1_000, |bytes| {
        write(&input, bytes)?;
        let _ = inspect::info(&input, "ego").map(|info| inspect::format_info(&info));
        let _ = inspect::check(&input, "ego");
        if recover(&input, &output).is_ok() {
            let recovered = Bag::open(&output).map_err(|e| format!("recover wrote an unreadable bag: {e}"))?;
            if !recovered.is_complete() {
                return Err("recover wrote a bag without its footer".into());
            }
        }
        Ok(Dataset::load(std::slice::from_ref(&input), "ego", Some((16, 16))).is_ok())
    });
}

/// Inputs on which the fuzzer crashed mcap 0.26's streaming reader (a capacity-overflow panic; a subtraction
/// underflow): each is now a clean error from every reader.
#[test]
fn bags_that_crashed_the_reader_are_clean_errors() {
    let dir = tempfile::tempdir().expect("a temp dir");
    for name in ["chunk_claims_a_huge_size", "record_longer_than_its_chunk"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("tests/fixtures/fuzz/{name}.mcap"));
        let problems = inspect::check(&path, "ego");
        assert!(problems.iter().any(|p| p.contains("corrupt")), "{name}: {problems:?}");
        assert!(Dataset::load(std::slice::from_ref(&path), "ego", Some((16, 16))).is_err(), "{name}");
        let report = recover(&path, &dir.path().join(format!("{name}.mcap"))).expect("recovers what it can");
        assert!(report.stopped.is_some() && report.messages < 78, "{name}: {report:?}");
    }
}

/// The recording with its statistics record claiming 2^56 messages on every channel: the fuzzer's abort in
/// `Dataset::load`, which reserved room for as many frames as the summary counted. It loads as recorded.
#[test]
fn a_summary_that_claims_too_many_frames_loads_as_recorded() {
    let mut bytes = std::fs::read(recording()).expect("the recording");
    let (mut at, mut patched) = (8, 0);
    while at + 9 <= bytes.len() - 8 {
        let length = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("8 bytes")) as usize;
        let body = at + 9;
        if bytes[at] == 0x0b {
            // message, schema, channel, attachment, metadata and chunk counts, start and end times; then the
            // channel counts, a byte length and (u16 channel, u64 count) pairs.
            let counts = body + 42;
            let map_length = u32::from_le_bytes(bytes[counts..counts + 4].try_into().expect("4 bytes")) as usize;
            for entry in (counts + 4..counts + 4 + map_length).step_by(10) {
                bytes[entry + 2..entry + 10].copy_from_slice(&(1u64 << 56).to_le_bytes());
                patched += 1;
            }
        }
        at = body + length;
    }
    assert!(patched >= 6, "the statistics record's channel counts");
    let dir = tempfile::tempdir().expect("a temp dir");
    let path = dir.path().join("claims.mcap");
    std::fs::write(&path, &bytes).expect("written");
    let stats = Bag::open(&path).and_then(|b| b.summary()).expect("the summary reads").stats.expect("statistics");
    assert!(stats.channel_message_counts.values().all(|&n| n == 1 << 56));
    let dataset = Dataset::load(std::slice::from_ref(&path), "ego", Some((16, 16))).expect("loads");
    assert_eq!(dataset.len(), 12);
}

#[test]
fn recorded_bag() {
    fuzz_bag("recorded_bag", &std::fs::read(recording()).expect("the recording"));
}

#[test]
fn uncompressed_bag() {
    let dir = tempfile::tempdir().expect("a temp dir");
    let copy = dir.path().join("uncompressed.mcap");
    let report = rewrite(&recording(), &copy, write_options().compression(None)).expect("rewritten");
    assert_eq!(report.messages, 78);
    fuzz_bag("uncompressed_bag", &std::fs::read(&copy).expect("the copy"));
}

/// The model presets as YAML layers over the defaults: each mutation resolves or fails with a config error.
#[test]
fn model_configs() {
    let dir = tempfile::tempdir().expect("a temp dir");
    let layer = dir.path().join("layer.yaml");
    let layers = [layer.to_string_lossy().into_owned()];
    for preset in ["defaults", "cpu", "full", "small"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/model/{preset}.yaml"));
        let text = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        mutation::fuzz(&format!("model_config_{preset}"), &text, 1, 3_000, |bytes| {
            write(&layer, bytes)?;
            Ok(Config::resolve(&layers, &[]).is_ok())
        });
    }
}

/// A `debug`-preset run with behaviour learning, saved by the trainer's own `run::save`.
fn debug_run(dir: &Path) -> RunDir {
    let config = Config::resolve(&["debug".to_string()], &["behavior.enabled=true".to_string()]).expect("debug");
    let vs = VarStore::new(Device::Cpu);
    let _model = WorldModel::new(&vs.root(), &config.model);
    let _behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
    let run = RunDir(dir.to_path_buf());
    let progress = Progress { step: 3, bags: vec!["a.mcap".into()], behavior: None, env_steps: 40 };
    run::save(&run, &vs, &[], &config, &progress, false).expect("saved");
    run
}

/// One file of a checkpoint mutated at a time, the run loaded as a hot-reloading node loads it.
fn fuzz_checkpoint(name: &str, file: impl Fn(&RunDir) -> PathBuf, execs: u64) {
    let dir = tempfile::tempdir().expect("a temp dir");
    let run = debug_run(dir.path());
    let path = file(&run);
    let original = std::fs::read(&path).expect("the saved file");
    assert!(run::load_run(dir.path(), Device::Cpu).is_ok(), "the unmutated run loads");
    mutation::fuzz(name, &original, 1, execs, |bytes| {
        write(&path, bytes)?;
        Ok(run::load_run(dir.path(), Device::Cpu).is_ok())
    });
}

/// A byte mutation of the saved YAML rarely stays a valid config that fits the weights (2-3 in 400), so this file
/// gets more executions than the others for the "some mutations are accepted" check to hold.
#[test]
fn checkpoint_config() {
    fuzz_checkpoint("checkpoint_config", RunDir::config, 1500);
}

#[test]
fn checkpoint_progress() {
    fuzz_checkpoint("checkpoint_progress", RunDir::progress, 400);
}

#[test]
fn checkpoint_weights() {
    fuzz_checkpoint("checkpoint_weights", RunDir::model, 400);
}
