//! Summary statistics of pose errors: medians, means, quartiles and the shares of queries
//! within the accuracy levels of Sattler et al. (2018) used by the paper.

pub use hrapr_geometry::quantile_sorted;
use hrapr_geometry::PoseError;
use serde::Serialize;

/// An accuracy level: a query counts when both errors are within the thresholds (inclusive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccuracyLevel {
    /// Translation threshold, metres.
    pub t_m: f64,
    /// Rotation threshold, degrees.
    pub r_deg: f64,
}

/// High accuracy: (0.25 m, 2°).
pub const HIGH: AccuracyLevel = AccuracyLevel {
    t_m: 0.25,
    r_deg: 2.0,
};
/// Medium accuracy: (0.5 m, 5°).
pub const MEDIUM: AccuracyLevel = AccuracyLevel {
    t_m: 0.5,
    r_deg: 5.0,
};
/// Low accuracy: (5 m, 10°).
pub const LOW: AccuracyLevel = AccuracyLevel {
    t_m: 5.0,
    r_deg: 10.0,
};
/// The classic 7Scenes level: (5 cm, 5°).
pub const FINE: AccuracyLevel = AccuracyLevel {
    t_m: 0.05,
    r_deg: 5.0,
};

/// Metrics of a set of queries. Keys are the JSON interface of `hrapr eval --json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Number of queries.
    pub count: usize,
    /// Median translation error, metres.
    pub median_t_m: f64,
    /// Median rotation error, degrees.
    pub median_r_deg: f64,
    /// Mean translation error, metres.
    pub mean_t_m: f64,
    /// Mean rotation error, degrees.
    pub mean_r_deg: f64,
    /// First quartile of the translation error, metres.
    pub q1_t_m: f64,
    /// Third quartile of the translation error, metres.
    pub q3_t_m: f64,
    /// First quartile of the rotation error, degrees.
    pub q1_r_deg: f64,
    /// Third quartile of the rotation error, degrees.
    pub q3_r_deg: f64,
    /// Share (0..1) within (0.25 m, 2°).
    pub acc_high: f64,
    /// Share within (0.5 m, 5°).
    pub acc_medium: f64,
    /// Share within (5 m, 10°).
    pub acc_low: f64,
    /// Share within (5 cm, 5°).
    pub acc_5cm_5deg: f64,
}

impl Metrics {
    /// Metrics of `errors`; `None` for an empty set (no NaN is ever produced).
    ///
    /// ```
    /// use hrapr_eval::metrics::Metrics;
    /// use hrapr_geometry::PoseError;
    /// let e = |t, r| PoseError { translation_m: t, rotation_deg: r };
    /// let m = Metrics::from_errors(&[e(0.1, 1.0), e(0.3, 3.0), e(1.0, 20.0), e(0.2, 1.5)]).unwrap();
    /// assert_eq!(m.median_t_m, 0.25); // numpy's median: mean of the two middle values
    /// assert_eq!(m.acc_high, 0.5);
    /// assert_eq!(m.acc_medium, 0.75);
    /// ```
    pub fn from_errors(errors: &[PoseError]) -> Option<Self> {
        if errors.is_empty() {
            return None;
        }
        let mut t: Vec<f64> = errors.iter().map(|e| e.translation_m).collect();
        let mut r: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
        t.sort_by(f64::total_cmp);
        r.sort_by(f64::total_cmp);
        let n = errors.len() as f64;
        let share = |l: AccuracyLevel| {
            errors.iter().filter(|e| e.within(l.t_m, l.r_deg)).count() as f64 / n
        };
        Some(Self {
            count: errors.len(),
            median_t_m: quantile_sorted(&t, 0.5),
            median_r_deg: quantile_sorted(&r, 0.5),
            mean_t_m: t.iter().sum::<f64>() / n,
            mean_r_deg: r.iter().sum::<f64>() / n,
            q1_t_m: quantile_sorted(&t, 0.25),
            q3_t_m: quantile_sorted(&t, 0.75),
            q1_r_deg: quantile_sorted(&r, 0.25),
            q3_r_deg: quantile_sorted(&r, 0.75),
            acc_high: share(HIGH),
            acc_medium: share(MEDIUM),
            acc_low: share(LOW),
            acc_5cm_5deg: share(FINE),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_errors_no_metrics() {
        assert!(Metrics::from_errors(&[]).is_none());
    }
}
