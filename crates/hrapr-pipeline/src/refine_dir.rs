//! The output folder of `hrapr refine`, its file names defined once: a uniform run's poses
//! after each kept step count, and each live schedule's poses, record and losses.

use std::path::{Path, PathBuf};

/// A live schedule's run, which names its files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiveRun {
    /// HR-APR's two-level rule.
    Hierarchical,
    /// The escalating schedule.
    Escalate,
    /// The continuous schedule.
    Continuous,
}

impl LiveRun {
    /// The stem of its files.
    pub fn name(self) -> &'static str {
        match self {
            LiveRun::Hierarchical => "hierarchical",
            LiveRun::Escalate => "escalate",
            LiveRun::Continuous => "continuous",
        }
    }
}

/// The output folder of `hrapr refine`.
///
/// ```
/// use hrapr_pipeline::refine_dir::{LiveRun, RefineDir};
/// let d = RefineDir::new("out/refine");
/// assert!(d.uniform(50).ends_with("refined_50.txt"));
/// assert!(d.live_record(LiveRun::Escalate).ends_with("escalate.json"));
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RefineDir(pub PathBuf);

impl RefineDir {
    /// The folder at `path`.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        RefineDir(path.into())
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// A uniform run's poses after `steps` steps.
    pub fn uniform(&self, steps: usize) -> PathBuf {
        self.0.join(format!("refined_{steps}.txt"))
    }

    /// A uniform run's record (`RefineRecord`).
    pub fn uniform_record(&self) -> PathBuf {
        self.0.join("refine.json")
    }

    /// A uniform run's losses per query and kept step count.
    pub fn uniform_losses(&self) -> PathBuf {
        self.0.join("losses.csv")
    }

    /// A live run's poses.
    pub fn live(&self, run: LiveRun) -> PathBuf {
        self.0.join(format!("{}.txt", run.name()))
    }

    /// A live run's record (`RefineRecord`).
    pub fn live_record(&self, run: LiveRun) -> PathBuf {
        self.0.join(format!("{}.json", run.name()))
    }

    /// The geometric step's rows (inliers, inlier ratio, reprojection RMS, time) beside the
    /// poses file `poses` of a run with a map: `refined_50_geometric.csv`, `escalate_geometric.csv`.
    pub fn geometric(&self, poses: &Path) -> PathBuf {
        let stem = poses.file_stem().unwrap_or_default().to_string_lossy();
        self.0.join(format!("{stem}_geometric.csv"))
    }

    /// The geometric step's inliers per query in HR-APR's `name score` format beside the poses
    /// file `poses` (`refined_0_confidence.txt`): the confidence `hrapr convert --to mapfree
    /// --similarity` writes.
    pub fn confidence(&self, poses: &Path) -> PathBuf {
        let stem = poses.file_stem().unwrap_or_default().to_string_lossy();
        self.0.join(format!("{stem}_confidence.txt"))
    }

    /// A live run's losses per query.
    pub fn live_losses(&self, run: LiveRun) -> PathBuf {
        self.0.join(format!("{}_losses.csv", run.name()))
    }
}
