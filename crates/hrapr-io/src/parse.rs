//! Shared helpers for whitespace-separated text formats.

use crate::FormatError;
use std::path::Path;

/// The fields of one non-empty line, with its 1-based number, for error messages.
pub(crate) struct Fields<'a> {
    pub path: &'a Path,
    pub line: usize,
    pub fields: Vec<&'a str>,
}

impl<'a> Fields<'a> {
    /// Requires exactly `names.len()` fields (or at least, when `at_least`).
    pub fn expect(&self, names: &[&str], at_least: bool) -> Result<(), FormatError> {
        let n = self.fields.len();
        let ok = if at_least {
            n >= names.len()
        } else {
            n == names.len()
        };
        if !ok {
            return Err(FormatError::line(
                self.path,
                self.line,
                format!(
                    "expected {} fields `{}`, found {n}",
                    names.len(),
                    names.join(" ")
                ),
            ));
        }
        Ok(())
    }

    /// Field `i` as a finite number; `name` is the field's name in the format.
    pub fn number(&self, i: usize, name: &str) -> Result<f64, FormatError> {
        let raw = self.fields[i];
        let v: f64 = raw.parse().map_err(|_| {
            FormatError::line(
                self.path,
                self.line,
                format!("field `{name}` is not a number: `{raw}`"),
            )
        })?;
        if !v.is_finite() {
            return Err(FormatError::line(
                self.path,
                self.line,
                format!("field `{name}` is not finite: `{raw}`"),
            ));
        }
        Ok(v)
    }

    /// Fields `start..start + N` as finite numbers.
    pub fn numbers<const N: usize>(
        &self,
        start: usize,
        names: [&str; N],
    ) -> Result<[f64; N], FormatError> {
        let mut out = [0.0; N];
        for (k, name) in names.iter().enumerate() {
            out[k] = self.number(start + k, name)?;
        }
        Ok(out)
    }

    pub fn error(&self, message: impl Into<String>) -> FormatError {
        FormatError::line(self.path, self.line, message)
    }
}

/// Non-empty lines of `text` split on whitespace, skipping the first `skip` lines.
pub(crate) fn lines<'a>(
    text: &'a str,
    path: &'a Path,
    skip: usize,
) -> impl Iterator<Item = Fields<'a>> {
    text.lines()
        .enumerate()
        .skip(skip)
        .filter_map(move |(i, l)| {
            let fields: Vec<&str> = l.split_whitespace().collect();
            (!fields.is_empty()).then_some(Fields {
                path,
                line: i + 1,
                fields,
            })
        })
}

/// Reads a whole text file.
pub(crate) fn read_text(path: &Path) -> Result<String, FormatError> {
    std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))
}

/// Formats a float with the shortest representation that round-trips.
pub(crate) fn fmt_f64(v: f64) -> String {
    format!("{v}")
}

/// `qw qx qy qz tx ty tz` of the world-to-camera transform of a camera-to-world pose, the
/// convention of COLMAP, kapture, visuallocalization.net and the map-free benchmark.
pub(crate) fn world_to_camera_fields(pose: &hrapr_geometry::Pose) -> [f64; 7] {
    let (r, t) = pose.to_world_to_camera();
    let q = r.quaternion();
    [q.w, q.i, q.j, q.k, t.x, t.y, t.z]
}

/// The camera-to-world pose of the world-to-camera fields `qw qx qy qz tx ty tz` at
/// `start..start + 7` of a line (the quaternion of any non-zero norm).
pub(crate) fn pose_from_world_to_camera(
    f: &Fields<'_>,
    start: usize,
) -> Result<hrapr_geometry::Pose, FormatError> {
    let q = f.numbers(start, ["qw", "qx", "qy", "qz"])?;
    let t = f.numbers(start + 4, ["tx", "ty", "tz"])?;
    let q = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
    if q.norm() < 1e-12 {
        return Err(f.error("field `qw qx qy qz`: quaternion has zero norm"));
    }
    Ok(hrapr_geometry::Pose::from_world_to_camera(
        nalgebra::UnitQuaternion::from_quaternion(q),
        nalgebra::Vector3::from(t),
    ))
}
