//! Layers of DreamerV3 "small" (2023): linear + LayerNorm + SiLU blocks, the 64x64 conv encoder and decoder.
use tch::Tensor;
use tch::nn::{self, Module};

use super::fused::norm_silu;
use super::precision;
use crate::config::ImageNorm;

/// Every convolution's stride and padding (k4): each halves or doubles the map.
const CONV_STRIDE: i64 = 2;
const CONV_PADDING: i64 = 1;

/// DreamerV3's LayerNorm epsilon.
pub const LN_EPS: f64 = 1e-3;

fn ln_config() -> nn::LayerNormConfig {
    nn::LayerNormConfig { eps: LN_EPS, ..Default::default() }
}

fn no_bias() -> nn::LinearConfig {
    nn::LinearConfig { bias: false, ..Default::default() }
}

/// `SiLU(LN(W x))`, the Linear without bias since the norm follows.
#[derive(Debug)]
pub struct NormLinear {
    linear: nn::Linear,
    norm: nn::LayerNorm,
}

impl NormLinear {
    pub fn new(p: nn::Path, inputs: i64, outputs: i64) -> Self {
        NormLinear {
            linear: nn::linear(&p / "linear", inputs, outputs, no_bias()),
            norm: nn::layer_norm(&p / "norm", vec![outputs], ln_config()),
        }
    }

    /// `LN(W x + b)`: with the bias the layer keeps the size of a low-dimensional input (the action), which a
    /// norm after a bias-free product divides away.
    pub fn biased(p: nn::Path, inputs: i64, outputs: i64) -> Self {
        NormLinear {
            linear: nn::linear(&p / "linear", inputs, outputs, Default::default()),
            norm: nn::layer_norm(&p / "norm", vec![outputs], ln_config()),
        }
    }

    /// `LN(W x)` without the activation (the GRU gates).
    pub fn normed(&self, x: &Tensor) -> Tensor {
        precision::linear(x, &self.linear).apply(&self.norm)
    }
}

impl Module for NormLinear {
    fn forward(&self, x: &Tensor) -> Tensor {
        norm_silu(&precision::linear(x, &self.linear), &self.norm, LN_EPS)
    }
}

/// A layer's weight (Linear `[out, in]` or convolution `[out, in, k, k]`) and its LayerNorm's weight and bias.
pub type NormedWeights<'a> = (&'a Tensor, &'a Tensor, &'a Tensor);

/// The width and depth of an MLP head (actor, critic, reward, continuation).
#[derive(Debug, Clone, Copy)]
pub struct HeadSizes {
    pub units: i64,
    pub layers: usize,
}

/// `layers` NormLinear blocks of width `units`, then a plain Linear to `outputs` whose initial weights are
/// scaled by `out_scale` (DreamerV3's `outscale`: 0 zero-initialises the reward and critic heads, 0.01 starts the
/// actor near its zero mean; a scaled layer's bias starts at zero).
#[derive(Debug)]
pub struct Mlp {
    blocks: Vec<NormLinear>,
    out: nn::Linear,
}

impl Mlp {
    pub fn new(p: nn::Path, inputs: i64, units: i64, layers: usize, outputs: i64, out_scale: f64) -> Self {
        let blocks = (0..layers)
            .map(|i| NormLinear::new(&p / format!("layer{i}"), if i == 0 { inputs } else { units }, units))
            .collect();
        let last = if layers == 0 { inputs } else { units };
        let config = if out_scale == 0.0 {
            nn::LinearConfig { ws_init: nn::Init::Const(0.0), bs_init: Some(nn::Init::Const(0.0)), bias: true }
        } else {
            nn::LinearConfig::default()
        };
        let mut out = nn::linear(&p / "out", last, outputs, config);
        if out_scale != 0.0 && out_scale != 1.0 {
            tch::no_grad(|| {
                let _ = out.ws.g_mul_scalar_(out_scale);
                if let Some(bs) = out.bs.as_mut() {
                    let _ = bs.zero_();
                }
            });
        }
        Mlp { blocks, out }
    }
}

impl Mlp {
    /// Each block's weights, and the output Linear's weight and bias: what a forward pass outside libtorch needs.
    pub fn parts(&self) -> (Vec<NormedWeights<'_>>, (&Tensor, Option<&Tensor>)) {
        let blocks =
            self.blocks.iter().filter_map(|b| Some((&b.linear.ws, b.norm.ws.as_ref()?, b.norm.bs.as_ref()?))).collect();
        (blocks, (&self.out.ws, self.out.bs.as_ref()))
    }

    /// The first block's Linear weight `[units, inputs]`, for callers that compute its product in parts.
    pub fn first_weight(&self) -> &Tensor {
        &self.blocks.first().expect("an MLP with a hidden layer").linear.ws
    }

    /// The MLP given `W x`, its first block's Linear output, computed by the caller (see [`Self::first_weight`]).
    pub fn forward_after_first_linear(&self, first: &Tensor) -> Tensor {
        let (head, rest) = self.blocks.split_first().expect("an MLP with a hidden layer");
        let x = norm_silu(first, &head.norm, LN_EPS);
        precision::linear(&rest.iter().fold(x, |h, b| h.apply(b)), &self.out)
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        precision::linear(&self.blocks.iter().fold(x.shallow_clone(), |h, b| h.apply(b)), &self.out)
    }
}

/// LayerNorm over the channel axis of `[n, c, h, w]`, then SiLU. The maps are mostly channels-last in memory
/// (the encoder's input is a permuted `[n, h, w, 3]`, the output of this norm is one, and convolutions keep the
/// layout), so the channels are the contiguous axis the fused op normalises; the decoder's first map is copied.
#[derive(Debug)]
struct ChannelNorm(nn::LayerNorm);

impl ChannelNorm {
    fn norm_silu(&self, x: &Tensor) -> Tensor {
        norm_silu(&x.permute([0, 2, 3, 1]), &self.0, LN_EPS).permute([0, 3, 1, 2])
    }
}

/// A clear far-camera frame's spread per channel in [0, 1] units (0.125, 0.108, 0.146 on highway-fast-v0): what
/// `ImageNorm::PerFrame` scales each channel to, so the reconstruction loss keeps about the size it has on centred
/// pixels.
const PER_FRAME_SPREAD: f64 = 0.125;
/// Added to a channel's spread before dividing, in [0, 1] units (one grey level): a flat frame stays flat, and
/// a sunset's blue channel (a clear spread of 0.146 at a gain of 0.47) keeps 94% of its spread.
const PER_FRAME_SPREAD_FLOOR: f64 = 0.004;

/// uint8 frames `[..., h, w, 3]` -> float, centred at zero: what the encoder reads and the decoder reconstructs.
pub fn normalised_pixels(images: &Tensor, norm: ImageNorm) -> Tensor {
    let x = images.to_kind(tch::Kind::Float) / 255.0;
    match norm {
        ImageNorm::Centred => x - 0.5,
        ImageNorm::PerFrame => {
            let pixels = [-3i64, -2].as_slice();
            let mean = x.mean_dim(pixels, true, tch::Kind::Float);
            let spread = x.std_dim(pixels, false, true) + PER_FRAME_SPREAD_FLOOR;
            (x - mean) / spread * PER_FRAME_SPREAD
        }
    }
}

/// `normalised_pixels` of one `rgb8` frame `[h, w, 3]`, row-major, for the plain control path.
pub fn normalised_rgb(rgb: &[u8], norm: ImageNorm) -> Vec<f32> {
    let mut x: Vec<f32> = rgb.iter().map(|&v| f32::from(v) / 255.0).collect();
    match norm {
        ImageNorm::Centred => x.iter_mut().for_each(|v| *v -= 0.5),
        ImageNorm::PerFrame => {
            let pixels = (x.len() / 3) as f64;
            for c in 0..3 {
                let channel = || x.iter().skip(c).step_by(3).map(|&v| f64::from(v));
                let mean = channel().sum::<f64>() / pixels;
                let variance = channel().map(|v| (v - mean).powi(2)).sum::<f64>() / pixels;
                let gain = PER_FRAME_SPREAD / (variance.sqrt() + PER_FRAME_SPREAD_FLOOR);
                x.iter_mut().skip(c).step_by(3).for_each(|v| *v = ((f64::from(*v) - mean) * gain) as f32);
            }
        }
    }
    x
}

/// Four stride-2 k4 convolutions, channels depth x [1, 2, 4, 8], each with channel LayerNorm and SiLU:
/// 64x64x3 -> 4x4x8depth, flattened. Input pixels are uint8; they are normalised here (`normalised_pixels`).
#[derive(Debug)]
pub struct ConvEncoder {
    convs: Vec<(nn::Conv2D, ChannelNorm)>,
    pub output_size: i64,
    pub norm: ImageNorm,
}

impl ConvEncoder {
    pub fn new(p: nn::Path, depth: i64, image_size: i64, norm: ImageNorm) -> Self {
        let mut convs = Vec::new();
        let mut channels = 3;
        for (i, mult) in [1, 2, 4, 8].into_iter().enumerate() {
            let out = depth * mult;
            let config =
                nn::ConvConfig { stride: CONV_STRIDE, padding: CONV_PADDING, bias: false, ..Default::default() };
            let conv = nn::conv2d(&p / format!("conv{i}"), channels, out, 4, config);
            convs.push((conv, ChannelNorm(nn::layer_norm(&p / format!("norm{i}"), vec![out], ln_config()))));
            channels = out;
        }
        let side = image_size / 16;
        ConvEncoder { convs, output_size: channels * side * side, norm }
    }

    /// Each layer's convolution weight `[out, in, 4, 4]` and its LayerNorm's weight and bias.
    pub fn layers(&self) -> impl Iterator<Item = NormedWeights<'_>> {
        self.convs.iter().filter_map(|(conv, norm)| Some((&conv.ws, norm.0.ws.as_ref()?, norm.0.bs.as_ref()?)))
    }

    /// `images` `[n, h, w, 3]` uint8 -> `[n, output_size]`.
    pub fn encode(&self, images: &Tensor) -> Tensor {
        self.encode_pixels(&normalised_pixels(images, self.norm))
    }

    /// `pixels` `[n, h, w, 3]` as `normalised_pixels` made them with this encoder's norm -> `[n, output_size]`.
    pub fn encode_pixels(&self, pixels: &Tensor) -> Tensor {
        let x = pixels.permute([0, 3, 1, 2]); // [n, 3, h, w]
        let x = self
            .convs
            .iter()
            .fold(x, |x, (conv, norm)| norm.norm_silu(&precision::conv2d(&x, conv, CONV_STRIDE, CONV_PADDING)));
        x.flatten(1, -1)
    }
}

/// `Linear(feat -> 4x4x8depth)`, three stride-2 k4 transposed convolutions with LayerNorm and SiLU, a last one
/// to 3 channels, plus 0.5: the predicted image in [0, 1] units (compared with pixels / 255).
#[derive(Debug)]
pub struct ConvDecoder {
    input: nn::Linear,
    deconvs: Vec<(nn::ConvTranspose2D, Option<ChannelNorm>)>,
    depth: i64,
    side: i64,
}

impl ConvDecoder {
    pub fn new(p: nn::Path, features: i64, depth: i64, image_size: i64) -> Self {
        let side = image_size / 16;
        let input = nn::linear(&p / "input", features, side * side * 8 * depth, Default::default());
        let mut deconvs = Vec::new();
        let channels = [8 * depth, 4 * depth, 2 * depth, depth, 3];
        for i in 0..4 {
            let last = i == 3;
            let config = nn::ConvTransposeConfig {
                stride: CONV_STRIDE,
                padding: CONV_PADDING,
                bias: last,
                ..Default::default()
            };
            let deconv = nn::conv_transpose2d(&p / format!("deconv{i}"), channels[i], channels[i + 1], 4, config);
            let norm = (!last)
                .then(|| ChannelNorm(nn::layer_norm(&p / format!("norm{i}"), vec![channels[i + 1]], ln_config())));
            deconvs.push((deconv, norm));
        }
        ConvDecoder { input, deconvs, depth, side }
    }

    /// `feat` `[n, features]` -> `[n, h, w, 3]` in [0, 1] units.
    pub fn decode(&self, feat: &Tensor) -> Tensor {
        self.decode_centered(feat) + 0.5
    }

    /// The image less 0.5 (`[n, h, w, 3]`), which the loss compares with centred pixels: one pass fewer over
    /// the largest activation.
    pub fn decode_centered(&self, feat: &Tensor) -> Tensor {
        let n = feat.size()[0];
        let x = precision::linear(feat, &self.input).view([n, 8 * self.depth, self.side, self.side]);
        let x = self.deconvs.iter().fold(x, |x, (deconv, norm)| {
            let y = precision::conv_transpose2d(&x, deconv, CONV_STRIDE, CONV_PADDING);
            match norm {
                Some(norm) => norm.norm_silu(&y),
                None => y,
            }
        });
        x.permute([0, 2, 3, 1])
    }
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind, Tensor};

    use super::*;

    /// A camera frame's mean pixel distance from another, in units of the clear frame's spread.
    fn distance(a: &Tensor, b: &Tensor) -> f64 {
        ((a - b).abs().mean(Kind::Float) / a.std(false)).double_value(&[])
    }

    #[test]
    fn per_frame_normalisation_divides_away_a_lights_colour_and_a_loss_of_contrast() {
        tch::manual_seed(5);
        let frame = (Tensor::rand([64, 64, 3], (Kind::Float, Device::Cpu)) * 160.0 + 40.0).round();
        // The sunset's per-channel gain of sim_bridge.conditions and a haze pulling every pixel halfway to grey.
        let sunset = (&frame * Tensor::from_slice(&[0.81f32, 0.64, 0.47])).round();
        let hazy = (&frame * 0.5 + 75.0).round();
        let u8 = |t: &Tensor| t.to_kind(Kind::Uint8);
        for weathered in [&sunset, &hazy] {
            let centred = distance(
                &normalised_pixels(&u8(&frame), ImageNorm::Centred),
                &normalised_pixels(&u8(weathered), ImageNorm::Centred),
            );
            let per_frame = distance(
                &normalised_pixels(&u8(&frame), ImageNorm::PerFrame),
                &normalised_pixels(&u8(weathered), ImageNorm::PerFrame),
            );
            assert!(centred > 0.4, "the weather moves the centred frame: {centred}");
            assert!(per_frame < 0.05, "the per-frame norm divides it away: {per_frame} (centred {centred})");
        }
    }

    #[test]
    fn per_frame_normalisation_keeps_a_flat_frame_finite_and_flat() {
        let flat = Tensor::full([2, 8, 8, 3], 90, (Kind::Uint8, Device::Cpu));
        let x = normalised_pixels(&flat, ImageNorm::PerFrame);
        assert_eq!(x.abs().max().double_value(&[]), 0.0);
        let rgb = normalised_rgb(&[90u8; 8 * 8 * 3], ImageNorm::PerFrame);
        assert!(rgb.iter().all(|v| *v == 0.0));
    }
}
