//! Two libtorch ops of our own (`csrc/`), each one pass where libtorch's ops take several.
//!
//! - `silu(LayerNorm(x))` (`norm_silu.cpp`): one pass over the activation forward and one backward instead of two
//!   each, which is most of the time the conv stacks spend outside their convolutions (the channel LayerNorm over
//!   16-128 values per pixel is slow in libtorch). The same numbers as `x.apply(norm).silu()` to float rounding
//!   (tested below). `SF_RSSM_FUSED=0` sends every call through libtorch's own ops, to compare or to rule the
//!   kernel out.
//! - one-hot categorical draws from probabilities and uniforms (`onehot_sample.cpp`): the same draws as the six
//!   ops it replaces, exactly (tested below), for the 16k categoricals of each imagined step.
//!
//! Tensors other than float on the CPU go through libtorch's ops inside the C++ functions.
use std::ffi::{CStr, c_char, c_void};
use std::sync::OnceLock;

use tch::Tensor;
use tch::nn::LayerNorm;

unsafe extern "C" {
    fn sf_rssm_norm_silu(
        x: *const c_void,
        weight: *const c_void,
        bias: *const c_void,
        eps: f64,
        error: *mut *const c_char,
    ) -> *mut c_void;
    fn sf_rssm_onehot_sample(probs: *const c_void, uniform: *const c_void, error: *mut *const c_char) -> *mut c_void;
}

/// Whether the fused kernel is used (`SF_RSSM_FUSED` unset or anything but `0`).
fn enabled() -> bool {
    static ENABLED: OnceLock<bool> = OnceLock::new();
    *ENABLED.get_or_init(|| std::env::var("SF_RSSM_FUSED").map_or(true, |v| v != "0"))
}

/// `silu(norm(x))` over `x`'s last axis, which must be the norm's width; `eps` is the one `norm` was made with
/// (tch keeps it private). `norm` has its affine weight and bias, as every LayerNorm of the model does.
pub fn norm_silu(x: &Tensor, norm: &LayerNorm, eps: f64) -> Tensor {
    match (&norm.ws, &norm.bs, enabled()) {
        (Some(weight), Some(bias), true) => fused(x, weight, bias, eps),
        _ => x.apply(norm).silu(),
    }
}

/// The C++ op (which itself hands tensors it has no kernel for to libtorch's ops).
fn fused(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Tensor {
    let mut error: *const c_char = std::ptr::null();
    // Safety: the three pointers are live tensors borrowed for the call.
    let out =
        unsafe { sf_rssm_norm_silu(x.as_ptr().cast(), weight.as_ptr().cast(), bias.as_ptr().cast(), eps, &mut error) };
    owned(out, error, || format!("norm_silu on {:?}", x.size()))
}

/// One-hot draws `[..., C]` from categoricals with probabilities `probs` `[..., C]` and one uniform in [0, 1) each
/// (`uniform`, as many as there are categoricals): the class is the number of cumulative probabilities below the
/// uniform, at most C - 1. No gradient.
pub fn onehot_sample(probs: &Tensor, uniform: &Tensor) -> Tensor {
    let mut error: *const c_char = std::ptr::null();
    // Safety: both pointers are live tensors borrowed for the call.
    let out = unsafe { sf_rssm_onehot_sample(probs.as_ptr().cast(), uniform.as_ptr().cast(), &mut error) };
    owned(out, error, || format!("onehot_sample on {:?} and {:?}", probs.size(), uniform.size()))
}

/// The Tensor that owns a C++ op's result, or a panic with its error (the ops fail only on shapes that the
/// model's own code gets wrong).
fn owned(out: *mut c_void, error: *const c_char, call: impl Fn() -> String) -> Tensor {
    if out.is_null() {
        // Safety: a null result comes with a message that stays valid until this thread calls the op again.
        panic!("{}: {}", call(), unsafe { CStr::from_ptr(error) }.to_string_lossy());
    }
    // Safety: a new at::Tensor that nothing else owns.
    unsafe { Tensor::from_ptr(out.cast()) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, VarStore};
    use tch::{Device, Kind};

    unsafe extern "C" {
        fn sf_rssm_norm_silu_path(x: *const c_void, weight: *const c_void, bias: *const c_void) -> std::ffi::c_int;
    }

    #[derive(Debug, PartialEq)]
    enum Path {
        Libtorch,
        Portable,
        Avx2,
    }

    fn path(x: &Tensor, norm: &LayerNorm) -> Path {
        let (w, b) = (norm.ws.as_ref().unwrap(), norm.bs.as_ref().unwrap());
        // Safety: live tensors borrowed for the call, which only reads their metadata.
        match unsafe { sf_rssm_norm_silu_path(x.as_ptr().cast(), w.as_ptr().cast(), b.as_ptr().cast()) } {
            0 => Path::Libtorch,
            1 => Path::Portable,
            _ => Path::Avx2,
        }
    }

    /// The rows a float CPU tensor of this width should take on this machine.
    fn expected_path(width: i64) -> Path {
        #[cfg(target_arch = "x86_64")]
        if width % 8 == 0 && is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return Path::Avx2;
        }
        Path::Portable
    }

    /// The fused op's output and gradients (input, weight, bias) against LayerNorm then SiLU.
    fn compare(shape: &[i64], permuted: bool) {
        tch::manual_seed(7);
        let width = *shape.last().unwrap();
        let vs = VarStore::new(Device::Cpu);
        let mut norm =
            nn::layer_norm(vs.root() / "norm", vec![width], nn::LayerNormConfig { eps: 1e-3, ..Default::default() });
        tch::no_grad(|| {
            norm.ws.as_mut().unwrap().copy_(&(Tensor::randn([width], (Kind::Float, Device::Cpu)) * 0.5 + 1.0));
            norm.bs.as_mut().unwrap().copy_(&(Tensor::randn([width], (Kind::Float, Device::Cpu)) * 0.3));
        });
        let base = Tensor::randn(shape, (Kind::Float, Device::Cpu)) * 3.0 + 0.7;
        // `permuted`: a map in NCHW memory seen as [n, h, w, c], not contiguous (the decoder's first map), which the
        // op copies first; the other maps arrive channels-last, contiguous as `base` is.
        let x = if permuted { base.permute([0, 3, 1, 2]).contiguous().permute([0, 2, 3, 1]) } else { base };
        assert_eq!(path(&x, &norm), expected_path(width), "the kernel taken for {shape:?}");
        let upstream = Tensor::randn(shape, (Kind::Float, Device::Cpu));
        let run = |fused: bool| {
            let x = x.detach().set_requires_grad(true);
            for mut p in vs.trainable_variables() {
                p.zero_grad();
            }
            let (w, b) = (norm.ws.as_ref().unwrap(), norm.bs.as_ref().unwrap());
            // The C++ op itself, whatever SF_RSSM_FUSED says.
            let y = if fused { super::fused(&x, w, b, 1e-3) } else { x.apply(&norm).silu() };
            (&y * &upstream).sum(Kind::Float).backward();
            let grads = [x.grad(), norm.ws.as_ref().unwrap().grad(), norm.bs.as_ref().unwrap().grad()];
            (y.detach(), grads.map(|g| g.copy()))
        };
        let (y_fused, g_fused) = run(true);
        let (y_plain, g_plain) = run(false);
        let close = |a: &Tensor, b: &Tensor, what: &str| {
            let scale = b.abs().max().double_value(&[]).max(1.0);
            let diff = (a - b).abs().max().double_value(&[]);
            assert!(diff <= 2e-5 * scale, "{what} of {shape:?}: max difference {diff} at scale {scale}");
        };
        close(&y_fused, &y_plain, "output");
        for (what, (a, b)) in
            ["input gradient", "weight gradient", "bias gradient"].iter().zip(g_fused.iter().zip(&g_plain))
        {
            close(a, b, what);
        }
    }

    #[test]
    fn the_fused_norm_and_silu_equal_layer_norm_then_silu_with_their_gradients() {
        let _rng = crate::test_support::hold_rng();
        // Blocks of rows go to separate threads where libtorch has several (this machine's cores).
        compare(&[4, 256], false); // an MLP block in a time loop: one block, part of a group of eight rows
        compare(&[64, 8, 8, 16], true); // a 16-channel map, copied first
        compare(&[1027, 32], false); // blocks that end in part-filled groups of eight
        compare(&[3000, 13], false); // a width that is no multiple of 8: the portable rows
        compare(&[2, 5, 7, 1], false);
    }

    #[test]
    fn the_fused_op_runs_without_a_graph_and_keeps_non_finite_values() {
        let _rng = crate::test_support::hold_rng();
        // Float64 takes libtorch's ops, whatever the width.
        let mut vs64 = VarStore::new(Device::Cpu);
        let norm64 = nn::layer_norm(vs64.root() / "norm", vec![8], Default::default());
        vs64.double();
        assert_eq!(path(&Tensor::zeros([2, 8], (Kind::Double, Device::Cpu)), &norm64), Path::Libtorch);
        let vs = VarStore::new(Device::Cpu);
        let norm = nn::layer_norm(vs.root() / "norm", vec![8], Default::default());
        let x = Tensor::randn([3, 8], (Kind::Float, Device::Cpu));
        let _ = x.get(1).get(2).fill_(f64::NAN);
        let y = tch::no_grad(|| fused(&x, norm.ws.as_ref().unwrap(), norm.bs.as_ref().unwrap(), 1e-5));
        assert!(!y.requires_grad());
        let finite: Vec<bool> = y.isfinite().all_dim(-1, false).try_into().unwrap();
        assert_eq!(finite, [true, false, true], "a NaN spoils its own row only");
    }

    #[test]
    fn the_one_pass_draws_are_those_of_cumsum_compare_and_one_hot() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(3);
        let (rows, classes) = (5000, 16);
        let probs = Tensor::rand([rows, classes], (Kind::Float, Device::Cpu)).softmax(-1, Kind::Float);
        let _ = probs.get(7).fill_(f64::NAN); // no draw below a NaN: the first class
        let _ = probs.get(8).zero_(); // nothing below any uniform: clamped to the last class
        let uniform = Tensor::rand([rows], (Kind::Float, Device::Cpu));
        // A uniform exactly on a cumulative sum: `<` decides.
        uniform.get(9).copy_(&probs.get(9).cumsum(0, Kind::Float).get(3));
        let below = probs.cumsum(-1, Kind::Float).lt_tensor(&uniform.unsqueeze(-1));
        let index = below.sum_dim_intlist(-1, false, Kind::Int64).clamp_max(classes - 1);
        let expected = index.one_hot(classes).to_kind(Kind::Float);
        let drawn = onehot_sample(&probs, &uniform);
        assert_eq!(drawn.size(), [rows, classes]);
        assert!(
            drawn.equal(&expected),
            "{} draws differ",
            (drawn - &expected).abs().sum(Kind::Float).double_value(&[]) / 2.0
        );
        let three_d = onehot_sample(&probs.view([50, 100, classes]), &uniform.view([50, 100]));
        assert!(three_d.view([rows, classes]).equal(&expected));
        let double = onehot_sample(&probs.to_kind(Kind::Double), &uniform.to_kind(Kind::Double));
        assert!(double.equal(&expected), "libtorch's ops for other types");
    }

    #[test]
    #[should_panic(expected = "onehot_sample: 6 categoricals but 5 uniforms")]
    fn a_cpp_error_reaches_rust_as_a_panic_with_its_message() {
        let probs = Tensor::full([2, 3, 4], 0.25, (Kind::Float, Device::Cpu));
        let _ = onehot_sample(&probs, &Tensor::zeros([5], (Kind::Float, Device::Cpu)));
    }
}
