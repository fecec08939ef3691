//! The seeded mutation fuzzer shared by the fuzz tests of `msgs` (CDR decoders) and `sf_rssm_node` (bags,
//! configs, checkpoints). Coverage-guided fuzzing (cargo-afl, cargo-fuzz) needs a nightly toolchain or afl++'s
//! compiler wrappers, which this project's toolchain lacks, so this is the "seeded mutation fuzzer over real files"
//! fallback: real inputs, mutated (bit flips, random bytes, cuts, insertions, repeated slices, 4- and 8-byte fields
//! set to lengths from 0 to u64::MAX, digits of numbers in text changed or lengthened), each fed to a target that must accept it or reject it, never panic.
//!
//! `SF_RSSM_FUZZ_SCALE` multiplies every target's mutation count (the test command's defaults take seconds each)
//! and `SF_RSSM_FUZZ_SEED` sets the seed; `benchmarks/fuzz.py` runs millions. Each target prints
//! `fuzz NAME: N execs, A accepted, 0 crashes`.
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;

/// SplitMix64: a small, fast, seedable generator, so a failing input can be reproduced from its seed.
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// One to four mutations of `seed`. Length and count fields are overwritten at offsets that are multiples of
/// `align` past a 4-byte header: CDR aligns them to 4 bytes after its encapsulation header, MCAP not at all.
pub fn mutate(rng: &mut SplitMix, seed: &[u8], align: usize) -> Vec<u8> {
    let mut data = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(data.len() + 1);
        let byte = at.min(data.len().saturating_sub(1));
        match rng.below(7) {
            0 if !data.is_empty() => data[byte] ^= 1 << rng.below(8),
            1 if !data.is_empty() => data[byte] = rng.next() as u8,
            2 => data.truncate(at),
            3 => {
                let extra: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                data.splice(at..at, extra);
            }
            4 if data.len() >= 8 => {
                let field = 4 + align * rng.below((data.len() - 4) / align);
                let lengths =
                    [0, 1, 2, 255, 0x7fff_ffff, u32::MAX as u64, u64::MAX, data.len() as u64, rng.next() >> 32];
                let bytes = lengths[rng.below(lengths.len())].to_le_bytes();
                let width = if rng.below(2) == 0 { 4 } else { 8 };
                let end = (field + width).min(data.len());
                data[field..end].copy_from_slice(&bytes[..end - field]);
            }
            5 if data.get(byte).is_some_and(u8::is_ascii_digit) => {
                // A number in a text file (a size or a rate in a YAML config), changed or made longer.
                let digits: Vec<u8> = (0..1 + rng.below(9)).map(|_| b'0' + rng.below(10) as u8).collect();
                data.splice(byte..byte + 1, digits);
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

/// Feeds `default_execs` times `SF_RSSM_FUZZ_SCALE` mutations of `fixture` to `target`, which returns whether it
/// accepted the input, or an error for an input it mishandled without panicking. A panic or an error fails the
/// test with the reproducing seed, the input saved under the target folder. Returns the accepted count.
pub fn fuzz(
    name: &str,
    fixture: &[u8],
    align: usize,
    default_execs: u64,
    mut target: impl FnMut(&[u8]) -> Result<bool, String>,
) -> u64 {
    let execs = default_execs * env_u64("SF_RSSM_FUZZ_SCALE", 1);
    let seed =
        env_u64("SF_RSSM_FUZZ_SEED", 1) ^ name.bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    let mut rng = SplitMix(seed);
    let mut accepted = 0u64;
    for exec in 0..execs {
        let input = mutate(&mut rng, fixture, align);
        let failure = match catch_unwind(AssertUnwindSafe(|| target(&input))) {
            Ok(Ok(true)) => {
                accepted += 1;
                continue;
            }
            Ok(Ok(false)) => continue,
            Ok(Err(e)) => e,
            Err(_) => "panicked".to_string(),
        };
        let saved = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzz-{name}-{seed}-{exec}.bin"));
        let _ = std::fs::write(&saved, &input);
        panic!("{name}: {failure} (exec {exec}, seed {seed}); the input is in {}", saved.display());
    }
    assert!(accepted > 0 && accepted < execs, "{name}: {accepted} of {execs} mutations accepted: the mutator is idle");
    println!("fuzz {name}: {execs} execs, {accepted} accepted, 0 crashes");
    accepted
}
