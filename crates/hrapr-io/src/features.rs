//! Query and database embeddings as users have them: one `[N, D]` `.npy` matrix whose row i
//! belongs to line i of a pose file, or one `.npy` per image in the authors' layout.

use crate::npy::{read_npy_matrix, Matrix};
use crate::progress::bar;
use crate::{FormatError, PoseList};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// `DIR/<image name with its extension replaced by .npy>`, the authors' layout.
pub fn feature_path(dir: &Path, image_name: &str) -> PathBuf {
    dir.join(image_name).with_extension("npy")
}

/// Embeddings aligned with `poses` (read from `poses_path`): from a matrix (row i ↔ line i) or
/// a folder of per-image files; exactly one of the two.
///
/// ```
/// use hrapr_io::features::read_features;
/// use hrapr_io::npy::{write_npy_matrix, Matrix};
/// let dir = tempfile::tempdir().unwrap();
/// let poses = hrapr_io::pose_file::parse_pose_file(
///     "a.png 0 0 0 1 0 0 0\nb.png 1 0 0 1 0 0 0\n", std::path::Path::new("p.txt")).unwrap();
/// let m = dir.path().join("f.npy");
/// write_npy_matrix(&m, &Matrix { rows: 2, cols: 3, data: vec![0.0; 6] }).unwrap();
/// assert_eq!(read_features(Some(&m), None, &poses, "p.txt".as_ref()).unwrap().rows, 2);
/// // One row short of the pose file: an error naming both files.
/// write_npy_matrix(&m, &Matrix { rows: 1, cols: 3, data: vec![0.0; 3] }).unwrap();
/// let e = read_features(Some(&m), None, &poses, "p.txt".as_ref()).unwrap_err().to_string();
/// assert!(e.contains("f.npy") && e.contains("p.txt"), "{e}");
/// ```
pub fn read_features(
    matrix: Option<&Path>,
    dir: Option<&Path>,
    poses: &PoseList,
    poses_path: &Path,
) -> Result<Matrix, FormatError> {
    match (matrix, dir) {
        (Some(m), None) => {
            let f = read_npy_matrix(m)?;
            if f.rows != poses.len() {
                return Err(FormatError::file(
                    m,
                    format!(
                        "{} rows, but {} has {} lines (row i must belong to line i)",
                        f.rows,
                        poses_path.display(),
                        poses.len()
                    ),
                ));
            }
            Ok(f)
        }
        (None, Some(d)) => {
            let pb = bar(poses.len() as u64, "features");
            let rows: Vec<Matrix> = poses
                .entries()
                .par_iter()
                .map(|e| {
                    let p = feature_path(d, &e.name);
                    let m = read_npy_matrix(&p)?;
                    pb.inc(1);
                    if m.rows != 1 {
                        return Err(FormatError::file(
                            &p,
                            format!(
                                "features of `{}`: expected shape [D] or [1, D], found [{}, {}]",
                                e.name, m.rows, m.cols
                            ),
                        ));
                    }
                    Ok(m)
                })
                .collect::<Result<_, FormatError>>()?;
            pb.finish_and_clear();
            let cols = rows.first().map_or(0, |m| m.cols);
            let mut data = Vec::with_capacity(rows.len() * cols);
            for (m, e) in rows.iter().zip(poses.iter()) {
                if m.cols != cols {
                    return Err(FormatError::file(
                        &feature_path(d, &e.name),
                        format!("dimension {} differs from the first file's {cols}", m.cols),
                    ));
                }
                data.extend_from_slice(&m.data);
            }
            Ok(Matrix {
                rows: rows.len(),
                cols,
                data,
            })
        }
        (Some(m), Some(_)) => Err(FormatError::file(
            m,
            "give either the matrix (--features) or the folder (--features-dir), not both",
        )),
        (None, None) => Err(FormatError::file(
            poses_path,
            "no embeddings: give --features FEATS.npy or --features-dir DIR",
        )),
    }
}
