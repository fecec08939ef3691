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

/// A replay batch `[b, t]` of random 64x64 frames, actions and rewards, episodes starting at step 0, no terminal
/// step and zero measurements.
pub(crate) fn random_batch(b: i64, t: i64) -> crate::model::world_model::SequenceBatch {
    use tch::{Device, Kind, Tensor};
    let cpu = Device::Cpu;
    let is_first = Tensor::zeros([b, t], (Kind::Bool, cpu));
    let _ = is_first.narrow(1, 0, 1).fill_(1);
    crate::model::world_model::SequenceBatch {
        images: Tensor::randint(256, [b, t, 64, 64, 3], (Kind::Uint8, cpu)),
        actions: Tensor::rand([b, t, 2], (Kind::Float, cpu)),
        rewards: Tensor::rand([b, t], (Kind::Float, cpu)),
        is_first,
        is_terminal: Tensor::zeros([b, t], (Kind::Bool, cpu)),
        measurements: Tensor::zeros([b, t, crate::model::world_model::MEASUREMENTS], (Kind::Float, cpu)),
    }
}
