//! Formula-defined checkpoints and images for the parity tests: the Rust side of
//! `scripts/formula_weights.py`.

#![allow(dead_code)]

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use safetensors::tensor::{Dtype, TensorView};

/// A tensor of a reference `state_dict`.
#[derive(serde::Deserialize, Clone)]
pub struct Key {
    pub name: String,
    pub shape: Vec<usize>,
    pub dtype: String,
}

/// SplitMix64's output function (wrapping arithmetic).
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The reference script's `formula_values`.
pub fn formula_values(name: &str, shape: &[usize]) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let seed = (crc32fast::hash(name.as_bytes()) as u64) << 32;
    let leaf = name.rsplit('.').next().unwrap();
    (0..n as u64)
        .map(|i| {
            let u = (splitmix64(seed + i) >> 11) as f64 / 2f64.powi(52) - 1.0;
            let v = match leaf {
                "running_var" => 0.35 * (1.0 + 0.25 * u),
                "running_mean" => 0.1 * u,
                "weight" if shape.len() == 1 => 1.0 + 0.1 * u,
                _ if shape.len() <= 1 => 0.05 * u,
                _ => (3.0 / (n as f64 / shape[0] as f64)).sqrt() * u,
            };
            v as f32
        })
        .collect()
}

/// Writes `keys` (formula values; `num_batches_tracked` as int64 zeros, as in a real
/// checkpoint) into a safetensors file.
pub fn write_checkpoint(keys: &[Key], path: &Path) {
    let bytes: Vec<(String, Vec<u8>, Dtype, Vec<usize>)> = keys
        .iter()
        .map(|k| {
            if k.dtype == "int64" {
                let n: usize = k.shape.iter().product();
                (
                    k.name.clone(),
                    vec![0u8; 8 * n],
                    Dtype::I64,
                    k.shape.clone(),
                )
            } else {
                let v = formula_values(&k.name, &k.shape);
                let b = v.iter().flat_map(|x| x.to_le_bytes()).collect();
                (k.name.clone(), b, Dtype::F32, k.shape.clone())
            }
        })
        .collect();
    let views: Vec<(String, TensorView)> = bytes
        .iter()
        .map(|(n, b, d, s)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize_to_file(views, None, path).unwrap();
}

/// The reference script's `fixed_images`.
pub fn fixed_images(batch: usize, size: usize, device: &Device) -> Tensor<4> {
    let mut v = Vec::with_capacity(batch * 3 * size * size);
    for b in 0..batch {
        let bf = b as f64;
        for c in 0..3 {
            let cf = c as f64;
            for y in 0..size {
                for x in 0..size {
                    let (xf, yf) = (x as f64, y as f64);
                    v.push(
                        ((0.05 * (bf + 1.0) * xf * (cf + 1.0) + 0.07 * yf).sin()
                            * (0.03 * (xf + yf) / (bf + 1.0) + cf).cos())
                            as f32,
                    );
                }
            }
        }
    }
    Tensor::from_data(TensorData::new(v, [batch, 3, size, size]), device)
}

pub fn max_diff(got: &[f32], want: &[Vec<f32>]) -> f32 {
    let want: Vec<f32> = want.iter().flatten().copied().collect();
    assert_eq!(got.len(), want.len());
    got.iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
}
