//! Flag values with a syntax of their own.

use anyhow::bail;
use hrapr_pipeline::gamma::GammaSource;
use std::path::{Path, PathBuf};

/// Parses `N=FILE`: refined poses after N steps.
pub fn parse_refined(s: &str) -> Result<(u32, PathBuf), String> {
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

/// Parses a number within 0..1 (a similarity threshold).
pub fn unit_interval(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(v) => Err(format!("{v} is not within 0..1")),
        Err(_) => Err(format!("`{s}` is not a number")),
    }
}

/// γ of `eval` and `refine`: a number, or `auto` — the choice `hrapr gamma` wrote to the file
/// given with `--calibration`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GammaArg {
    /// This threshold.
    Value(f64),
    /// From calibration queries.
    Auto,
}

impl Default for GammaArg {
    /// [`GammaSource::default`]'s number.
    fn default() -> Self {
        GammaArg::Value(hrapr_pipeline::refine::Hierarchical::INDOOR.gamma)
    }
}

impl std::str::FromStr for GammaArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "auto" {
            return Ok(GammaArg::Auto);
        }
        let g: f64 = s
            .parse()
            .map_err(|_| format!("`{s}`: expected a number within 0..1 or `auto`"))?;
        if !(0.0..=1.0).contains(&g) {
            return Err(format!("{g} is not within 0..1"));
        }
        Ok(GammaArg::Value(g))
    }
}

impl std::fmt::Display for GammaArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GammaArg::Value(g) => write!(f, "{g}"),
            GammaArg::Auto => f.write_str("auto"),
        }
    }
}

impl GammaArg {
    /// Where γ comes from: the number, or the calibration file `--gamma auto` reads.
    pub fn source(self, calibration: Option<&Path>) -> anyhow::Result<GammaSource> {
        match (self, calibration) {
            (GammaArg::Value(g), None) => Ok(GammaSource::Value(g)),
            (GammaArg::Value(_), Some(_)) => {
                bail!("--calibration is for --gamma auto; give one or the other")
            }
            (GammaArg::Auto, None) => {
                bail!("--gamma auto needs --calibration FILE (written by `hrapr gamma --out`)")
            }
            (GammaArg::Auto, Some(p)) => Ok(GammaSource::Calibrated(p.to_path_buf())),
        }
    }

    /// The threshold: the number, or γ of the calibration file.
    pub fn resolve(self, calibration: Option<&Path>) -> anyhow::Result<f64> {
        self.source(calibration)?.resolve()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_parses_numbers_and_auto_only() {
        assert_eq!("0.95".parse::<GammaArg>(), Ok(GammaArg::Value(0.95)));
        assert_eq!("auto".parse::<GammaArg>(), Ok(GammaArg::Auto));
        assert!("1.5".parse::<GammaArg>().is_err());
        assert!("high".parse::<GammaArg>().is_err());
        assert!(GammaArg::Auto.resolve(None).is_err());
        assert!(GammaArg::Value(0.9).resolve(Some(Path::new("x"))).is_err());
        assert_eq!(GammaArg::Value(0.9).resolve(None).unwrap(), 0.9);
    }

    #[test]
    fn refined_is_steps_then_a_file() {
        assert_eq!(parse_refined("10=a.txt"), Ok((10, "a.txt".into())));
        assert!(parse_refined("a.txt").unwrap_err().contains("STEPS=FILE"));
        assert!(parse_refined("x=a.txt")
            .unwrap_err()
            .contains("number of steps"));
        assert!(parse_refined("10=").is_err());
    }

    #[test]
    fn thresholds_are_numbers_within_0_and_1() {
        assert_eq!(unit_interval("0.95"), Ok(0.95));
        assert!(unit_interval("nan").is_err());
        assert!(unit_interval("1.5").unwrap_err().contains("0..1"));
    }
}
