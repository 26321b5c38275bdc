//! Helpers for the end-to-end tests: the hrapr binary and the shared files (the authors'
//! DFNet results, real 7-Scenes frames).
#![allow(dead_code)]

pub mod http;

use std::path::PathBuf;

/// The authors' DFNet result files: `$HRAPR_SHARED/data/hr-apr-results/DFNet`, or
/// `../shared/...` beside the repository. Panics with a clear message when absent, unless
/// `HRAPR_SKIP_SHARED=1`, in which case it returns `None` and the test says it was skipped.
pub fn dfnet() -> Option<PathBuf> {
    shared_dir("data/hr-apr-results/DFNet", "7Scenes/fire_test_gt.txt")
}

/// The shared real 7-Scenes stairs frames (`$HRAPR_SHARED/data/real/7scenes-stairs`), as
/// [`dfnet`] finds its files.
pub fn stairs() -> Option<PathBuf> {
    shared_dir("data/real/7scenes-stairs", "7scenes/TrainSplit.txt")
}

fn shared_dir(dir: &str, marker: &str) -> Option<PathBuf> {
    let shared = std::env::var_os("HRAPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    let dir = shared.join(dir);
    if dir.join(marker).exists() {
        return Some(dir);
    }
    if std::env::var_os("HRAPR_SKIP_SHARED").is_some_and(|v| v == "1") {
        eprintln!(
            "SKIPPED: the shared files are not at {} (HRAPR_SKIP_SHARED=1)",
            dir.display()
        );
        return None;
    }
    panic!(
        "the shared files are not at {}: set HRAPR_SHARED to the folder holding data/, \
         or HRAPR_SKIP_SHARED=1 to skip the tests that need them",
        dir.display()
    );
}

/// The results root (parent of `DFNet`).
pub fn results_root() -> Option<PathBuf> {
    dfnet().map(|d| d.parent().unwrap().to_path_buf())
}

/// The `hrapr` binary.
pub fn hrapr() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("hrapr").unwrap()
}

/// Runs hrapr and returns stdout, asserting success.
pub fn run_ok(args: &[&str]) -> String {
    let out = hrapr().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "hrapr {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Runs hrapr expecting failure; returns stderr.
pub fn run_err(args: &[&str]) -> String {
    let out = hrapr().args(args).output().unwrap();
    assert!(
        !out.status.success(),
        "hrapr {args:?} unexpectedly succeeded"
    );
    String::from_utf8(out.stderr).unwrap()
}

/// Scene file path as a string.
pub fn f(dir: &std::path::Path, rel: &str) -> String {
    dir.join(rel).display().to_string()
}

/// Median of the camera-centre distances between the poses of pose file `poses` and those of
/// `gt` over `gt`'s images.
pub fn median_translation(poses: &std::path::Path, gt: &std::path::Path) -> f64 {
    let p = hrapr_io::pose_file::read_pose_file(poses).unwrap();
    let g = hrapr_io::pose_file::read_pose_file(gt).unwrap();
    let mut d: Vec<f64> = g
        .iter()
        .map(|e| (p.get(&e.name).unwrap().centre - e.pose.centre).norm())
        .collect();
    d.sort_by(f64::total_cmp);
    let n = d.len();
    if n % 2 == 1 {
        d[n / 2]
    } else {
        (d[n / 2 - 1] + d[n / 2]) / 2.0
    }
}
