//! How many refinement steps a query gets from its similarity score S (paper §III-D): the
//! two-level hierarchical schedule (few steps when S ≥ γ, many otherwise), a continuous one
//! (steps falling linearly with S), the same number everywhere, or an escalating one that also
//! asks the refiner whether a query has converged at its short budget.

use hrapr_geometry::Pose;
use serde::{Deserialize, Serialize};

/// Whether a prediction of score `s` is reliable at threshold `gamma`: S ≥ γ (a NaN score is
/// not). The filter and every schedule decide by this.
pub fn reliable(s: f64, gamma: f64) -> bool {
    s >= gamma
}

/// HR-APR's two-level rule (paper §III-D): `hs_steps` when S ≥ γ (reliable), `ls_steps`
/// otherwise. Keys are the JSON interface of `hrapr eval --json` (`schedule`).
///
/// ```
/// use hrapr_uncertainty::schedule::Hierarchical;
/// let h = Hierarchical { gamma: 0.95, hs_steps: 10, ls_steps: 50 };
/// assert_eq!((h.steps(0.95), h.steps(0.9)), (10, 50));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Hierarchical {
    /// γ: S ≥ γ is reliable.
    pub gamma: f64,
    /// Steps for reliable queries (10 indoors, 30 outdoors).
    pub hs_steps: u32,
    /// Steps for the others (50).
    pub ls_steps: u32,
}

impl Hierarchical {
    /// The paper's indoor setting: γ 0.95, 10 steps for reliable queries, 50 for the others.
    pub const INDOOR: Self = Hierarchical {
        gamma: 0.95,
        hs_steps: 10,
        ls_steps: 50,
    };

    /// Whether a query of score `s` is reliable (S ≥ γ; a NaN score is not).
    pub fn reliable(&self, s: f64) -> bool {
        reliable(s, self.gamma)
    }

    /// Steps for a query of score `s`.
    pub fn steps(&self, s: f64) -> u32 {
        if self.reliable(s) {
            self.hs_steps
        } else {
            self.ls_steps
        }
    }
}

/// A refinement schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum RefineSchedule {
    /// The same number of steps for every query.
    Uniform {
        /// Steps.
        steps: usize,
    },
    /// HR-APR's: `hs_steps` when S ≥ γ, `ls_steps` otherwise.
    Hierarchical(Hierarchical),
    /// `max` steps at S ≤ `s_low`, `min` at S ≥ `s_high`, linear (rounded) in between.
    Continuous {
        /// Score at and below which `max` steps are spent.
        s_low: f64,
        /// Score at and above which `min` steps are spent.
        s_high: f64,
        /// Fewest steps.
        min: usize,
        /// Most steps.
        max: usize,
    },
    /// Every query first gets `hs` steps; it stops there when the refiner's own record says
    /// that more steps would not pay — it is reliable (S ≥ γ) and its loss is at most
    /// `max_loss` (converged), or its loss fell by less than `min_progress` (a fraction of the
    /// loss) over the last `window` steps (stalled, whatever its score) — and goes on to `ls`
    /// otherwise.
    Escalate {
        /// γ and the two budgets: `hs_steps` for every query, `ls_steps` for those that go on.
        #[serde(flatten)]
        rule: Hierarchical,
        /// Largest loss at step `hs` that counts as converged for a reliable query.
        max_loss: f64,
        /// Steps over which progress is measured at step `hs` (0: no stall test).
        window: usize,
        /// Relative loss decrease over `window` steps under which a query counts as stalled.
        min_progress: f64,
    },
}

impl RefineSchedule {
    /// The escalating schedule's largest converged loss unless told otherwise.
    pub const ESCALATE_MAX_LOSS: f64 = 0.3;
    /// The escalating schedule's progress window unless told otherwise.
    pub const ESCALATE_WINDOW: usize = 5;
    /// The escalating schedule's stall threshold unless told otherwise.
    pub const ESCALATE_MIN_PROGRESS: f64 = 0.03;

    /// The escalating schedule over `rule` with the default convergence and stall tests.
    pub fn escalate(rule: Hierarchical) -> Self {
        RefineSchedule::Escalate {
            rule,
            max_loss: Self::ESCALATE_MAX_LOSS,
            window: Self::ESCALATE_WINDOW,
            min_progress: Self::ESCALATE_MIN_PROGRESS,
        }
    }

    /// Steps for a query of score `s`.
    ///
    /// ```
    /// use hrapr_uncertainty::schedule::{Hierarchical, RefineSchedule};
    /// let h = RefineSchedule::Hierarchical(Hierarchical { gamma: 0.95, hs_steps: 10, ls_steps: 50 });
    /// assert_eq!(h.steps(0.95), 10);
    /// assert_eq!(h.steps(0.949), 50);
    /// let c = RefineSchedule::Continuous { s_low: 0.8, s_high: 1.0, min: 10, max: 50 };
    /// assert_eq!(c.steps(0.9), 30);
    /// ```
    pub fn steps(&self, s: f64) -> usize {
        match *self {
            RefineSchedule::Uniform { steps } => steps,
            RefineSchedule::Escalate { rule, .. } => rule.ls_steps as usize,
            RefineSchedule::Hierarchical(rule) => rule.steps(s) as usize,
            RefineSchedule::Continuous {
                s_low,
                s_high,
                min,
                max,
            } => {
                if s.is_nan() || s <= s_low {
                    return max;
                }
                if s >= s_high {
                    return min;
                }
                let u = (s - s_low) / (s_high - s_low);
                (max as f64 - u * (max as f64 - min as f64)).round() as usize
            }
        }
    }

    /// The most steps any query can get.
    pub fn max_steps(&self) -> usize {
        match *self {
            RefineSchedule::Uniform { steps } => steps,
            RefineSchedule::Hierarchical(rule) | RefineSchedule::Escalate { rule, .. } => {
                rule.hs_steps.max(rule.ls_steps) as usize
            }
            RefineSchedule::Continuous { min, max, .. } => min.max(max),
        }
    }

    /// Whether a query of score `s` whose refinement has reached `poses` (initial first, one
    /// per step) with `losses` (one per pose) stops here, short of [`Self::steps`]. Only the
    /// escalating schedule stops a query this way, and only at step `hs`.
    ///
    /// ```
    /// use hrapr_geometry::Pose;
    /// use hrapr_uncertainty::schedule::{Hierarchical, RefineSchedule};
    /// let e = RefineSchedule::Escalate {
    ///     rule: Hierarchical { gamma: 0.9, hs_steps: 2, ls_steps: 50 },
    ///     max_loss: 0.3, window: 1, min_progress: 0.03,
    /// };
    /// let p = [Pose::from_centre_wxyz([0.0; 3], [1.0, 0.0, 0.0, 0.0]).unwrap(); 3];
    /// assert!(e.stops_early(0.95, &p, &[0.6, 0.4, 0.25])); // reliable and converged
    /// assert!(!e.stops_early(0.85, &p, &[0.6, 0.4, 0.25])); // unreliable, still improving
    /// assert!(!e.stops_early(0.95, &p, &[0.6, 0.5, 0.4])); // loss still high and falling
    /// assert!(e.stops_early(0.0, &p, &[0.6, 0.5, 0.49])); // stalled: −2 % in the last step
    /// assert!(!e.stops_early(0.95, &p[..2], &[0.6, 0.25])); // not at step hs yet
    /// ```
    pub fn stops_early(&self, s: f64, poses: &[Pose], losses: &[f64]) -> bool {
        let RefineSchedule::Escalate {
            rule,
            max_loss,
            window,
            min_progress,
        } = *self
        else {
            return false;
        };
        let k = poses.len().saturating_sub(1);
        if k != rule.hs_steps as usize || losses.len() <= k {
            return false;
        }
        let converged = rule.reliable(s) && losses[k] <= max_loss;
        let stalled = window > 0 && k >= window && {
            let before = losses[k - window];
            before > 0.0 && (before - losses[k]) / before < min_progress
        };
        converged || stalled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hierarchical_selects_by_gamma_inclusive() {
        let s = RefineSchedule::Hierarchical(Hierarchical {
            gamma: 0.97,
            hs_steps: 30,
            ls_steps: 50,
        });
        assert_eq!(s.steps(1.0), 30);
        assert_eq!(s.steps(0.97), 30);
        assert_eq!(s.steps(0.9699), 50);
        // S = 0 (nothing retrieved) is unreliable.
        assert_eq!(s.steps(0.0), 50);
        assert_eq!(s.max_steps(), 50);
    }

    #[test]
    fn continuous_is_monotone_and_hits_its_ends() {
        let s = RefineSchedule::Continuous {
            s_low: 0.5,
            s_high: 0.98,
            min: 10,
            max: 50,
        };
        let mut last = usize::MAX;
        for i in 0..=100 {
            let n = s.steps(i as f64 / 100.0);
            assert!(n <= last && (10..=50).contains(&n));
            last = n;
        }
        assert_eq!(s.steps(0.5), 50);
        assert_eq!(s.steps(0.98), 10);
        assert_eq!(s.steps(f64::NAN), 50);
    }
}
