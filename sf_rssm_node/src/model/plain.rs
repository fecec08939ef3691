//! The camera encoder at batch one in plain Rust, for the node's control path. libtorch spends about 250 us of
//! per-call overhead on each oneDNN convolution at batch one (more than the arithmetic: the `cpu` preset's four
//! layers are about 4 MFLOP), and LayerNorm over 8 channels at 1024 positions another 100 us. Here each layer is
//! an im2col copy, one sgemm (`matrixmultiply`, whose kernels use AVX and FMA where the CPU has them) and the
//! channel LayerNorm and SiLU in place, in the channels-last layout throughout. The weights are copied from the
//! model's [`ConvEncoder`] once per loaded checkpoint; the result equals `ConvEncoder::encode` to float tolerance
//! (tested).
use anyhow::{Result, bail};
use tch::Tensor;

use super::nets::{ConvEncoder, LN_EPS};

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
        Ok(PlainEncoder { layers })
    }

    /// An `rgb8` frame (`[side, side, 3]`, the size the model was built for) -> the embedding, in the order
    /// `ConvEncoder::encode` flattens it (channel, row, column).
    pub fn encode(&self, rgb: &[u8]) -> Vec<f32> {
        let mut x: Vec<f32> = rgb.iter().map(|&v| f32::from(v) / 255.0 - 0.5).collect();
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
        let (cin, cout, side_in, side_out) = (self.channels_in, self.channels_out, self.side_in, self.side_out);
        let k = KERNEL * KERNEL * cin;
        let positions = side_out * side_out;
        let mut columns = vec![0f32; positions * k];
        for oy in 0..side_out {
            for ox in 0..side_out {
                let row = &mut columns[(oy * side_out + ox) * k..][..k];
                for ky in 0..KERNEL {
                    let iy = (2 * oy + ky).wrapping_sub(1);
                    if iy >= side_in {
                        continue;
                    }
                    for kx in 0..KERNEL {
                        let ix = (2 * ox + kx).wrapping_sub(1);
                        if ix < side_in {
                            let from = (iy * side_in + ix) * cin;
                            row[(ky * KERNEL + kx) * cin..][..cin].copy_from_slice(&x[from..from + cin]);
                        }
                    }
                }
            }
        }
        let mut y = vec![0f32; positions * cout];
        // Safety: the slices hold exactly m x k, k x n and m x n floats with the strides given.
        unsafe {
            matrixmultiply::sgemm(
                positions,
                k,
                cout,
                1.0,
                columns.as_ptr(),
                k as isize,
                1,
                self.weight.as_ptr(),
                cout as isize,
                1,
                0.0,
                y.as_mut_ptr(),
                cout as isize,
                1,
            );
        }
        for row in y.chunks_exact_mut(cout) {
            let mean = row.iter().sum::<f32>() / cout as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / cout as f32;
            let scale = 1.0 / (var + LN_EPS as f32).sqrt();
            for ((v, g), b) in row.iter_mut().zip(&self.norm_weight).zip(&self.norm_bias) {
                let normed = (*v - mean) * scale * g + b;
                *v = normed / (1.0 + (-normed).exp());
            }
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::VarStore;
    use tch::{Device, Kind};

    #[test]
    fn the_plain_encoder_equals_the_torch_encoder() {
        tch::manual_seed(3);
        let vs = VarStore::new(Device::Cpu);
        let encoder = ConvEncoder::new(vs.root() / "encoder", 8, 64);
        // Norm weights and biases away from their 1 and 0 initialisation, so the test sees their order.
        tch::no_grad(|| {
            for (name, mut var) in vs.variables() {
                if name.contains("norm") {
                    var.copy_(&(Tensor::randn(var.size(), (Kind::Float, Device::Cpu)) * 0.5 + 1.0));
                }
            }
        });
        let plain = PlainEncoder::of(&encoder, 64).expect("four 4x4 layers");
        let image = Tensor::randint(256, [1, 64, 64, 3], (Kind::Uint8, Device::Cpu));
        let torch = tch::no_grad(|| encoder.encode(&image));
        let rgb = Vec::<u8>::try_from(image.flatten(0, -1)).expect("bytes");
        let ours = Tensor::from_slice(&plain.encode(&rgb)).view([1, -1]);
        assert_eq!(ours.size(), torch.size());
        let err = (&ours - &torch).abs().max().double_value(&[]);
        assert!(err < 1e-4, "max difference {err}");
        assert!(torch.abs().max().double_value(&[]) > 0.1, "a non-trivial embedding");
    }
}
