//! Reading query/database embeddings: one `[N, D]` matrix, or one `.npy` per image.

use crate::util::progress;
use anyhow::{bail, Context, Result};
use hrapr_io::npy::{read_npy_matrix, Matrix};
use hrapr_io::PoseList;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// `DIR/<image name with its extension replaced by .npy>`, the authors' layout.
pub fn feature_path(dir: &Path, image_name: &str) -> PathBuf {
    dir.join(image_name).with_extension("npy")
}

/// Embeddings aligned with `poses`: from a matrix (row i ↔ line i) or a folder.
pub fn read_features(
    matrix: Option<&Path>,
    dir: Option<&Path>,
    poses: &PoseList,
    poses_path: &Path,
) -> Result<Matrix> {
    match (matrix, dir) {
        (Some(m), None) => {
            let f = read_npy_matrix(m)?;
            if f.rows != poses.len() {
                bail!(
                    "{}: {} rows, but {} has {} lines (row i must belong to line i)",
                    m.display(),
                    f.rows,
                    poses_path.display(),
                    poses.len()
                );
            }
            Ok(f)
        }
        (None, Some(d)) => {
            let pb = progress(poses.len() as u64, "features");
            let rows: Vec<Matrix> = poses
                .entries()
                .par_iter()
                .map(|e| {
                    let p = feature_path(d, &e.name);
                    let m =
                        read_npy_matrix(&p).with_context(|| format!("features of `{}`", e.name))?;
                    pb.inc(1);
                    if m.rows != 1 {
                        bail!(
                            "{}: expected shape [D] or [1, D], found [{}, {}]",
                            p.display(),
                            m.rows,
                            m.cols
                        );
                    }
                    Ok(m)
                })
                .collect::<Result<_>>()?;
            pb.finish_and_clear();
            let cols = rows.first().map_or(0, |m| m.cols);
            let mut data = Vec::with_capacity(rows.len() * cols);
            for (m, e) in rows.iter().zip(poses.iter()) {
                if m.cols != cols {
                    bail!(
                        "{}: dimension {} differs from the first file's {cols}",
                        feature_path(d, &e.name).display(),
                        m.cols
                    );
                }
                data.extend_from_slice(&m.data);
            }
            Ok(Matrix {
                rows: rows.len(),
                cols,
                data,
            })
        }
        (Some(_), Some(_)) => bail!("give either --features or --features-dir, not both"),
        (None, None) => bail!("give --features FEATS.npy or --features-dir DIR"),
    }
}
