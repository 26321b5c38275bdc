//! The geometric step: a query's keypoints matched to the map's training images nearest its
//! starting pose (and any the caller retrieved), PnP in RANSAC on the 2D–3D matches, once more
//! from the training images nearest the solved pose; the solved pose replaces the start only
//! with enough inliers.

use crate::features::{decode, detect, Features, SiftSettings};
use crate::matching::mutual_matches;
use crate::pnp::{solve, PnpSettings};
use crate::LocalizeError;
use hrapr_geometry::Pose;
use hrapr_io::map::Map;
use image::RgbImage;
use rayon::prelude::*;

/// How a query is refined geometrically.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeometricSettings {
    /// The query's keypoints.
    pub sift: SiftSettings,
    /// Training images matched per round: the nearest to the pose by position among those
    /// facing within `max_angle_deg` of it.
    pub references: usize,
    /// The widest angle between the pose's and a reference's optical axes (degrees).
    pub max_angle_deg: f64,
    /// Lowe's ratio.
    pub ratio: f32,
    /// The solver.
    pub pnp: PnpSettings,
    /// Training images retrieved by appearance per query (by the caller: see
    /// [`GeometricRefiner::refine_features`]'s `extra`), matched in the first round.
    pub retrieved: usize,
    /// The fewest inliers that let a solved pose replace the start.
    pub min_inliers: usize,
    /// Rounds: each after the first matches the references nearest the last solved pose.
    pub rounds: usize,
}

impl Default for GeometricSettings {
    fn default() -> Self {
        GeometricSettings {
            sift: SiftSettings::default(),
            references: 8,
            max_angle_deg: 60.0,
            ratio: 0.8,
            pnp: PnpSettings::default(),
            retrieved: 4,
            min_inliers: 25,
            rounds: 2,
        }
    }
}

impl GeometricSettings {
    /// Checks what no type rules out.
    pub fn validate(&self) -> Result<(), LocalizeError> {
        self.sift.validate()?;
        self.pnp.validate()?;
        if !(self.references >= 1
            && self.rounds >= 1
            && self.max_angle_deg > 0.0
            && self.ratio > 0.0
            && self.ratio <= 1.0
            && self.min_inliers >= 4)
        {
            return Err(LocalizeError::Settings(format!(
                "the geometric step needs ≥ 1 reference, ≥ 1 round, a positive angle, a ratio in (0, 1] and ≥ 4 inliers to accept, got {self:?}"
            )));
        }
        Ok(())
    }
}

/// What the geometric step did for one query.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometricOutcome {
    /// The final pose: the solved one when accepted, else the start.
    pub pose: Pose,
    /// Whether the solved pose passed the inlier threshold (else the pose is unverified).
    pub accepted: bool,
    /// Inliers of the best solve (0 when none).
    pub inliers: usize,
    /// 2D–3D correspondences it was solved from.
    pub correspondences: usize,
    /// `inliers / correspondences`.
    pub inlier_ratio: f64,
    /// RMS reprojection error of the inliers (pixels; 0 when none).
    pub rms_px: f64,
    /// The map images matched in the best round.
    pub references: Vec<usize>,
}

/// 2D–3D correspondences of a query against some map images.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Correspondences {
    /// The query's keypoints (pixels).
    pub pixels: Vec<[f64; 2]>,
    /// Their matched 3D points (world).
    pub world: Vec<[f64; 3]>,
}

/// The geometric refiner over a map.
#[derive(Debug, Clone)]
pub struct GeometricRefiner {
    map: Map,
    settings: GeometricSettings,
}

impl GeometricRefiner {
    /// A refiner over `map`.
    pub fn new(map: Map, settings: GeometricSettings) -> Result<Self, LocalizeError> {
        settings.validate()?;
        if map.is_empty() {
            return Err(LocalizeError::Settings("the map holds no image".into()));
        }
        Ok(GeometricRefiner { map, settings })
    }

    /// The map.
    pub fn map(&self) -> &Map {
        &self.map
    }

    /// The settings.
    pub fn settings(&self) -> &GeometricSettings {
        &self.settings
    }

    /// The map images matched for a query at `pose`.
    pub fn references(&self, pose: &Pose) -> Vec<usize> {
        let s = &self.settings;
        let mut near =
            crate::mapping::neighbours_of(self.map.poses(), pose, s.references, s.max_angle_deg);
        if near.len() < s.references {
            // Too few face the same way: fill with the nearest by position alone.
            for j in crate::mapping::neighbours_of(self.map.poses(), pose, s.references, 180.0) {
                if near.len() < s.references && !near.contains(&j) {
                    near.push(j);
                }
            }
        }
        near
    }

    /// Refines `start` for the query `image` (in the map's camera).
    pub fn refine(
        &self,
        image: &RgbImage,
        start: &Pose,
    ) -> Result<GeometricOutcome, LocalizeError> {
        let k = self.map.header().intrinsics;
        if image.dimensions() != (k.width, k.height) {
            return Err(LocalizeError::ImageSize {
                name: "the query".into(),
                got: image.dimensions(),
                want: (k.width, k.height),
            });
        }
        let q = detect(image, &self.settings.sift)?;
        self.refine_features(&q, start, &[])
    }

    /// Refines `start` for a query of keypoints `q`; `extra` are map images to match besides
    /// those nearest the pose (e.g. retrieved by appearance).
    pub fn refine_features(
        &self,
        q: &Features,
        start: &Pose,
        extra: &[usize],
    ) -> Result<GeometricOutcome, LocalizeError> {
        let s = &self.settings;
        let k = self.map.header().intrinsics;
        let mine = decode(&q.descriptors);
        let mut best = GeometricOutcome {
            pose: *start,
            accepted: false,
            inliers: 0,
            correspondences: 0,
            inlier_ratio: 0.0,
            rms_px: 0.0,
            references: Vec::new(),
        };
        let mut at = *start;
        for round in 0..s.rounds {
            let mut refs = self.references(&at);
            if round == 0 {
                refs.extend(extra.iter().filter(|j| **j < self.map.len()));
                refs.sort_unstable();
                refs.dedup();
            }
            if round > 0 && refs == best.references {
                break;
            }
            let c = self.matched(q, &mine, &refs);
            let Some(sol) = solve(&c.world, &c.pixels, &k, &s.pnp)? else {
                continue;
            };
            if sol.inliers.len() > best.inliers {
                best = GeometricOutcome {
                    pose: sol.pose,
                    accepted: sol.inliers.len() >= s.min_inliers,
                    inliers: sol.inliers.len(),
                    correspondences: c.world.len(),
                    inlier_ratio: sol.inliers.len() as f64 / c.world.len() as f64,
                    rms_px: sol.rms_px,
                    references: refs,
                };
                at = sol.pose;
            } else {
                break;
            }
        }
        if !best.accepted {
            best.pose = *start;
        }
        Ok(best)
    }

    /// The query's matches against the map images `refs`: for each query keypoint, the match
    /// of the smallest descriptor distance over all of them.
    pub fn correspondences(&self, q: &Features, refs: &[usize]) -> Correspondences {
        self.matched(q, &decode(&q.descriptors), refs)
    }

    fn matched(&self, q: &Features, mine: &[f32], refs: &[usize]) -> Correspondences {
        let per_ref: Vec<Vec<(usize, f32, [f64; 3])>> = refs
            .par_iter()
            .map(|&j| {
                let im = self.map.image(j);
                mutual_matches(mine, &decode(im.descriptors), self.settings.ratio)
                    .into_iter()
                    .map(|m| (m.query, m.distance, im.points[m.reference]))
                    .collect()
            })
            .collect();
        let mut best: Vec<Option<(f32, [f64; 3])>> = vec![None; q.len()];
        for (qi, d, p) in per_ref.into_iter().flatten() {
            if best[qi].is_none_or(|(bd, _)| d < bd) {
                best[qi] = Some((d, p));
            }
        }
        let mut c = Correspondences {
            pixels: Vec::new(),
            world: Vec::new(),
        };
        for (qi, b) in best.into_iter().enumerate() {
            if let Some((_, p)) = b {
                let kp = q.keypoints[qi];
                c.pixels.push([kp[0] as f64, kp[1] as f64]);
                c.world.push(p);
            }
        }
        c
    }
}
