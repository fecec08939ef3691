//! The node's control path at batch one in plain Rust: the camera encoder, the measurement encoder, the fast
//! branch's posterior and the actor. libtorch spends about 250 us of per-call overhead on each oneDNN convolution
//! at batch one (more than the arithmetic: the `cpu` preset's four layers are about 4 MFLOP), LayerNorm over 8
//! channels at 1024 positions another 100 us, and some 25 us on each of the forty small ops of a posterior step.
//! Here each convolution is a loop over output positions that adds each window pixel's weight rows to the
//! outputs (vectorised along the output channels, with AVX2 and FMA where the CPU has them), then the channel
//! LayerNorm and SiLU in place, channels-last throughout; the heads are matrix-vector products. The weights are copied from the model once per loaded checkpoint; each part equals its libtorch
//! counterpart to float tolerance (tested). Training and everything off the control path stay in libtorch.
use anyhow::{Result, bail};
use rand::Rng;
use tch::Tensor;

use super::behavior::Actor;
use super::nets::{ConvEncoder, LN_EPS, Mlp, normalised_rgb};
use super::world_model::{MEASUREMENTS, WorldModel};
use crate::config::ImageNorm;

const KERNEL: usize = 4;

struct Layer {
    channels_in: usize,
    channels_out: usize,
    side_in: usize,
    side_out: usize,
    /// `[(ky, kx, c_in), c_out]`, row-major: the im2col rows times this are the outputs.
    weight: Vec<f32>,
    norm_weight: Vec<f32>,
    norm_bias: Vec<f32>,
}

pub struct PlainEncoder {
    layers: Vec<Layer>,
    norm: ImageNorm,
}

fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    Ok(Vec::<f32>::try_from(t.to_device(tch::Device::Cpu).to_kind(tch::Kind::Float).contiguous().flatten(0, -1))?)
}

impl PlainEncoder {
    pub fn of(encoder: &ConvEncoder, image_size: usize) -> Result<Self> {
        let mut layers = Vec::new();
        let mut side_in = image_size;
        for (conv, norm_weight, norm_bias) in encoder.layers() {
            let size = conv.size();
            let [channels_out, channels_in, ky, kx] = size[..] else { bail!("a conv weight of shape {size:?}") };
            if (ky, kx) != (KERNEL as i64, KERNEL as i64) {
                bail!("a conv kernel of {ky}x{kx}, the plain encoder has 4x4");
            }
            let (channels_in, channels_out) = (channels_in as usize, channels_out as usize);
            let torch_order = to_vec(conv)?; // [c_out, c_in, ky, kx]
            let mut weight = vec![0f32; torch_order.len()];
            for co in 0..channels_out {
                for ci in 0..channels_in {
                    for k in 0..KERNEL * KERNEL {
                        weight[(k * channels_in + ci) * channels_out + co] =
                            torch_order[(co * channels_in + ci) * KERNEL * KERNEL + k];
                    }
                }
            }
            layers.push(Layer {
                channels_in,
                channels_out,
                side_in,
                side_out: side_in / 2,
                weight,
                norm_weight: to_vec(norm_weight)?,
                norm_bias: to_vec(norm_bias)?,
            });
            side_in /= 2;
        }
        Ok(PlainEncoder { layers, norm: encoder.norm })
    }

    /// An `rgb8` frame (`[side, side, 3]`, the size the model was built for) -> the embedding, in the order
    /// `ConvEncoder::encode` flattens it (channel, row, column).
    pub fn encode(&self, rgb: &[u8]) -> Vec<f32> {
        let mut x = normalised_rgb(rgb, self.norm);
        for layer in &self.layers {
            x = layer.forward(&x);
        }
        let last = self.layers.last().expect("four layers");
        let positions = last.side_out * last.side_out;
        let mut out = vec![0f32; x.len()];
        for (p, row) in x.chunks_exact(last.channels_out).enumerate() {
            for (c, v) in row.iter().enumerate() {
                out[c * positions + p] = *v;
            }
        }
        out
    }
}

impl Layer {
    /// `x` `[side_in, side_in, c_in]` -> `[side_out, side_out, c_out]`: stride 2, padding 1.
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut y = vec![0f32; self.side_out * self.side_out * self.channels_out];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // Safety: the CPU has the features the function is compiled for.
            unsafe { self.convolve_avx2(x, &mut y) };
            return self.finish(y);
        }
        self.convolve(x, &mut y);
        self.finish(y)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn convolve_avx2(&self, x: &[f32], y: &mut [f32]) {
        self.convolve(x, y)
    }

    /// The convolution by output position: each input pixel in the 4x4 window adds its channels' rows of the
    /// weight to the position's outputs, a loop along contiguous outputs that the compiler vectorises.
    #[inline(always)]
    fn convolve(&self, x: &[f32], y: &mut [f32]) {
        let (cin, cout, side_in, side_out) = (self.channels_in, self.channels_out, self.side_in, self.side_out);
        for oy in 0..side_out {
            for ox in 0..side_out {
                let out = &mut y[(oy * side_out + ox) * cout..][..cout];
                for ky in 0..KERNEL {
                    let iy = (2 * oy + ky).wrapping_sub(1);
                    if iy >= side_in {
                        continue;
                    }
                    for kx in 0..KERNEL {
                        let ix = (2 * ox + kx).wrapping_sub(1);
                        if ix >= side_in {
                            continue;
                        }
                        let pixel = &x[(iy * side_in + ix) * cin..][..cin];
                        let weights = &self.weight[(ky * KERNEL + kx) * cin * cout..][..cin * cout];
                        for (v, row) in pixel.iter().zip(weights.chunks_exact(cout)) {
                            for (o, w) in out.iter_mut().zip(row) {
                                *o += v * w;
                            }
                        }
                    }
                }
            }
        }
    }

    fn finish(&self, mut y: Vec<f32>) -> Vec<f32> {
        for row in y.chunks_exact_mut(self.channels_out) {
            norm_silu(row, &self.norm_weight, &self.norm_bias);
        }
        y
    }
}

/// A Linear layer stored `[inputs, outputs]` row-major, so a product runs along contiguous outputs.
struct Dense {
    outputs: usize,
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
}

impl Dense {
    fn of(weight: &Tensor, bias: Option<&Tensor>) -> Result<Self> {
        let size = weight.size();
        let [outputs, _inputs] = size[..] else { bail!("a Linear weight of shape {size:?}") };
        Ok(Dense { outputs: outputs as usize, weight: to_vec(&weight.tr())?, bias: bias.map(to_vec).transpose()? })
    }

    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut y = self.bias.clone().unwrap_or_else(|| vec![0.0; self.outputs]);
        for (xi, row) in x.iter().zip(self.weight.chunks_exact(self.outputs)) {
            for (yo, w) in y.iter_mut().zip(row) {
                *yo += xi * w;
            }
        }
        y
    }
}

/// `SiLU(LN(x))` in place, over the whole slice.
fn norm_silu(x: &mut [f32], weight: &[f32], bias: &[f32]) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let scale = 1.0 / (var + LN_EPS as f32).sqrt();
    for ((v, g), b) in x.iter_mut().zip(weight).zip(bias) {
        let normed = (*v - mean) * scale * g + b;
        *v = normed / (1.0 + fast_exp(-normed));
    }
}

/// e^x to about 2 ulp, branch-free so that loops over it vectorise: x = n ln2 + r with |r| <= ln2 / 2, a degree-6
/// polynomial for e^r, and 2^n put into the exponent bits. libm's `exp` per element was most of the encoder's
/// time (15k SiLUs per frame at the `cpu` preset).
fn fast_exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E).round();
    // ln 2 in two parts (Cody and Waite), so that r keeps its low bits.
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// An [`Mlp`]: NormLinear blocks, then the output Linear.
struct PlainMlp {
    blocks: Vec<(Dense, Vec<f32>, Vec<f32>)>,
    out: Dense,
}

impl PlainMlp {
    fn of(mlp: &Mlp) -> Result<Self> {
        let (blocks, (out_weight, out_bias)) = mlp.parts();
        let blocks = blocks
            .into_iter()
            .map(|(w, g, b)| Ok((Dense::of(w, None)?, to_vec(g)?, to_vec(b)?)))
            .collect::<Result<_>>()?;
        Ok(PlainMlp { blocks, out: Dense::of(out_weight, out_bias)? })
    }

    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let hidden = self.blocks.iter().fold(x.to_vec(), |x, (dense, g, b)| {
            let mut y = dense.forward(&x);
            norm_silu(&mut y, g, b);
            y
        });
        self.out.forward(&hidden)
    }
}

/// symlog(measurements / scales) of the first `scales.len()` measurements, as the world model feeds them to its
/// encoder and the actor.
fn scaled_measurements(measurements: &[f32; MEASUREMENTS as usize], scales: &[f32]) -> Vec<f32> {
    let scaled = measurements.iter().zip(scales);
    scaled.map(|(m, s)| (m / s).signum() * (m / s).abs().ln_1p()).collect()
}

/// What one control step computed: the observation's embedding, the fast posterior's drawn one-hot latent
/// (`[stoch * classes]`) and the action, clamped to [-1, 1].
pub struct FastStep {
    pub embed: Vec<f32>,
    pub z: Vec<f32>,
    pub action: [f32; 2],
}

/// The control path of a loaded model: embedding, fast posterior on an advanced state, actor.
pub struct PlainFastPath {
    encoder: PlainEncoder,
    measurement_encoder: Option<PlainMlp>,
    /// The scales of the measurements the embedding reads (none; the speed's; all).
    measurement_scales: Vec<f32>,
    /// The measurements' reconstruction from the features, where the actor reads it beside them
    /// (`model.actor_measurements: reconstructed`); `None`, it reads the observed ones.
    measurement_decoder: Option<PlainMlp>,
    posterior: PlainMlp,
    stoch: usize,
    classes: usize,
    unimix: f32,
    actor: PlainMlp,
    std_offset: f32,
}

impl PlainFastPath {
    pub fn of(model: &WorldModel, actor: &Actor) -> Result<Self> {
        let (posterior, stoch, classes, unimix) = model.rssm.fast.posterior_head();
        let (actor_net, std_offset) = actor.head();
        let measurement_encoder = model.measurement_encoder().map(PlainMlp::of).transpose()?;
        let measurement_decoder = model.actor_reconstruction().map(PlainMlp::of).transpose()?;
        Ok(PlainFastPath {
            encoder: PlainEncoder::of(&model.encoder, model.config.image_size as usize)?,
            measurement_scales: model.config.measurement_scales[..model.config.measurement_inputs() as usize].to_vec(),
            measurement_encoder,
            measurement_decoder,
            posterior: PlainMlp::of(posterior)?,
            stoch: stoch as usize,
            classes: classes as usize,
            unimix: unimix as f32,
            actor: PlainMlp::of(actor_net)?,
            std_offset: std_offset as f32,
        })
    }

    /// `WorldModel::embed` of one frame and its measurements.
    pub fn embed(&self, rgb: &[u8], measurements: &[f32; MEASUREMENTS as usize]) -> Vec<f32> {
        let mut embed = self.encoder.encode(rgb);
        if let Some(mlp) = &self.measurement_encoder {
            embed.extend(mlp.forward(&scaled_measurements(measurements, &self.measurement_scales)));
        }
        embed
    }

    /// The fast posterior's unimixed probabilities `[stoch * classes]` at deterministic state `h`.
    pub fn posterior_probs(&self, h: &[f32], embed: &[f32]) -> Vec<f32> {
        let mut logits = self.posterior.forward(&[h, embed].concat());
        for group in logits.chunks_exact_mut(self.classes) {
            let max = group.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let total: f32 = group.iter().map(|l| (l - max).exp()).sum();
            for l in group.iter_mut() {
                *l = (*l - max).exp() / total * (1.0 - self.unimix) + self.unimix / self.classes as f32;
            }
        }
        logits
    }

    /// The actor's mean and std at features `[h, z]` and the step's observed `measurements`
    /// (`WorldModel::actor_input`).
    pub fn action_distribution(
        &self,
        features: &[f32],
        measurements: &[f32; MEASUREMENTS as usize],
    ) -> ([f32; 2], [f32; 2]) {
        let mut input = features.to_vec();
        match &self.measurement_decoder {
            Some(mlp) => input.extend(mlp.forward(features)),
            None => input.extend(scaled_measurements(measurements, &self.measurement_scales)),
        }
        let out = self.actor.forward(&input);
        let std = |s: f32| 0.9 / (1.0 + (-(s + self.std_offset)).exp()) + 0.1;
        ([out[0].tanh(), out[1].tanh()], [std(out[2]), std(out[3])])
    }

    /// One control step from the advanced deterministic state `h`: z sampled from the posterior (as in
    /// training), the action sampled from the actor or, `greedy`, its mean.
    pub fn step(
        &self,
        rgb: &[u8],
        measurements: &[f32; MEASUREMENTS as usize],
        h: &[f32],
        greedy: bool,
        rng: &mut impl Rng,
    ) -> FastStep {
        let embed = self.embed(rgb, measurements);
        let probs = self.posterior_probs(h, &embed);
        let mut z = vec![0f32; probs.len()];
        for (group, onehot) in probs.chunks_exact(self.classes).zip(z.chunks_exact_mut(self.classes)) {
            // Inverse CDF with one uniform; the last class takes what rounding leaves.
            let u: f32 = rng.random();
            let mut cumulative = 0.0;
            let chosen = group.iter().position(|p| {
                cumulative += p;
                u < cumulative
            });
            onehot[chosen.unwrap_or(self.classes - 1)] = 1.0;
        }
        debug_assert_eq!(z.len(), self.stoch * self.classes);
        let (mean, std) = self.action_distribution(&[h, &z].concat(), measurements);
        let action = std::array::from_fn(|i| {
            let drawn = if greedy { mean[i] } else { mean[i] + std[i] * standard_normal(rng) };
            drawn.clamp(-1.0, 1.0)
        });
        FastStep { embed, z, action }
    }
}

/// A standard normal draw (Box-Muller).
fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use tch::nn::VarStore;
    use tch::{Device, Kind};

    /// Norm weights and biases away from their 1 and 0 initialisation, and the actor's output layer from its
    /// near-zero start, so the comparisons see their order and scale.
    fn perturb(vs: &VarStore) {
        tch::no_grad(|| {
            for (name, mut var) in vs.variables() {
                if name.contains("norm") || name.starts_with("actor.") {
                    var.copy_(&(Tensor::randn(var.size(), (Kind::Float, Device::Cpu)) * 0.5 + 1.0));
                }
            }
        });
    }

    #[test]
    fn fast_exp_is_exp_to_float_precision() {
        for i in -8700..=8800 {
            let x = i as f32 / 100.0;
            let (ours, libm) = (fast_exp(x), x.exp());
            assert!((ours - libm).abs() <= 4.0 * f32::EPSILON * libm, "exp({x}): {ours} against {libm}");
        }
        assert!(fast_exp(-1000.0) < 1e-37 && fast_exp(1000.0).is_finite());
    }

    fn max_difference(ours: &[f32], torch: &Tensor) -> f64 {
        let ours = Tensor::from_slice(ours).view(torch.size().as_slice());
        (&ours - torch).abs().max().double_value(&[])
    }

    #[test]
    fn the_plain_encoder_equals_the_torch_encoder() {
        let _rng = crate::test_support::hold_rng();
        for norm in [ImageNorm::Centred, ImageNorm::PerFrame] {
            tch::manual_seed(3);
            let vs = VarStore::new(Device::Cpu);
            let encoder = ConvEncoder::new(vs.root() / "encoder", 8, 64, norm);
            perturb(&vs);
            let plain = PlainEncoder::of(&encoder, 64).expect("four 4x4 layers");
            // Channels of different spreads and means, so a per-frame norm that mixed them up would show.
            let gains = Tensor::from_slice(&[1.0f32, 0.5, 0.2]);
            let image = (Tensor::rand([1, 64, 64, 3], (Kind::Float, Device::Cpu)) * 255.0 * gains).to_kind(Kind::Uint8);
            let torch = tch::no_grad(|| encoder.encode(&image));
            let rgb = Vec::<u8>::try_from(image.flatten(0, -1)).expect("bytes");
            let err = max_difference(&plain.encode(&rgb), &torch);
            assert!(err < 1e-4, "{norm:?}: max difference {err}");
            assert!(torch.abs().max().double_value(&[]) > 0.1, "{norm:?}: a non-trivial embedding");
        }
    }

    #[test]
    fn the_plain_control_path_equals_the_torch_model() {
        let _rng = crate::test_support::hold_rng();
        // Both actor inputs, and scales other than the defaults, which both paths must read from the config.
        let scaled = "model.measurement_scales=[2.0, 0.5, 0.1, 4.0, 1.0]";
        for (actor_reads, scales) in [("observed", None), ("reconstructed", None), ("observed", Some(scaled))] {
            let mut overrides = vec![format!("model.actor_measurements={actor_reads}")];
            overrides.extend(scales.map(String::from));
            let config = crate::config::Config::resolve(&["cpu".to_string()], &overrides).expect("the cpu preset");
            assert!(config.model.measurements, "the preset reads measurements: both heads are compared");
            compare_control_paths(&config);
        }
    }

    fn compare_control_paths(config: &crate::config::Config) {
        tch::manual_seed(4);
        let vs = VarStore::new(Device::Cpu);
        let model = WorldModel::new(&vs.root(), &config.model);
        let behavior = crate::model::behavior::Behavior::new(&vs.root(), &config.model, &config.behavior);
        perturb(&vs);
        let plain = PlainFastPath::of(&model, &behavior.actor).expect("fits");
        let image = Tensor::randint(256, [1, 64, 64, 3], (Kind::Uint8, Device::Cpu));
        let rgb = Vec::<u8>::try_from(image.flatten(0, -1)).expect("bytes");
        let measurements = [12.0f32, -0.4, 0.02, 35.0, -3.0];
        let measured = Tensor::from_slice(&measurements).view([1, MEASUREMENTS]);
        let deter = config.model.deter;
        let h = Tensor::randn([1, deter], (Kind::Float, Device::Cpu)).tanh();
        let h_values = Vec::<f32>::try_from(h.flatten(0, -1)).expect("floats");
        tch::no_grad(|| {
            let embed = model.embed(&image, &measured);
            let ours = plain.embed(&rgb, &measurements);
            assert!(max_difference(&ours, &embed) < 1e-4, "embedding");
            let evidence = model.rssm.fast.evidence(&embed);
            let probs = model.rssm.fast.posterior_logits(&h, &evidence).exp().flatten(1, -1);
            let err = max_difference(&plain.posterior_probs(&h_values, &ours), &probs);
            assert!(err < 1e-5, "posterior probabilities: {err}");
            let mut rng = rand::rngs::StdRng::seed_from_u64(0);
            let step = plain.step(&rgb, &measurements, &h_values, true, &mut rng);
            for group in step.z.chunks_exact(config.model.classes as usize) {
                assert_eq!(group.iter().sum::<f32>(), 1.0);
                assert!(group.iter().all(|v| *v == 0.0 || *v == 1.0), "one-hot");
            }
            let z = Tensor::from_slice(&step.z).view([1, -1]);
            let features = Tensor::cat(&[&h, &z], -1);
            let (mean, std) = behavior.actor.distribution(&model.actor_input(&features, Some(&measured)));
            let (plain_mean, plain_std) =
                plain.action_distribution(&[h_values.as_slice(), &step.z].concat(), &measurements);
            assert!(max_difference(&plain_mean, &mean) < 1e-5 && max_difference(&plain_std, &std) < 1e-5);
            assert!(mean.abs().max().double_value(&[]) > 0.05, "a non-trivial mean");
            assert_eq!(step.action, plain_mean.map(|m| m.clamp(-1.0, 1.0)), "greedy takes the mean");
        });
    }
}
