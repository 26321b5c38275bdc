//! Pose-dependent synthetic embeddings, for tests, benchmarks and examples that have no images.
//!
//! [`PoseEmbedder`] maps a pose to random Fourier features of its position and rotation, so
//! that the cosine similarity of two embeddings approximates a Gaussian kernel of their pose
//! difference — close views embed alike, as a trained extractor's do — plus per-image noise.

use hrapr_geometry::Pose;

/// Random Fourier features of a pose (deterministic from a seed).
#[derive(Debug, Clone)]
pub struct PoseEmbedder {
    dim: usize,
    /// Per output: 3 position weights, 4 quaternion weights, a phase.
    weights: Vec<[f64; 8]>,
    noise: f64,
}

/// A small deterministic generator (SplitMix64) with Gaussian samples by Box–Muller.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

impl PoseEmbedder {
    /// `dim` features with length scales `pos_scale_m` (metres) and `rot_scale` (quaternion
    /// units; 0.1 ≈ 11°), and relative per-image noise `noise`.
    pub fn new(dim: usize, pos_scale_m: f64, rot_scale: f64, noise: f64, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let weights = (0..dim)
            .map(|_| {
                let mut w = [0.0; 8];
                for v in w.iter_mut().take(3) {
                    *v = rng.normal() / pos_scale_m;
                }
                for v in w.iter_mut().skip(3).take(4) {
                    *v = rng.normal() / rot_scale;
                }
                w[7] = rng.uniform() * std::f64::consts::TAU;
                w
            })
            .collect();
        Self {
            dim,
            weights,
            noise,
        }
    }

    /// Feature dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The embedding of `pose`, with noise drawn from `image_seed` (one seed per image).
    pub fn embed(&self, pose: &Pose, image_seed: u64, out: &mut Vec<f32>) {
        let c = pose.centre;
        let q = pose.wxyz();
        let mut rng = SplitMix64::new(image_seed ^ 0xA5A5_5A5A_DEAD_BEEF);
        let amp = (2.0 / self.dim as f64).sqrt();
        out.clear();
        out.extend(self.weights.iter().map(|w| {
            let phase = w[0] * c.x
                + w[1] * c.y
                + w[2] * c.z
                + w[3] * q[0]
                + w[4] * q[1]
                + w[5] * q[2]
                + w[6] * q[3]
                + w[7];
            (amp * (phase.cos() + self.noise * rng.normal())) as f32
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};

    fn cos(a: &[f32], b: &[f32]) -> f64 {
        let d: f64 = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum();
        let na: f64 = a.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        let nb: f64 = b.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        d / (na * nb)
    }

    #[test]
    fn similarity_falls_with_pose_distance() {
        let e = PoseEmbedder::new(1024, 0.5, 0.2, 0.0, 7);
        let at = |x: f64| Pose::new(Point3::new(x, 0.0, 0.0), UnitQuaternion::identity());
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        e.embed(&at(0.0), 1, &mut a);
        e.embed(&at(0.1), 2, &mut b);
        e.embed(&at(1.0), 3, &mut c);
        let (near, far) = (cos(&a, &b), cos(&a, &c));
        // Gaussian kernel: exp(-0.01 / (2·0.25)) ≈ 0.98 and exp(-1 / 0.5) ≈ 0.14.
        assert!((near - 0.98).abs() < 0.03, "{near}");
        assert!(far < 0.3, "{far}");
    }
}
