//! Small helpers shared by subcommands.

use std::path::Path;

/// Whether a stage whose outputs are `outputs` should be skipped: all exist and no
/// `--overwrite` was given. Logs the decision.
pub fn skip_done(outputs: &[&Path], overwrite: bool) -> bool {
    if !overwrite && !outputs.is_empty() && outputs.iter().all(|p| p.exists()) {
        tracing::info!(
            "{} {}; skipping (use --overwrite to redo)",
            outputs
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            if outputs.len() == 1 {
                "exists"
            } else {
                "exist"
            }
        );
        return true;
    }
    false
}

/// A progress bar with the house style.
pub fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} ({eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// Parses `N=FILE`.
pub fn parse_refined(s: &str) -> Result<(u32, std::path::PathBuf), String> {
    let (n, f) = s
        .split_once('=')
        .ok_or_else(|| format!("expected STEPS=FILE, got `{s}`"))?;
    let n: u32 = n
        .trim()
        .parse()
        .map_err(|_| format!("`{n}` is not a number of steps"))?;
    if f.is_empty() {
        return Err("empty file name".into());
    }
    Ok((n, f.into()))
}
