//! Poses moved by a fixed distance and turned by a fixed angle in random
//! directions — starting points at a known error, to measure a refiner's reach apart from any
//! APR (the refine issue's "true poses perturbed by 1 m / 5°"; `hrapr perturb`).

use crate::util::{given, Record};
use anyhow::{bail, Result};
use hrapr_geometry::Pose;
use hrapr_io::format::{read_poses, PoseFormat};
use hrapr_io::pose_file::{write_pose_file, PoseList};
use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// A perturbation: every pose moved by one distance and turned by one angle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PerturbSettings {
    /// Distance every camera centre moves (in the poses' units), in a uniformly random
    /// direction.
    pub translation: f64,
    /// Angle every camera turns (°), about a uniformly random axis.
    pub rotation: f64,
    /// Seed of the directions.
    pub seed: u64,
}

impl Default for PerturbSettings {
    /// The refine issue's start: 1 m and 5° from the truth, seed 0.
    fn default() -> Self {
        Self {
            translation: 1.0,
            rotation: 5.0,
            seed: 0,
        }
    }
}

impl PerturbSettings {
    /// A finite distance ≥ 0 and an angle within 0..180°.
    pub fn validate(&self) -> Result<()> {
        if !(self.translation >= 0.0 && self.translation.is_finite()) {
            bail!(
                "the translation must be a finite distance ≥ 0, got {}",
                self.translation
            );
        }
        if !(0.0..=180.0).contains(&self.rotation) {
            bail!(
                "the rotation must be between 0 and 180 degrees, got {}",
                self.rotation
            );
        }
        Ok(())
    }
}

/// A uniformly random unit vector.
fn direction(rng: &mut StdRng) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return Unit::new_normalize(v);
        }
    }
}

/// `pose` moved by `translation_m` along `dir` and turned by `rotation_deg` about `axis`.
///
/// ```
/// use hrapr_geometry::{Pose, PoseError};
/// use nalgebra::{Unit, Vector3};
/// let p = Pose::from_centre_wxyz([1.0, 2.0, 3.0], [0.9, 0.1, 0.3, -0.2]).unwrap();
/// let q = hrapr_pipeline::perturb::perturbed(&p, 0.5, Vector3::y_axis(), 5.0, Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0)));
/// let e = PoseError::between(&q, &p);
/// assert!((e.translation_m - 0.5).abs() < 1e-12 && (e.rotation_deg - 5.0).abs() < 1e-9);
/// ```
pub fn perturbed(
    pose: &Pose,
    translation_m: f64,
    dir: Unit<Vector3<f64>>,
    rotation_deg: f64,
    axis: Unit<Vector3<f64>>,
) -> Pose {
    let turn = UnitQuaternion::from_axis_angle(&axis, rotation_deg.to_radians());
    Pose::new(
        pose.centre + dir.into_inner() * translation_m,
        turn * pose.rotation,
    )
}

/// Perturbs the poses of `input` (in `format`) into the pose file `out`; reused when made
/// from the same file and settings, unless `overwrite`.
pub fn run(
    s: &PerturbSettings,
    input: &Path,
    format: PoseFormat,
    out: &Path,
    overwrite: bool,
) -> Result<()> {
    s.validate()?;
    #[derive(serde::Serialize)]
    struct Inputs<'a> {
        poses: &'a Path,
        from: PoseFormat,
        #[serde(flatten)]
        settings: &'a PerturbSettings,
        out: &'a Path,
    }
    let inputs = Inputs {
        poses: input,
        from: format,
        settings: s,
        out,
    };
    let record = Record::beside(
        out,
        "perturb",
        &inputs,
        &given(&[("the poses", Some(input))]),
    )?;
    if record.reuse(&[out], overwrite) {
        return Ok(());
    }
    let (poses, _) = read_poses(format, input)?;
    let mut rng = StdRng::seed_from_u64(s.seed);
    let perturbed_poses = PoseList::from_entries(poses.iter().map(|e| {
        let (dir, axis) = (direction(&mut rng), direction(&mut rng));
        hrapr_io::NamedPose {
            name: e.name.clone(),
            pose: perturbed(&e.pose, s.translation, dir, s.rotation, axis),
        }
    }))
    .map_err(|n| anyhow::anyhow!("duplicate `{n}` in {}", input.display()))?;
    write_pose_file(out, &perturbed_poses)?;
    tracing::info!(
        "wrote {} poses, each {} and {}° from its input, to {}",
        perturbed_poses.len(),
        s.translation,
        s.rotation,
        out.display()
    );
    record.done()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::PoseError;

    #[test]
    fn every_pose_is_at_the_given_error_and_directions_vary() {
        let mut rng = StdRng::seed_from_u64(1);
        let p = Pose::from_centre_wxyz([0.3, -1.0, 2.0], [0.2, 0.7, -0.1, 0.5]).unwrap();
        let mut dirs = Vec::new();
        for _ in 0..200 {
            let (d, axis) = (direction(&mut rng), direction(&mut rng));
            let q = perturbed(&p, 1.0, d, 5.0, axis);
            let e = PoseError::between(&q, &p);
            assert!((e.translation_m - 1.0).abs() < 1e-12, "{e:?}");
            assert!((e.rotation_deg - 5.0).abs() < 1e-9, "{e:?}");
            dirs.push(d.into_inner());
        }
        // Uniform directions: the mean is near the origin, every octant is hit.
        let mean: Vector3<f64> = dirs.iter().sum::<Vector3<f64>>() / dirs.len() as f64;
        assert!(mean.norm() < 0.15, "mean direction {mean:?}");
        let octants: std::collections::HashSet<_> = dirs
            .iter()
            .map(|d| (d.x > 0.0, d.y > 0.0, d.z > 0.0))
            .collect();
        assert_eq!(octants.len(), 8);
    }
}
