//! Flag values with a syntax of their own.

use std::path::PathBuf;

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

#[cfg(test)]
mod tests {
    use super::*;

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
