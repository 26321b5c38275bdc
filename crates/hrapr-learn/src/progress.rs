//! How training reports its progress: bars on stderr, or nothing.

use indicatif::ProgressBar;

/// How training reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Progress bars on stderr.
    Bars,
    /// Nothing.
    Quiet,
}

pub(crate) fn bar(len: u64, msg: &str, progress: Progress) -> ProgressBar {
    if progress == Progress::Quiet {
        return ProgressBar::hidden();
    }
    hrapr_io::progress::bar(len, msg)
}
