//! A seeded mutation fuzzer over the CDR decoder of every contract type. The rclpy fixtures, mutated (bit flips,
//! random bytes, cuts, insertions, repeated slices, 4-byte fields set to lengths from 0 to u32::MAX), must decode
//! or fail with an error, never panic; whatever decodes must encode again. Coverage-guided fuzzing (cargo-afl,
//! cargo-fuzz) needs a nightly toolchain or afl++'s compiler wrappers, which this project's toolchain lacks, so
//! this is the "seeded mutation fuzzer over real files" fallback.
//!
//! `SF_RSSM_FUZZ_EXECS` sets the mutations per type (default 20,000, a second or two) and `SF_RSSM_FUZZ_SEED` the
//! seed; `benchmarks/fuzz.py` runs millions. Each test prints `fuzz TYPE: N execs, D decoded, 0 crashes`.
use std::panic::{AssertUnwindSafe, catch_unwind};

use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Float32;
use msgs::{RosMessage, decode, encode};

/// SplitMix64: a small, fast, seedable generator, so a failing input can be reproduced from its seed.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// One to four mutations of `seed`.
fn mutate(rng: &mut SplitMix, seed: &[u8]) -> Vec<u8> {
    let mut data = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(data.len() + 1);
        let byte = at.min(data.len().saturating_sub(1));
        match rng.below(6) {
            0 if !data.is_empty() => data[byte] ^= 1 << rng.below(8),
            1 if !data.is_empty() => data[byte] = rng.next() as u8,
            2 => data.truncate(at),
            3 => {
                let extra: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                data.splice(at..at, extra);
            }
            4 if data.len() >= 8 => {
                // A length or count field: CDR aligns them to 4 bytes after the 4-byte encapsulation header.
                let field = 4 + 4 * rng.below((data.len() - 4) / 4);
                let lengths = [0, 1, 2, 255, 0x7fff_ffff, u32::MAX, data.len() as u32, rng.next() as u32];
                let value = lengths[rng.below(lengths.len())];
                let end = (field + 4).min(data.len());
                data[field..end].copy_from_slice(&value.to_le_bytes()[..end - field]);
            }
            _ if at < data.len() => {
                let len = 1 + rng.below((data.len() - at).min(64));
                let slice = data[at..at + len].to_vec();
                data.splice(at..at, slice);
            }
            _ => {}
        }
    }
    data
}

/// Feeds `execs` mutations of fixture `name` to the decoder of `M`; panics with the reproducing seed on a crash.
fn fuzz<M: RosMessage>(name: &str) {
    let execs = env_u64("SF_RSSM_FUZZ_EXECS", 20_000);
    let seed =
        env_u64("SF_RSSM_FUZZ_SEED", 1) ^ name.bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    let path = format!("{}/tests/fixtures/{name}.cdr", env!("CARGO_MANIFEST_DIR"));
    let fixture = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut rng = SplitMix(seed);
    let mut decoded = 0u64;
    for exec in 0..execs {
        let input = mutate(&mut rng, &fixture);
        let outcome = catch_unwind(AssertUnwindSafe(|| decode::<M>(&input).map(|msg| encode(&msg))));
        match outcome {
            Ok(Ok(Ok(_))) => decoded += 1,
            Ok(Ok(Err(e))) => panic!("{name}: a decoded message did not encode (exec {exec}, seed {seed}): {e}"),
            Ok(Err(_)) => {}
            Err(_) => panic!("{name}: the decoder panicked (exec {exec}, seed {seed}) on {input:02x?}"),
        }
    }
    assert!(decoded > 0 && decoded < execs, "{name}: {decoded} of {execs} mutations decoded: the mutator is idle");
    println!("fuzz {}: {execs} execs, {decoded} decoded, 0 crashes", M::TYPE_NAME);
}

#[test]
fn clock() {
    fuzz::<Clock>("clock");
}

#[test]
fn image() {
    fuzz::<Image>("image");
}

#[test]
fn odometry() {
    fuzz::<Odometry>("odometry");
}

#[test]
fn diagnostic_array() {
    fuzz::<DiagnosticArray>("diagnostic_array");
}

#[test]
fn twist_stamped() {
    fuzz::<TwistStamped>("twist_stamped");
}

#[test]
fn joy() {
    fuzz::<Joy>("joy");
}

#[test]
fn float32() {
    fuzz::<Float32>("float32");
}
