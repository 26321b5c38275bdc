//! The camera pose from 2D–3D correspondences with outliers: OpenCV's PnP in USAC (P3P
//! samples, MSAC score, inner local optimisation), then Levenberg–Marquardt on the inliers.

use crate::LocalizeError;
use hrapr_geometry::{Intrinsics, Pose};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use opencv::calib3d::{self, LocalOptimMethod, SamplingMethod, ScoreMethod};
use opencv::core::{Mat, Point2d, Point3d, TermCriteria, TermCriteria_Type, Vector};
use opencv::prelude::*;

/// How a pose is solved.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PnpSettings {
    /// A correspondence is an inlier when it reprojects within this many pixels.
    pub threshold_px: f64,
    /// RANSAC's confidence that an all-inlier sample was drawn.
    pub confidence: f64,
    /// RANSAC's iteration cap.
    pub max_iterations: i32,
    /// The seed of RANSAC's sampler (a run is reproducible).
    pub seed: i32,
}

impl Default for PnpSettings {
    fn default() -> Self {
        PnpSettings {
            threshold_px: 2.0,
            confidence: 0.9999,
            max_iterations: 10_000,
            seed: 0,
        }
    }
}

impl PnpSettings {
    /// The fewest correspondences worth a RANSAC (P3P samples of 3, a fourth to check).
    pub const MIN_CORRESPONDENCES: usize = 6;

    /// Checks what no type rules out.
    pub fn validate(&self) -> Result<(), LocalizeError> {
        if !(self.threshold_px.is_finite()
            && self.threshold_px > 0.0
            && self.confidence > 0.0
            && self.confidence < 1.0
            && self.max_iterations > 0)
        {
            return Err(LocalizeError::Settings(format!(
                "PnP needs a positive pixel threshold, a confidence in (0, 1) and a positive iteration cap, got {self:?}"
            )));
        }
        Ok(())
    }
}

/// A solved pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpSolution {
    /// The camera-to-world pose.
    pub pose: Pose,
    /// Indices of the correspondences that reproject within the threshold at `pose`.
    pub inliers: Vec<usize>,
    /// RMS reprojection error of the inliers (pixels).
    pub rms_px: f64,
}

/// The pose of a camera `k` that sees `world[i]` at pixel `pixels[i]` (hrapr's pixel
/// convention, as `k`'s), or `None` when RANSAC finds no pose.
pub fn solve(
    world: &[[f64; 3]],
    pixels: &[[f64; 2]],
    k: &Intrinsics,
    s: &PnpSettings,
) -> Result<Option<PnpSolution>, LocalizeError> {
    s.validate()?;
    if world.len() != pixels.len() {
        return Err(LocalizeError::Settings(format!(
            "{} 3D points for {} pixels",
            world.len(),
            pixels.len()
        )));
    }
    if world.len() < PnpSettings::MIN_CORRESPONDENCES {
        return Ok(None);
    }
    let obj: Vector<Point3d> = world
        .iter()
        .map(|p| Point3d::new(p[0], p[1], p[2]))
        .collect();
    let img: Vector<Point2d> = pixels.iter().map(|p| Point2d::new(p[0], p[1])).collect();
    let mut cam = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])?;
    let no_distortion = Mat::default();
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    let mut inliers = Vector::<i32>::new();
    let mut params = calib3d::UsacParams::default()?;
    params.threshold = s.threshold_px;
    params.confidence = s.confidence;
    params.max_iterations = s.max_iterations;
    params.random_generator_state = s.seed;
    params.is_parallel = false;
    params.lo_method = LocalOptimMethod::LOCAL_OPTIM_INNER_LO;
    params.sampler = SamplingMethod::SAMPLING_UNIFORM;
    params.score = ScoreMethod::SCORE_METHOD_MSAC;
    // Degenerate samples make OpenCV throw: that is "no pose", not a failed stage.
    let found = calib3d::solve_pnp_ransac_1(
        &obj,
        &img,
        &mut cam,
        &no_distortion,
        &mut rvec,
        &mut tvec,
        &mut inliers,
        params,
    )
    .unwrap_or(false);
    if !found || inliers.len() < 4 {
        return Ok(None);
    }
    let mut pose = to_pose(&rvec, &tvec)?;
    let mut set: Vec<usize> = inliers.iter().map(|i| i as usize).collect();
    // LM on the inliers, then once more on those of the polished pose.
    for _ in 0..2 {
        let (r, t) = polish(world, pixels, &set, &cam, &rvec, &tvec)?;
        (rvec, tvec) = (r, t);
        pose = to_pose(&rvec, &tvec)?;
        let now = inliers_at(world, pixels, k, &pose, s.threshold_px);
        if now.len() < 4 || now == set {
            break;
        }
        set = now;
    }
    let inliers = inliers_at(world, pixels, k, &pose, s.threshold_px);
    if inliers.len() < 4 {
        return Ok(None);
    }
    let rms_px = rms(world, pixels, k, &pose, &inliers);
    Ok(Some(PnpSolution {
        pose,
        inliers,
        rms_px,
    }))
}

/// Levenberg–Marquardt (OpenCV's `solvePnPRefineLM`) on the correspondences `set`.
fn polish(
    world: &[[f64; 3]],
    pixels: &[[f64; 2]],
    set: &[usize],
    cam: &Mat,
    rvec: &Mat,
    tvec: &Mat,
) -> Result<(Mat, Mat), LocalizeError> {
    let obj: Vector<Point3d> = set
        .iter()
        .map(|&i| Point3d::new(world[i][0], world[i][1], world[i][2]))
        .collect();
    let img: Vector<Point2d> = set
        .iter()
        .map(|&i| Point2d::new(pixels[i][0], pixels[i][1]))
        .collect();
    let (mut r, mut t) = (rvec.try_clone()?, tvec.try_clone()?);
    let criteria = TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        100,
        f64::EPSILON,
    )?;
    calib3d::solve_pnp_refine_lm(&obj, &img, cam, &Mat::default(), &mut r, &mut t, criteria)?;
    Ok((r, t))
}

/// OpenCV's world-to-camera rotation vector and translation as a camera-to-world pose.
fn to_pose(rvec: &Mat, tvec: &Mat) -> Result<Pose, LocalizeError> {
    let r: Vec<f64> = (0..3)
        .map(|i| rvec.at::<f64>(i).copied())
        .collect::<Result<_, _>>()?;
    let t: Vec<f64> = (0..3)
        .map(|i| tvec.at::<f64>(i).copied())
        .collect::<Result<_, _>>()?;
    let r_wc = UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2]));
    Ok(Pose::from_world_to_camera(
        r_wc,
        Vector3::new(t[0], t[1], t[2]),
    ))
}

/// The pixel a camera `k` at `pose` sees `p` at (`None` behind it).
pub fn project(k: &Intrinsics, pose: &Pose, p: &[f64; 3]) -> Option<[f64; 2]> {
    let cam = pose.rotation.inverse() * (Point3::from(*p) - pose.centre);
    k.project(&Point3::from(cam)).map(|(u, v)| [u, v])
}

/// The correspondences that reproject within `threshold` pixels at `pose`.
pub fn inliers_at(
    world: &[[f64; 3]],
    pixels: &[[f64; 2]],
    k: &Intrinsics,
    pose: &Pose,
    threshold: f64,
) -> Vec<usize> {
    (0..world.len())
        .filter(|&i| residual(k, pose, &world[i], &pixels[i]).is_some_and(|r| r < threshold))
        .collect()
}

fn residual(k: &Intrinsics, pose: &Pose, p: &[f64; 3], px: &[f64; 2]) -> Option<f64> {
    project(k, pose, p).map(|q| ((q[0] - px[0]).powi(2) + (q[1] - px[1]).powi(2)).sqrt())
}

fn rms(world: &[[f64; 3]], pixels: &[[f64; 2]], k: &Intrinsics, pose: &Pose, set: &[usize]) -> f64 {
    let sq: f64 = set
        .iter()
        .filter_map(|&i| residual(k, pose, &world[i], &pixels[i]))
        .map(|r| r * r)
        .sum();
    (sq / set.len().max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::look_at;

    /// The truth, the camera, the correspondences and which of them are true.
    struct Scene {
        truth: Pose,
        k: Intrinsics,
        world: Vec<[f64; 3]>,
        pixels: Vec<[f64; 2]>,
        good: Vec<bool>,
    }

    /// A camera looking at a cloud of points, a share `outliers` of whose pixels are replaced
    /// by random ones.
    fn scene(seed: u64, outliers: f64) -> Scene {
        let k = Intrinsics::seven_scenes_like(320, 240);
        let truth = look_at(Point3::new(0.3, 1.2, -2.0), Point3::new(0.1, 0.9, 1.5), 0.1);
        let mut x = seed | 1;
        let mut rnd = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 1_000_000) as f64 / 1_000_000.0
        };
        let (mut world, mut pixels, mut good) = (vec![], vec![], vec![]);
        while world.len() < 400 {
            let (u, v, z) = (rnd() * 320.0, rnd() * 240.0, 1.0 + 4.0 * rnd());
            let c = k.ray(u, v) * z;
            let w = truth.rotation * c + truth.centre.coords;
            let inlier = rnd() >= outliers;
            let px = if inlier {
                [u, v]
            } else {
                [rnd() * 320.0, rnd() * 240.0]
            };
            world.push([w.x, w.y, w.z]);
            pixels.push(px);
            good.push(inlier);
        }
        Scene {
            truth,
            k,
            world,
            pixels,
            good,
        }
    }

    #[test]
    fn half_outliers_and_the_pose_is_exact() {
        for seed in [1, 2, 3] {
            let Scene {
                truth,
                k,
                world,
                pixels,
                good,
            } = scene(seed, 0.5);
            let sol = solve(&world, &pixels, &k, &PnpSettings::default())
                .unwrap()
                .unwrap();
            let e = hrapr_geometry::PoseError::between(&sol.pose, &truth);
            assert!(
                e.translation_m < 1e-6 && e.rotation_deg < 1e-6,
                "seed {seed}: {e:?}"
            );
            assert!(sol.rms_px < 1e-6, "{}", sol.rms_px);
            // Every true correspondence is an inlier; a few outliers may land within 2 px.
            assert!(good
                .iter()
                .enumerate()
                .filter(|(_, g)| **g)
                .all(|(i, _)| sol.inliers.contains(&i)));
            assert!(sol.inliers.len() <= good.iter().filter(|g| **g).count() + 8);
        }
    }

    #[test]
    fn noise_only_finds_no_confident_pose() {
        let Scene { k, world, .. } = scene(9, 0.0);
        let mut x = 77u64;
        let pixels: Vec<[f64; 2]> = world
            .iter()
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                [(x >> 40) as f64 % 320.0, (x >> 20) as f64 % 240.0]
            })
            .collect();
        let got = solve(&world, &pixels, &k, &PnpSettings::default()).unwrap();
        assert!(
            got.as_ref().is_none_or(|s| s.inliers.len() < 20),
            "{:?}",
            got.map(|s| s.inliers.len())
        );
        assert!(
            solve(&world[..3], &pixels[..3], &k, &PnpSettings::default())
                .unwrap()
                .is_none()
        );
    }
}
