//! The one progress-bar style of every stage that takes longer than a second.

use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar of `len` steps labelled `what`, on stderr.
///
/// ```
/// let pb = hrapr_io::progress::bar(3, "scoring");
/// pb.inc(3);
/// pb.finish_and_clear();
/// ```
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>14} [{bar:30}] {pos}/{len} {per_sec} ETA {eta}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}
