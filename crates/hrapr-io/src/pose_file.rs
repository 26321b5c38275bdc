//! The HR-APR pose file: one line per image, `name x y z qw qx qy qz`.
//!
//! `x y z` is the camera centre in world coordinates and `qw qx qy qz` the camera-to-world
//! rotation (upstream README). Quaternions are normalised on reading; q and −q are the same
//! rotation and the writer puts them on the `w ≥ 0` hemisphere.

use crate::atomic::write_atomically;
use crate::parse::{fmt_f64, lines, read_text};
use crate::FormatError;
use hrapr_geometry::Pose;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

/// One image and its pose.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedPose {
    /// Image name as written in the file, e.g. `seq-03/frame-000000.color.png`.
    pub name: String,
    /// The pose.
    pub pose: Pose,
}

/// An ordered list of named poses with unique names and lookup by name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseList {
    entries: Vec<NamedPose>,
    index: HashMap<String, usize>,
}

impl PoseList {
    /// An empty list.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends an entry; returns the index of the earlier entry when the name is taken.
    pub fn push(&mut self, name: String, pose: Pose) -> Result<(), usize> {
        if let Some(&i) = self.index.get(&name) {
            return Err(i);
        }
        self.index.insert(name.clone(), self.entries.len());
        self.entries.push(NamedPose { name, pose });
        Ok(())
    }

    /// Builds a list from entries, failing on the first duplicate name.
    pub fn from_entries(entries: impl IntoIterator<Item = NamedPose>) -> Result<Self, String> {
        let mut list = Self::new();
        for e in entries {
            let name = e.name.clone();
            list.push(e.name, e.pose).map_err(|_| name)?;
        }
        Ok(list)
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there are no entries.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The pose of `name`.
    pub fn get(&self, name: &str) -> Option<&Pose> {
        self.index.get(name).map(|&i| &self.entries[i].pose)
    }

    /// The position of `name` in file order.
    pub fn position(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied()
    }

    /// Entries in file order.
    pub fn entries(&self) -> &[NamedPose] {
        &self.entries
    }

    /// Iterates over entries in file order.
    pub fn iter(&self) -> std::slice::Iter<'_, NamedPose> {
        self.entries.iter()
    }

    /// The poses of `names`, in that order; the first missing name is the error.
    pub fn aligned_to<'a>(
        &self,
        names: impl IntoIterator<Item = &'a str>,
    ) -> Result<Vec<Pose>, String> {
        names
            .into_iter()
            .map(|n| self.get(n).copied().ok_or_else(|| n.to_string()))
            .collect()
    }
}

impl<'a> IntoIterator for &'a PoseList {
    type Item = &'a NamedPose;
    type IntoIter = std::slice::Iter<'a, NamedPose>;
    fn into_iter(self) -> Self::IntoIter {
        self.entries.iter()
    }
}

const FIELDS: [&str; 8] = ["name", "x", "y", "z", "qw", "qx", "qy", "qz"];

/// Parses the text of a pose file; `path` is used in error messages.
pub fn parse_pose_file(text: &str, path: &Path) -> Result<PoseList, FormatError> {
    let mut list = PoseList::new();
    let mut lines_of = Vec::new();
    for f in lines(text, path, 0) {
        f.expect(&FIELDS, false)?;
        let c = f.numbers(1, ["x", "y", "z"])?;
        let q = f.numbers(4, ["qw", "qx", "qy", "qz"])?;
        let pose = Pose::from_centre_wxyz(c, q)
            .map_err(|e| f.error(format!("field `qw qx qy qz`: {e}")))?;
        if let Err(first) = list.push(f.fields[0].to_string(), pose) {
            return Err(f.error(format!(
                "duplicate image name `{}` (first on line {})",
                f.fields[0], lines_of[first]
            )));
        }
        lines_of.push(f.line);
    }
    Ok(list)
}

/// Reads a pose file.
pub fn read_pose_file(path: &Path) -> Result<PoseList, FormatError> {
    parse_pose_file(&read_text(path)?, path)
}

/// Writes a pose file atomically, in list order.
pub fn write_pose_file(path: &Path, poses: &PoseList) -> Result<(), FormatError> {
    write_atomically(path, |w| {
        for e in poses {
            write_pose_line(w, &e.name, &e.pose)?;
        }
        Ok(())
    })
}

pub(crate) fn write_pose_line(w: &mut dyn Write, name: &str, p: &Pose) -> std::io::Result<()> {
    let q = p.wxyz();
    writeln!(
        w,
        "{name} {} {} {} {} {} {} {}",
        fmt_f64(p.centre.x),
        fmt_f64(p.centre.y),
        fmt_f64(p.centre.z),
        fmt_f64(q[0]),
        fmt_f64(q[1]),
        fmt_f64(q[2]),
        fmt_f64(q[3])
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn err(text: &str) -> String {
        parse_pose_file(text, Path::new("p.txt"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_input_names_file_line_and_field() {
        let good = "a.png 1 2 3 1 0 0 0\n";
        assert_eq!(
            err(&format!("{good}b.png 1 2 3 1 0 0\n")),
            "p.txt:2: expected 8 fields `name x y z qw qx qy qz`, found 7"
        );
        assert_eq!(
            err("a.png 1 two 3 1 0 0 0\n"),
            "p.txt:1: field `y` is not a number: `two`"
        );
        assert_eq!(
            err("a.png 1 2 3 NaN 0 0 0\n"),
            "p.txt:1: field `qw` is not finite: `NaN`"
        );
        assert_eq!(
            err("a.png 1 2 inf 1 0 0 0\n"),
            "p.txt:1: field `z` is not finite: `inf`"
        );
        assert_eq!(
            err("a.png 1 2 3 0 0 0 0\n"),
            "p.txt:1: field `qw qx qy qz`: quaternion has zero or non-finite norm (0)"
        );
        assert_eq!(
            err(&format!("{good}\n{good}")),
            "p.txt:3: duplicate image name `a.png` (first on line 1)"
        );
    }

    #[test]
    fn quaternions_are_normalised() {
        let l = parse_pose_file("a 0 0 0 2 0 0 0\n", Path::new("p")).unwrap();
        assert_eq!(l.get("a").unwrap().wxyz(), [1.0, 0.0, 0.0, 0.0]);
    }

    proptest! {
        #[test]
        fn round_trip(poses in prop::collection::vec(
            (prop::array::uniform3(-100.0f64..100.0), prop::array::uniform4(-1.0f64..1.0)), 1..20)) {
            let mut list = PoseList::new();
            for (i, (c, q)) in poses.iter().enumerate() {
                prop_assume!(q.iter().map(|v| v * v).sum::<f64>() > 1e-3);
                list.push(format!("seq-01/frame-{i:06}.color.png"), Pose::from_centre_wxyz(*c, *q).unwrap()).unwrap();
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("poses.txt");
            write_pose_file(&path, &list).unwrap();
            let back = read_pose_file(&path).unwrap();
            prop_assert_eq!(back.len(), list.len());
            for (a, b) in list.iter().zip(back.iter()) {
                prop_assert_eq!(&a.name, &b.name);
                prop_assert!((a.pose.centre - b.pose.centre).norm() < 1e-12);
                prop_assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-7);
            }
        }
    }
}
