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

    /// The average over scenes as the paper's tables give it: every statistic the mean of the
    /// scenes' values (the "Avg." row of Tables II and III is the mean of per-scene medians),
    /// `count` their sum; `None` for no scene.
    ///
    /// ```
    /// use hrapr_eval::metrics::Metrics;
    /// use hrapr_geometry::PoseError;
    /// let e = |t, r| PoseError { translation_m: t, rotation_deg: r };
    /// let a = Metrics::from_errors(&[e(0.1, 1.0), e(0.3, 3.0)]).unwrap();
    /// let b = Metrics::from_errors(&[e(1.0, 10.0)]).unwrap();
    /// let avg = Metrics::average(&[a, b]).unwrap();
    /// assert_eq!(avg.count, 3);
    /// assert!((avg.median_t_m - 0.6).abs() < 1e-12); // (0.2 + 1.0) / 2, not the pooled 0.3
    /// assert_eq!(avg.acc_high, 0.25); // (0.5 + 0) / 2
    /// ```
    pub fn average(scenes: &[Metrics]) -> Option<Self> {
        if scenes.is_empty() {
            return None;
        }
        let n = scenes.len() as f64;
        let mean = |f: fn(&Metrics) -> f64| scenes.iter().map(f).sum::<f64>() / n;
        Some(Self {
            count: scenes.iter().map(|m| m.count).sum(),
            median_t_m: mean(|m| m.median_t_m),
            median_r_deg: mean(|m| m.median_r_deg),
            mean_t_m: mean(|m| m.mean_t_m),
            mean_r_deg: mean(|m| m.mean_r_deg),
            q1_t_m: mean(|m| m.q1_t_m),
            q3_t_m: mean(|m| m.q3_t_m),
            q1_r_deg: mean(|m| m.q1_r_deg),
            q3_r_deg: mean(|m| m.q3_r_deg),
            acc_high: mean(|m| m.acc_high),
            acc_medium: mean(|m| m.acc_medium),
            acc_low: mean(|m| m.acc_low),
            acc_5cm_5deg: mean(|m| m.acc_5cm_5deg),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_errors_no_metrics() {
        assert!(Metrics::from_errors(&[]).is_none());
        assert!(Metrics::average(&[]).is_none());
    }

    #[test]
    fn average_of_one_scene_is_that_scene() {
        let e = |t, r| PoseError {
            translation_m: t,
            rotation_deg: r,
        };
        let m = Metrics::from_errors(&[e(0.1, 1.0), e(0.7, 9.0), e(0.4, 2.5)]).unwrap();
        assert_eq!(Metrics::average(&[m]), Some(m));
    }
}
