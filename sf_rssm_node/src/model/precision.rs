//! Mixed precision as DreamerV3 computes (`compute_dtype: bfloat16`): the convolutions and the matrix products of
//! the batched layers (encoder, decoder, heads, actor and critic) in bf16 where the machine multiplies bf16 fast;
//! weights, optimiser state, every norm, activation, loss, KL, two-hot and return statistic in fp32. Each product
//! casts its operands to bf16 and its result back to fp32, so nothing downstream of a layer sees bf16, and the
//! gradient reaches the fp32 weights through the casts. The RSSM's per-step cell stays in fp32 ([`fp32_scope`]): at a
//! batch of 16 its small products lose more to the casts than bf16 gains (issue 31's probe: 58.6 ms fp32 against
//! 65.5 ms bf16 for a 64-step GRU-like loop on a CPU with AMX).
//!
//! The choice is the thread's, like libtorch's autocast: [`with_precision`] around an update, so tests and other
//! threads keep fp32.
use std::cell::Cell;

use tch::{Device, Kind, Tensor, nn};

/// `--precision`: what the trainer's products compute in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Precision {
    /// bf16 on CUDA and on CPUs with AMX-BF16 or AVX512-BF16 (oneDNN's native bf16 kernels), fp32 elsewhere, where
    /// bf16 products are emulated and slower.
    Auto,
    Fp32,
    Bf16,
}

impl Precision {
    /// `auto` decided for `device` on this machine; the others as given.
    pub fn resolve(self, device: Device) -> Precision {
        match self {
            Precision::Auto if device.is_cuda() || cpu_multiplies_bf16(&cpu_flags()) => Precision::Bf16,
            Precision::Auto => Precision::Fp32,
            chosen => chosen,
        }
    }
}

/// The first `flags` line of /proc/cpuinfo (empty where there is none: fp32).
fn cpu_flags() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    cpuinfo.lines().find(|l| l.starts_with("flags")).unwrap_or_default().to_string()
}

/// Whether a /proc/cpuinfo `flags` line names a native bf16 matrix unit: AMX's tiles or AVX-512's bf16 dot product.
fn cpu_multiplies_bf16(flags: &str) -> bool {
    flags.split_whitespace().any(|f| f == "amx_bf16" || f == "avx512_bf16")
}

thread_local! {
    static MIXED: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with this thread's batched products in `precision` (resolved: `Auto` counts as fp32), restoring the
/// previous choice after, also when `f` panics.
pub fn with_precision<T>(precision: Precision, f: impl FnOnce() -> T) -> T {
    let _scope = Scope::enter(precision == Precision::Bf16);
    f()
}

/// Every product in fp32 until the returned scope ends: the RSSM cell's small per-step layers.
pub fn fp32_scope() -> Scope {
    Scope::enter(false)
}

/// This thread's choice until it is dropped, then the one before.
pub struct Scope(bool);

impl Scope {
    fn enter(mixed: bool) -> Scope {
        Scope(MIXED.with(|m| m.replace(mixed)))
    }
}

impl Drop for Scope {
    fn drop(&mut self) {
        MIXED.with(|m| m.set(self.0));
    }
}

/// The operand for a product: `x` in bf16 where the thread computes mixed, else `x` itself.
fn operand(x: &Tensor) -> Tensor {
    if MIXED.with(Cell::get) { x.to_kind(Kind::BFloat16) } else { x.shallow_clone() }
}

/// A product's result in fp32 (a no-op in fp32).
fn result(y: Tensor) -> Tensor {
    if y.kind() == Kind::Float { y } else { y.to_kind(Kind::Float) }
}

/// `x W^T + b`.
pub fn linear(x: &Tensor, layer: &nn::Linear) -> Tensor {
    result(operand(x).linear(&operand(&layer.ws), layer.bs.as_ref().map(operand).as_ref()))
}

/// `x W` for a weight the caller slices itself (the posterior's evidence).
pub fn matmul(x: &Tensor, w: &Tensor) -> Tensor {
    result(operand(x).matmul(&operand(w)))
}

/// A convolution of `[n, c, h, w]` maps made with this `stride` and `padding` (tch keeps a layer's own private).
pub fn conv2d(x: &Tensor, conv: &nn::Conv2D, stride: i64, padding: i64) -> Tensor {
    let bias = conv.bs.as_ref().map(operand);
    result(operand(x).conv2d(&operand(&conv.ws), bias.as_ref(), [stride; 2], [padding; 2], [1, 1], 1))
}

/// A transposed convolution made with this `stride` and `padding`.
pub fn conv_transpose2d(x: &Tensor, deconv: &nn::ConvTranspose2D, stride: i64, padding: i64) -> Tensor {
    let bias = deconv.bs.as_ref().map(operand);
    let w = operand(&deconv.ws);
    result(operand(x).conv_transpose2d(&w, bias.as_ref(), [stride; 2], [padding; 2], [0, 0], 1, [1, 1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::VarStore;

    #[test]
    fn auto_is_bf16_only_where_the_machine_multiplies_it() {
        let epyc = "flags : fpu sse2 avx avx2 fma f16c bmi2 avx512f";
        assert!(!cpu_multiplies_bf16(epyc) && !cpu_multiplies_bf16(""));
        assert!(cpu_multiplies_bf16("flags : avx512f avx512_bf16 amx_tile"));
        assert!(cpu_multiplies_bf16("flags : avx512f amx_bf16 amx_tile"));
        assert_eq!(Precision::Auto.resolve(Device::Cuda(0)), Precision::Bf16);
        assert_eq!(Precision::Fp32.resolve(Device::Cuda(0)), Precision::Fp32);
        assert_eq!(Precision::Bf16.resolve(Device::Cpu), Precision::Bf16);
    }

    /// The layers give libtorch's fp32 result in fp32, and in bf16 a result that differs from it by bf16's rounding
    /// (so the product really ran in bf16), in fp32 kind, with the gradient reaching the fp32 weights; [`fp32_scope`]
    /// inside a mixed scope and the end of the scope both restore fp32.
    #[test]
    fn products_run_in_bf16_inside_the_scope_and_return_fp32() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(5);
        let vs = VarStore::new(Device::Cpu);
        let layer = nn::linear(vs.root() / "l", 64, 32, Default::default());
        let conv_config = nn::ConvConfig { stride: 2, padding: 1, ..Default::default() };
        let conv = nn::conv2d(vs.root() / "c", 3, 8, 4, conv_config);
        let deconv_config = nn::ConvTransposeConfig { stride: 2, padding: 1, ..Default::default() };
        let deconv = nn::conv_transpose2d(vs.root() / "d", 8, 3, 4, deconv_config);
        let x = Tensor::randn([16, 64], (Kind::Float, Device::Cpu));
        let image = Tensor::randn([2, 3, 16, 16], (Kind::Float, Device::Cpu));
        let exact = [x.apply(&layer), image.apply(&conv), image.apply(&conv).apply(&deconv)];
        let ours = || {
            let mapped = conv2d(&image, &conv, 2, 1);
            [linear(&x, &layer), mapped.shallow_clone(), conv_transpose2d(&mapped, &deconv, 2, 1)]
        };
        for (a, b) in exact.iter().zip(ours()) {
            assert_eq!((&b - a).abs().max().double_value(&[]), 0.0, "fp32 outside a scope is libtorch's layer");
        }
        let mixed = with_precision(Precision::Bf16, || {
            {
                let _cell = fp32_scope();
                assert_eq!((linear(&x, &layer) - &exact[0]).abs().max().double_value(&[]), 0.0);
            }
            ours()
        });
        for (a, b) in exact.iter().zip(&mixed) {
            assert_eq!(b.kind(), Kind::Float);
            let err = (b - a).abs().max().double_value(&[]) / a.abs().max().double_value(&[]);
            assert!(err > 0.0 && err < 0.02, "bf16 rounding, relative {err}");
        }
        assert_eq!((linear(&x, &layer) - &exact[0]).abs().max().double_value(&[]), 0.0, "the scope ended");
        mixed[0].sum(Kind::Float).backward();
        assert_eq!(layer.ws.grad().kind(), Kind::Float);
        assert!(layer.ws.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }
}
