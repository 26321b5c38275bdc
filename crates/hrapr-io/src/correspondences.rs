//! 2D–3D correspondences of one camera, as text: a first line `width height fx fy cx cy`
//! (the pinhole camera, pixels), then one `u v X Y Z` line per correspondence (the pixel, with
//! pixel centres at half-integers, and the world point); `#` lines are comments.
//!
//! ```
//! use hrapr_io::correspondences::parse_correspondences;
//! let text = "# a camera and two points\n320 240 292.5 292.5 160 120\n10.5 20.5 0.1 0.2 3\n1 2 0 0 2\n";
//! let c = parse_correspondences(text, "c.txt".as_ref()).unwrap();
//! assert_eq!((c.intrinsics.width, c.pixels.len()), (320, 2));
//! assert_eq!(c.world[0], [0.1, 0.2, 3.0]);
//! ```

use crate::parse::{lines, read_text};
use crate::FormatError;
use hrapr_geometry::Intrinsics;
use std::io::Write;
use std::path::Path;

/// A camera's 2D–3D correspondences.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrespondenceFile {
    /// The pinhole camera.
    pub intrinsics: Intrinsics,
    /// Pixels.
    pub pixels: Vec<[f64; 2]>,
    /// World points, one per pixel.
    pub world: Vec<[f64; 3]>,
}

/// Parses the text of a correspondences file; `path` names it in errors.
pub fn parse_correspondences(text: &str, path: &Path) -> Result<CorrespondenceFile, FormatError> {
    let mut rows = lines(text, path, 0).filter(|f| !f.fields[0].starts_with('#'));
    let first = rows
        .next()
        .ok_or_else(|| FormatError::file(path, "empty: expected `width height fx fy cx cy`"))?;
    first.expect(&["width", "height", "fx", "fy", "cx", "cy"], false)?;
    let [w, h, fx, fy, cx, cy] = first.numbers(0, ["width", "height", "fx", "fy", "cx", "cy"])?;
    if !(w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 && w < 1e6 && h < 1e6) {
        return Err(first.error("width and height must be whole numbers of pixels ≥ 1"));
    }
    if !(fx > 0.0 && fy > 0.0) {
        return Err(first.error("fx and fy must be positive"));
    }
    let mut out = CorrespondenceFile {
        intrinsics: Intrinsics::from_size_and_params(w as u32, h as u32, [fx, fy, cx, cy]),
        pixels: Vec::new(),
        world: Vec::new(),
    };
    for f in rows {
        f.expect(&["u", "v", "X", "Y", "Z"], false)?;
        let [u, v, x, y, z] = f.numbers(0, ["u", "v", "X", "Y", "Z"])?;
        out.pixels.push([u, v]);
        out.world.push([x, y, z]);
    }
    Ok(out)
}

/// Reads a correspondences file.
pub fn read_correspondences(path: &Path) -> Result<CorrespondenceFile, FormatError> {
    parse_correspondences(&read_text(path)?, path)
}

/// Writes a correspondences file atomically.
pub fn write_correspondences(path: &Path, c: &CorrespondenceFile) -> Result<(), FormatError> {
    let k = &c.intrinsics;
    crate::atomic::write_atomically(path, |w: &mut dyn Write| {
        writeln!(
            w,
            "{} {} {} {} {} {}",
            k.width, k.height, k.fx, k.fy, k.cx, k.cy
        )?;
        for (p, x) in c.pixels.iter().zip(&c.world) {
            writeln!(w, "{} {} {} {} {}", p[0], p[1], x[0], x[1], x[2])?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_lines_name_line_and_field() {
        let p = Path::new("c.txt");
        let e = parse_correspondences("320 240 300 300 160 120\n1 2 3 x 5\n", p).unwrap_err();
        assert!(
            e.to_string().contains("c.txt:2") && e.to_string().contains('Y'),
            "{e}"
        );
        let e = parse_correspondences("320 240 300 300 160\n", p).unwrap_err();
        assert!(e.to_string().contains("c.txt:1"), "{e}");
        let e = parse_correspondences("320 240 -3 300 160 120\n", p).unwrap_err();
        assert!(e.to_string().contains("positive"), "{e}");
        assert!(parse_correspondences("", p)
            .unwrap_err()
            .to_string()
            .contains("empty"));
    }

    #[test]
    fn written_files_read_back_equal() {
        let c = CorrespondenceFile {
            intrinsics: Intrinsics::seven_scenes_like(64, 48),
            pixels: vec![[1.25, 2.5], [0.1, 47.9]],
            world: vec![[0.1, -0.2, 3.0], [1e-3, 2.0, 1.0 / 3.0]],
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.txt");
        write_correspondences(&p, &c).unwrap();
        assert_eq!(read_correspondences(&p).unwrap(), c);
    }
}
