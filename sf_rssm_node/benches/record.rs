//! Recorder throughput: the highest step rate at which a 64x64 camera plus every contract topic is recorded
//! with zero loss, and the MB/s written. Run by `benchmarks/bags.py`; prints one JSON object.
//!
//!     cargo bench --bench record -- OUT_DIR
//!
//! Each trial feeds the real recorder (queue, writer thread, zstd chunks, 1 s flushes) at a fixed rate for
//! two seconds with the messages of a lockstep step (clock, status, odometry, camera, command, action, and
//! diagnostics once a second); the rate doubles until a trial drops, then bisects.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant, SystemTime};

use msgs::builtin_interfaces::Time;
use msgs::contract::Topics;
use msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Header;
use sf_rssm_node::node::recorder::{Recorder, RecorderOptions};

const SIDE: u32 = 64;
const TRIAL: Duration = Duration::from_secs(2);

/// A top-down road scene like the bridge's: grey road, white dashes, a few coloured cars that move.
fn frame(tick: u64) -> Vec<u8> {
    let mut rgb = vec![0u8; (SIDE * SIDE * 3) as usize];
    for y in 0..SIDE {
        for x in 0..SIDE {
            let i = ((y * SIDE + x) * 3) as usize;
            let mut c = if (12..52).contains(&y) { [100, 100, 100] } else { [50, 200, 50] };
            if (y == 24 || y == 38) && (x + tick as u32 * 3) % 12 < 6 {
                c = [255, 255, 255];
            }
            for car in 0..3u32 {
                let cx = (car * 23 + tick as u32 * (car + 1)) % SIDE;
                let cy = 16 + car * 13;
                if x.abs_diff(cx) < 5 && y.abs_diff(cy) < 3 {
                    c = [50 + 60 * car as u8, 200 - 50 * car as u8, 200];
                }
            }
            rgb[i..i + 3].copy_from_slice(&c);
        }
    }
    rgb
}

struct Trial {
    rate: f64,
    steps: u64,
    dropped: u64,
    written: u64,
    bytes: u64,
    seconds: f64,
}

fn trial(dir: &Path, rate: f64, frames: &[Vec<u8>]) -> Trial {
    let topics = Topics::for_role("ego");
    let _ = std::fs::remove_dir_all(dir);
    let recorder = Recorder::start(RecorderOptions {
        dir: dir.to_path_buf(),
        topics: topics.all(),
        split_bytes: 0,
        split_duration: Duration::ZERO,
        flush_interval: Duration::from_secs(1),
        metadata: BTreeMap::new(),
    })
    .expect("recorder");
    let period = Duration::from_secs_f64(1.0 / rate);
    let start = Instant::now();
    let mut tick = 0u64;
    let mut next_diagnostics = start;
    while start.elapsed() < TRIAL {
        let due = start + period * tick as u32;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let stamp = Time::from_nanos(tick as i64 * 200_000_000);
        let ns = stamp.nanos();
        let header = Header { stamp, frame_id: "ego".into() };
        let now = SystemTime::now();
        let status = DiagnosticArray {
            header: header.clone(),
            status: vec![DiagnosticStatus {
                name: "sim".into(),
                values: (0..12)
                    .map(|k| KeyValue { key: format!("key{k}"), value: format!("{}", tick as f64 * 0.1) })
                    .collect(),
                ..Default::default()
            }],
        };
        recorder.record(&topics.clock, now, ns, Clock { clock: stamp });
        recorder.record(&topics.sim_status, now, ns, status.clone());
        recorder.record(&topics.odometry, now, ns, Odometry { header: header.clone(), ..Default::default() });
        let data = frames[tick as usize % frames.len()].clone();
        let image = Image {
            header: header.clone(),
            height: SIDE,
            width: SIDE,
            encoding: "rgb8".into(),
            step: SIDE * 3,
            data,
            ..Default::default()
        };
        recorder.record(&topics.camera, now, ns, image);
        recorder.record(&topics.cmd_vel, now, ns, TwistStamped { header: header.clone(), ..Default::default() });
        recorder.record(&topics.action, now, ns, Joy { header, axes: vec![0.1, 0.2], buttons: vec![] });
        if Instant::now() >= next_diagnostics {
            recorder.record(&topics.diagnostics, now, ns, status);
            next_diagnostics += Duration::from_secs(1);
        }
        tick += 1;
    }
    let stats = recorder.stats.clone();
    let files: Vec<PathBuf> = recorder.finish().expect("finish");
    let seconds = start.elapsed().as_secs_f64();
    let bytes = files.iter().map(|f| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0)).sum();
    Trial {
        rate,
        steps: tick,
        dropped: stats.dropped.load(Ordering::Relaxed),
        written: stats.written.load(Ordering::Relaxed),
        bytes,
        seconds,
    }
}

/// CDR bytes of the six per-step messages (what the recorder encodes and compresses per step).
fn payload_bytes_per_step(rgb: &[u8]) -> usize {
    let header = Header { stamp: Time::default(), frame_id: "ego".into() };
    let image = Image {
        header: header.clone(),
        height: SIDE,
        width: SIDE,
        encoding: "rgb8".into(),
        step: SIDE * 3,
        data: rgb.to_vec(),
        ..Default::default()
    };
    let status = DiagnosticArray {
        header: header.clone(),
        status: vec![DiagnosticStatus {
            name: "sim".into(),
            values: (0..12).map(|k| KeyValue { key: format!("key{k}"), value: "0.1".into() }).collect(),
            ..Default::default()
        }],
    };
    msgs::encode(&image).unwrap().len()
        + msgs::encode(&status).unwrap().len()
        + msgs::encode(&Odometry { header: header.clone(), ..Default::default() }).unwrap().len()
        + msgs::encode(&Clock::default()).unwrap().len()
        + msgs::encode(&TwistStamped { header: header.clone(), ..Default::default() }).unwrap().len()
        + msgs::encode(&Joy { header, axes: vec![0.1, 0.2], buttons: vec![] }).unwrap().len()
}

fn main() {
    let out = std::env::args().nth(1).filter(|a| !a.starts_with("--")).unwrap_or_else(|| "target/bench-record".into());
    let dir = PathBuf::from(out);
    let frames: Vec<Vec<u8>> = (0..64).map(frame).collect();
    let mut lossless: Option<Trial> = None;
    let mut lossy: Option<f64> = None;
    let mut rate = 250.0;
    let mut trials = Vec::new();
    for _ in 0..12 {
        let t = trial(&dir, rate, &frames);
        eprintln!(
            "rate {:8.0} steps/s: {} steps, {} dropped, {:.2} MB in {:.2} s",
            t.rate,
            t.steps,
            t.dropped,
            t.bytes as f64 / 1e6,
            t.seconds
        );
        trials.push(format!("{{\"rate\": {:.0}, \"dropped\": {}}}", t.rate, t.dropped));
        let ok = t.dropped == 0;
        if ok {
            lossless = Some(t);
        } else {
            lossy = Some(rate);
        }
        rate = match (lossless.as_ref().map(|t| t.rate), lossy) {
            (Some(lo), None) => lo * 2.0,
            (Some(lo), Some(hi)) if hi / lo > 1.1 => (lo + hi) / 2.0,
            (None, Some(hi)) if hi > 20.0 => hi / 2.0,
            _ => break,
        };
    }
    let best = lossless.expect("no lossless rate found");
    let payload_per_step = payload_bytes_per_step(&frames[0]);
    println!(
        "{{\"record_max_hz\": {:.0}, \"payload_mb_per_s\": {:.2}, \"steps\": {}, \"written\": {}, \"mb_per_s\": {:.3}, \"bytes\": {}, \"seconds\": {:.3}, \"first_lossy_hz\": {}, \"trials\": [{}]}}",
        best.rate,
        best.rate * payload_per_step as f64 / 1e6,
        best.steps,
        best.written,
        best.bytes as f64 / 1e6 / best.seconds,
        best.bytes,
        best.seconds,
        lossy.map(|r| format!("{r:.0}")).unwrap_or_else(|| "null".into()),
        trials.join(", ")
    );
}
