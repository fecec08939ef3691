//! Minimal NumPy `.npy` (format 1.0) writing, for `sf-rssm bag export`: the dataset as arrays any Python
//! trainer can `np.load`.
use std::io::Write;
use std::path::Path;

use anyhow::{Context as _, Result};

use crate::model::world_model::MEASUREMENTS;

/// Element types the exporter writes, with their NumPy descriptors.
#[derive(Debug, Clone, Copy)]
pub enum Dtype {
    U8,
    Bool,
    F32,
    I64,
    U64,
}

impl Dtype {
    fn descr(self) -> &'static str {
        match self {
            Dtype::U8 => "|u1",
            Dtype::Bool => "|b1",
            Dtype::F32 => "<f4",
            Dtype::I64 => "<i8",
            Dtype::U64 => "<u8",
        }
    }

    fn size(self) -> usize {
        match self {
            Dtype::U8 | Dtype::Bool => 1,
            Dtype::F32 => 4,
            Dtype::I64 | Dtype::U64 => 8,
        }
    }
}

/// The header of a C-ordered array, padded so the data starts on a 64-byte boundary.
pub fn header(dtype: Dtype, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut dict = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape_text}, }}", dtype.descr());
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Writes `data` (little-endian element bytes) as an array of `shape`.
pub fn write(path: &Path, dtype: Dtype, shape: &[usize], data: &[u8]) -> Result<()> {
    let expected = shape.iter().product::<usize>() * dtype.size();
    anyhow::ensure!(
        data.len() == expected,
        "{}: {} bytes for shape {shape:?}, expected {expected}",
        path.display(),
        data.len()
    );
    let mut file =
        std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    file.write_all(&header(dtype, shape))?;
    file.write_all(data)?;
    file.flush().with_context(|| format!("writing {}", path.display()))
}

/// Writes a dataset's arrays into `dir`: images `[n, h, w, 3]` u8, actions `[n, 2]` f32, rewards f32,
/// is_first / is_last / is_terminal bool, stamps (ns) i64, episode and step numbers u64, the world model's
/// measurements `[n, 5]` f32 and the privileged expert's (accel [m/s^2], steer [rad]) `[n, 2]` f32, NaN where none.
pub fn export(dataset: &super::dataset::Dataset, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let n = dataset.len();
    let (h, w) = (dataset.height as usize, dataset.width as usize);
    let f32s = |v: &mut dyn Iterator<Item = f32>| v.flat_map(f32::to_le_bytes).collect::<Vec<u8>>();
    let bools = |v: &[bool]| v.iter().map(|&b| b as u8).collect::<Vec<u8>>();
    write(&dir.join("images.npy"), Dtype::U8, &[n, h, w, 3], &dataset.steps.images)?;
    write(&dir.join("actions.npy"), Dtype::F32, &[n, 2], &f32s(&mut dataset.steps.actions.iter().flatten().copied()))?;
    let measurements = f32s(&mut dataset.steps.measurements.iter().flatten().copied());
    write(&dir.join("measurements.npy"), Dtype::F32, &[n, MEASUREMENTS as usize], &measurements)?;
    write(&dir.join("expert.npy"), Dtype::F32, &[n, 2], &f32s(&mut dataset.steps.expert.iter().flatten().copied()))?;
    write(&dir.join("rewards.npy"), Dtype::F32, &[n], &f32s(&mut dataset.steps.rewards.iter().copied()))?;
    write(&dir.join("is_first.npy"), Dtype::Bool, &[n], &bools(&dataset.steps.is_first))?;
    write(&dir.join("is_last.npy"), Dtype::Bool, &[n], &bools(&dataset.steps.is_last))?;
    write(&dir.join("is_terminal.npy"), Dtype::Bool, &[n], &bools(&dataset.steps.is_terminal))?;
    let stamps: Vec<u8> = dataset.info.iter().flat_map(|i| i.stamp_ns.to_le_bytes()).collect();
    write(&dir.join("stamps.npy"), Dtype::I64, &[n], &stamps)?;
    let episodes: Vec<u8> = dataset.info.iter().flat_map(|i| i.episode.to_le_bytes()).collect();
    write(&dir.join("episodes.npy"), Dtype::U64, &[n], &episodes)?;
    let steps: Vec<u8> = dataset.info.iter().flat_map(|i| i.step.to_le_bytes()).collect();
    write(&dir.join("steps.npy"), Dtype::U64, &[n], &steps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_aligned_and_readable() {
        let h = header(Dtype::F32, &[3, 2]);
        assert_eq!(h.len() % 64, 0);
        let text = String::from_utf8_lossy(&h[10..]);
        assert!(text.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2), }"), "{text}");
        assert!(text.ends_with('\n'));
        assert!(String::from_utf8_lossy(&header(Dtype::Bool, &[5])).contains("'shape': (5,)"));
    }
}
