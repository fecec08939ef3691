//! What the library's unit tests share.
use std::sync::{Mutex, MutexGuard};

/// libtorch has one random generator per process and the harness runs tests on several threads. A test that
/// seeds it (`tch::manual_seed`) and expects the same draws, or that draws from it at all (random tensors, a new
/// model's initial weights, sampled latents) and would shift another test's draws, holds this for its whole body
/// (`tests/model.rs` keeps its own for the integration tests).
static RNG: Mutex<()> = Mutex::new(());

/// Poison-tolerant: a test that panicked while holding it (a failure, or a `should_panic`) leaves the generator
/// as usable as any other test does.
pub(crate) fn hold_rng() -> MutexGuard<'static, ()> {
    RNG.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
