//! Offline training of the world model from bags: the loop, its optimiser, checkpoints, metrics and plots.
pub mod adam;
pub mod allocator;
pub mod evaluate;
pub mod metrics;
pub mod trainer;

use anyhow::{Result, bail};

/// `cpu`, `cuda` or `cuda:N`, checked against the devices this machine has.
pub fn parse_device(text: &str) -> Result<tch::Device> {
    let device = match text {
        "cpu" => tch::Device::Cpu,
        "cuda" => tch::Device::Cuda(0),
        other => match other.strip_prefix("cuda:").and_then(|n| n.parse().ok()) {
            Some(n) => tch::Device::Cuda(n),
            None => bail!("--device {text:?}: use cpu, cuda or cuda:N"),
        },
    };
    if let tch::Device::Cuda(n) = device
        && (!tch::Cuda::is_available() || n >= tch::Cuda::device_count() as usize)
    {
        bail!("--device {text}: no such CUDA device (this machine has {})", tch::Cuda::device_count());
    }
    Ok(device)
}
