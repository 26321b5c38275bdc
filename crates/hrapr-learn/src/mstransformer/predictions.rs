//! What MS-Transformer gives for a split, whichever engine (burn or tract) ran it.

use hrapr_geometry::Pose;

use crate::data::PoseNormalizer;

/// What a split gave: one pose and one scene (index, log-probability) per frame.
#[derive(Debug, Clone)]
pub struct MsPredictions {
    /// Poses.
    pub poses: Vec<Pose>,
    /// The most probable scene of each frame.
    pub scenes: Vec<usize>,
    /// Its log-probability.
    pub scene_log_probs: Vec<f32>,
}

impl MsPredictions {
    pub(crate) fn with_capacity(n: usize) -> Self {
        MsPredictions {
            poses: Vec::with_capacity(n),
            scenes: Vec::with_capacity(n),
            scene_log_probs: Vec::with_capacity(n),
        }
    }

    /// Appends one frame's network output: `pose` is position (3) and quaternion (4), in the
    /// labels' own frame (MS-Transformer regresses unnormalised positions).
    pub(crate) fn push(&mut self, pose: &[f32], scene: usize, log_prob: f32) {
        let identity = PoseNormalizer {
            mean: [0.0; 3],
            scale: 1.0,
        };
        let p = pose;
        self.poses
            .push(identity.pose([p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]]));
        self.scenes.push(scene);
        self.scene_log_probs.push(log_prob);
    }
}
