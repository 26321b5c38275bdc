//! How many refinement steps a query gets from its similarity score S (paper §III-D): the
//! two-level hierarchical schedule (few steps when S ≥ γ, many otherwise), a continuous one
//! (steps falling linearly with S), or the same number everywhere.

use serde::{Deserialize, Serialize};

/// A refinement schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum RefineSchedule {
    /// The same number of steps for every query.
    Uniform {
        /// Steps.
        steps: usize,
    },
    /// HR-APR's: `hs` steps when S ≥ γ, `ls` otherwise.
    Hierarchical {
        /// γ.
        gamma: f32,
        /// Steps for reliable queries (10 indoors, 30 outdoors).
        hs: usize,
        /// Steps for the others (50).
        ls: usize,
    },
    /// `max` steps at S ≤ `s_low`, `min` at S ≥ `s_high`, linear (rounded) in between.
    Continuous {
        /// Score at and below which `max` steps are spent.
        s_low: f32,
        /// Score at and above which `min` steps are spent.
        s_high: f32,
        /// Fewest steps.
        min: usize,
        /// Most steps.
        max: usize,
    },
}

impl RefineSchedule {
    /// Steps for a query of score `s`.
    ///
    /// ```
    /// use hrapr_refine::schedule::RefineSchedule;
    /// let h = RefineSchedule::Hierarchical { gamma: 0.95, hs: 10, ls: 50 };
    /// assert_eq!(h.steps(0.95), 10);
    /// assert_eq!(h.steps(0.949), 50);
    /// let c = RefineSchedule::Continuous { s_low: 0.8, s_high: 1.0, min: 10, max: 50 };
    /// assert_eq!(c.steps(0.9), 30);
    /// ```
    pub fn steps(&self, s: f32) -> usize {
        match *self {
            RefineSchedule::Uniform { steps } => steps,
            RefineSchedule::Hierarchical { gamma, hs, ls } => {
                if s >= gamma {
                    hs
                } else {
                    ls
                }
            }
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
                let u = ((s - s_low) / (s_high - s_low)) as f64;
                (max as f64 - u * (max as f64 - min as f64)).round() as usize
            }
        }
    }

    /// The most steps any query can get.
    pub fn max_steps(&self) -> usize {
        match *self {
            RefineSchedule::Uniform { steps } => steps,
            RefineSchedule::Hierarchical { hs, ls, .. } => hs.max(ls),
            RefineSchedule::Continuous { min, max, .. } => min.max(max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hierarchical_selects_by_gamma_inclusive() {
        let s = RefineSchedule::Hierarchical {
            gamma: 0.97,
            hs: 30,
            ls: 50,
        };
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
            let n = s.steps(i as f32 / 100.0);
            assert!(n <= last && (10..=50).contains(&n));
            last = n;
        }
        assert_eq!(s.steps(0.5), 50);
        assert_eq!(s.steps(0.98), 10);
        assert_eq!(s.steps(f32::NAN), 50);
    }
}
