//! Error versus refinement iterations for the reliable (hs) and unreliable (ls) groups, the
//! paper's Fig. 4: reliable queries should converge within few steps, unreliable ones need more.

use crate::metrics::Metrics;
use crate::scene::{errors, AlignedScene};
use hrapr_geometry::PoseError;
use serde::Serialize;

/// The medians of one group after each number of steps (0 = the APR's prediction).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupCurve {
    /// `hs` or `ls`.
    pub group: String,
    /// Queries in the group.
    pub count: usize,
    /// Step counts, ascending, starting at 0.
    pub steps: Vec<u32>,
    /// Median translation error after each step count, metres.
    pub median_t_m: Vec<f64>,
    /// Median rotation error after each step count, degrees.
    pub median_r_deg: Vec<f64>,
}

/// The curves of both groups at threshold γ; a group with no member is left out.
pub fn curves(scene: &AlignedScene, gamma: f64) -> Vec<GroupCurve> {
    let reliable = scene.reliable(gamma);
    let mut stages: Vec<(u32, Vec<PoseError>)> = vec![(0, errors(&scene.predictions, &scene.gt))];
    for (s, p) in &scene.refined {
        stages.push((*s, errors(p, &scene.gt)));
    }
    let mut out = Vec::new();
    for (group, want) in [("hs", true), ("ls", false)] {
        let pick = |e: &[PoseError]| -> Vec<PoseError> {
            e.iter()
                .zip(&reliable)
                .filter(|(_, r)| **r == want)
                .map(|(e, _)| *e)
                .collect()
        };
        let per: Vec<(u32, Metrics)> = stages
            .iter()
            .filter_map(|(s, e)| Metrics::from_errors(&pick(e)).map(|m| (*s, m)))
            .collect();
        if per.is_empty() {
            continue;
        }
        out.push(GroupCurve {
            group: group.into(),
            count: per[0].1.count,
            steps: per.iter().map(|p| p.0).collect(),
            median_t_m: per.iter().map(|p| p.1.median_t_m).collect(),
            median_r_deg: per.iter().map(|p| p.1.median_r_deg).collect(),
        });
    }
    out
}
