//! The feature database: for every training image, its name, ground-truth pose and
//! L2-normalised embedding, in one safetensors file.
//!
//! File layout (format `hrapr-feature-db`, version 1):
//! - tensors `embeddings` `[N, D]` (F32 or F16, rows L2-normalised), `positions` `[N, 3]` F64
//!   (camera centres, metres), `rotations` `[N, 4]` F64 (camera-to-world `w x y z`);
//! - header metadata: `format`, `format_version`, `extractor`, `extractor_version`, `dim`,
//!   `dtype`, `scene`, `created_unix_s`, `names` (a JSON array), and `crc32` over the names and
//!   the three tensors' bytes, so a truncated or corrupted file is refused.

use crate::DbError;
use half::f16;
use hrapr_geometry::Pose;
use hrapr_io::npy::Matrix;
use hrapr_io::PoseList;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::Path;

/// The on-disk format name.
pub const FORMAT: &str = "hrapr-feature-db";
/// The on-disk format version this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// How embeddings are stored, on disk and in memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EmbeddingDtype {
    /// 32-bit floats.
    F32,
    /// 16-bit floats: half the memory; scores change by ~1e-4.
    F16,
}

impl std::fmt::Display for EmbeddingDtype {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            EmbeddingDtype::F32 => "f32",
            EmbeddingDtype::F16 => "f16",
        })
    }
}

impl std::str::FromStr for EmbeddingDtype {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(Self::F32),
            "f16" => Ok(Self::F16),
            o => Err(format!(
                "unknown embedding dtype `{o}` (expected f32 or f16)"
            )),
        }
    }
}

/// Descriptive metadata of a database.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DbMetadata {
    /// Name of the feature extractor that made the embeddings.
    pub extractor: String,
    /// Its version (a checkpoint hash, a tag).
    pub extractor_version: String,
    /// Scene name.
    pub scene: String,
    /// Creation time, seconds since the Unix epoch.
    pub created_unix_s: u64,
}

impl Default for DbMetadata {
    fn default() -> Self {
        Self {
            extractor: "unknown".into(),
            extractor_version: "unknown".into(),
            scene: "unknown".into(),
            created_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
        }
    }
}

/// Normalised embeddings in their storage type, `[N, D]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub enum Embeddings {
    /// f32 rows.
    F32(Vec<f32>),
    /// f16 rows.
    F16(Vec<f16>),
}

/// The database of training-image embeddings and poses.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureDb {
    meta: DbMetadata,
    dim: usize,
    names: Vec<String>,
    positions: Vec<[f64; 3]>,
    rotations: Vec<[f64; 4]>,
    embeddings: Embeddings,
}

impl FeatureDb {
    /// Builds a database from poses (row i of `features` belongs to entry i of `poses`).
    ///
    /// Rows are L2-normalised once here. Errors: count mismatch, a zero dimension, a
    /// non-finite value or a zero-norm row (naming the row and image).
    ///
    /// ```
    /// use hrapr_uncertainty::{FeatureDb, DbMetadata, EmbeddingDtype};
    /// use hrapr_io::{npy::Matrix, pose_file::parse_pose_file};
    /// let poses = parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 1 0 0 1 0 0 0\n", "train.txt".as_ref()).unwrap();
    /// let feats = Matrix { rows: 2, cols: 2, data: vec![3.0, 4.0, 0.0, 2.0] };
    /// let db = FeatureDb::from_poses(&poses, &feats, DbMetadata::default(), EmbeddingDtype::F32).unwrap();
    /// assert_eq!(db.len(), 2);
    /// assert_eq!(db.embedding_f32(0), vec![0.6, 0.8]);
    /// ```
    pub fn from_poses(
        poses: &PoseList,
        features: &Matrix,
        meta: DbMetadata,
        dtype: EmbeddingDtype,
    ) -> Result<Self, DbError> {
        if features.rows != poses.len() {
            return Err(DbError::Invalid(format!(
                "{} feature rows for {} poses: row i must belong to line i of the pose file",
                features.rows,
                poses.len()
            )));
        }
        if features.cols == 0 {
            return Err(DbError::Invalid("feature dimension is 0".into()));
        }
        let d = features.cols;
        let mut normalised = Vec::with_capacity(features.data.len());
        for (i, e) in poses.iter().enumerate() {
            let row = features.row(i);
            if let Some(k) = row.iter().position(|v| !v.is_finite()) {
                return Err(DbError::Invalid(format!(
                    "row {i} (`{}`) has a non-finite value at column {k}",
                    e.name
                )));
            }
            let norm = row
                .iter()
                .map(|&v| (v as f64) * (v as f64))
                .sum::<f64>()
                .sqrt();
            if norm < 1e-12 {
                return Err(DbError::Invalid(format!(
                    "row {i} (`{}`) has zero norm",
                    e.name
                )));
            }
            normalised.extend(row.iter().map(|&v| (v as f64 / norm) as f32));
        }
        let embeddings = match dtype {
            EmbeddingDtype::F32 => Embeddings::F32(normalised),
            EmbeddingDtype::F16 => {
                Embeddings::F16(normalised.iter().map(|&v| f16::from_f32(v)).collect())
            }
        };
        Ok(Self {
            meta,
            dim: d,
            names: poses.iter().map(|e| e.name.clone()).collect(),
            positions: poses.iter().map(|e| e.pose.centre.coords.into()).collect(),
            rotations: poses.iter().map(|e| e.pose.wxyz()).collect(),
            embeddings,
        })
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether the database is empty.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Embedding dimension D.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Storage type of the embeddings.
    pub fn dtype(&self) -> EmbeddingDtype {
        match self.embeddings {
            Embeddings::F32(_) => EmbeddingDtype::F32,
            Embeddings::F16(_) => EmbeddingDtype::F16,
        }
    }

    /// Metadata.
    pub fn metadata(&self) -> &DbMetadata {
        &self.meta
    }

    /// Image names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Camera centres.
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }

    /// Camera-to-world rotations as `w x y z`.
    pub fn rotations(&self) -> &[[f64; 4]] {
        &self.rotations
    }

    /// The stored embeddings.
    pub fn embeddings(&self) -> &Embeddings {
        &self.embeddings
    }

    /// Entry `i`'s pose.
    pub fn pose(&self, i: usize) -> Pose {
        // Stored rotations are unit quaternions written by this crate.
        Pose::from_centre_wxyz(self.positions[i], self.rotations[i]).expect("stored pose is valid")
    }

    /// Entry `i`'s normalised embedding as f32.
    pub fn embedding_f32(&self, i: usize) -> Vec<f32> {
        let r = i * self.dim..(i + 1) * self.dim;
        match &self.embeddings {
            Embeddings::F32(v) => v[r].to_vec(),
            Embeddings::F16(v) => v[r].iter().map(|x| x.to_f32()).collect(),
        }
    }

    /// Bytes the embeddings take in memory.
    pub fn embedding_bytes(&self) -> usize {
        match &self.embeddings {
            Embeddings::F32(v) => v.len() * 4,
            Embeddings::F16(v) => v.len() * 2,
        }
    }

    /// A copy with embeddings converted to `dtype`.
    pub fn with_dtype(&self, dtype: EmbeddingDtype) -> Self {
        let mut out = self.clone();
        out.embeddings = match (&self.embeddings, dtype) {
            (Embeddings::F32(v), EmbeddingDtype::F16) => {
                Embeddings::F16(v.iter().map(|&x| f16::from_f32(x)).collect())
            }
            (Embeddings::F16(v), EmbeddingDtype::F32) => {
                Embeddings::F32(v.iter().map(|x| x.to_f32()).collect())
            }
            (e, _) => e.clone(),
        };
        out
    }

    /// Writes the database atomically.
    pub fn save(&self, path: &Path) -> Result<(), DbError> {
        let names_json = serde_json::to_string(&self.names).expect("strings serialise");
        let emb_bytes: Vec<u8> = match &self.embeddings {
            Embeddings::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Embeddings::F16(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        };
        let pos_bytes: Vec<u8> = self
            .positions
            .iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let rot_bytes: Vec<u8> = self
            .rotations
            .iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let crc = checksum(&names_json, &emb_bytes, &pos_bytes, &rot_bytes);
        let n = self.len();
        let emb_dtype = match self.dtype() {
            EmbeddingDtype::F32 => Dtype::F32,
            EmbeddingDtype::F16 => Dtype::F16,
        };
        fn view<'a>(
            dtype: Dtype,
            shape: Vec<usize>,
            data: &'a [u8],
            path: &Path,
        ) -> Result<TensorView<'a>, DbError> {
            TensorView::new(dtype, shape, data).map_err(|e| DbError::Corrupt {
                path: path.to_path_buf(),
                message: e.to_string(),
            })
        }
        let tensors = vec![
            (
                "embeddings",
                view(emb_dtype, vec![n, self.dim], &emb_bytes, path)?,
            ),
            ("positions", view(Dtype::F64, vec![n, 3], &pos_bytes, path)?),
            ("rotations", view(Dtype::F64, vec![n, 4], &rot_bytes, path)?),
        ];
        let mut meta = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("format_version".into(), FORMAT_VERSION.to_string());
        meta.insert("extractor".into(), self.meta.extractor.clone());
        meta.insert(
            "extractor_version".into(),
            self.meta.extractor_version.clone(),
        );
        meta.insert("scene".into(), self.meta.scene.clone());
        meta.insert(
            "created_unix_s".into(),
            self.meta.created_unix_s.to_string(),
        );
        meta.insert("dim".into(), self.dim.to_string());
        meta.insert("dtype".into(), self.dtype().to_string());
        meta.insert("names".into(), names_json);
        meta.insert("crc32".into(), format!("{crc:08x}"));
        let bytes = safetensors::serialize(tensors, Some(meta)).map_err(|e| DbError::Corrupt {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        hrapr_io::atomic::write_atomically(path, |w| w.write_all(&bytes))?;
        Ok(())
    }

    /// Reads a database, verifying its format, version, shapes and checksum.
    pub fn load(path: &Path) -> Result<Self, DbError> {
        let bytes = std::fs::read(path).map_err(|e| DbError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Parses a database from the bytes of a file; `path` is used in error messages.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, DbError> {
        let corrupt = |m: String| DbError::Corrupt {
            path: path.to_path_buf(),
            message: m,
        };
        let st = SafeTensors::deserialize(bytes).map_err(|e| {
            corrupt(format!(
                "not a readable safetensors file (truncated?): {e:?}"
            ))
        })?;
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| corrupt(format!("{e:?}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| corrupt(format!("header lacks `{k}`")))
        };
        if get("format")? != FORMAT {
            return Err(corrupt(format!(
                "not an hrapr feature database (format `{}`)",
                get("format")?
            )));
        }
        let version: u32 = get("format_version")?
            .parse()
            .map_err(|_| corrupt("bad format_version".into()))?;
        if version != FORMAT_VERSION {
            return Err(corrupt(format!(
                "format version {version}, this build reads version {FORMAT_VERSION}"
            )));
        }
        let names_json = get("names")?;
        let names: Vec<String> =
            serde_json::from_str(&names_json).map_err(|e| corrupt(format!("names: {e}")))?;
        let tensor = |k: &str| {
            st.tensor(k)
                .map_err(|e| corrupt(format!("tensor `{k}`: {e:?}")))
        };
        let (emb, pos, rot) = (
            tensor("embeddings")?,
            tensor("positions")?,
            tensor("rotations")?,
        );
        let crc = checksum(&names_json, emb.data(), pos.data(), rot.data());
        if format!("{crc:08x}") != get("crc32")? {
            return Err(corrupt(format!(
                "checksum mismatch (stored {}, computed {crc:08x}): the file is corrupted",
                get("crc32")?
            )));
        }
        let n = names.len();
        let dim: usize = get("dim")?.parse().map_err(|_| corrupt("bad dim".into()))?;
        if emb.shape() != [n, dim] || pos.shape() != [n, 3] || rot.shape() != [n, 4] {
            return Err(corrupt(format!(
                "shapes embeddings {:?}, positions {:?}, rotations {:?} do not fit {n} names of dim {dim}",
                emb.shape(),
                pos.shape(),
                rot.shape()
            )));
        }
        if pos.dtype() != Dtype::F64 || rot.dtype() != Dtype::F64 {
            return Err(corrupt("positions and rotations must be F64".into()));
        }
        let f64s = |d: &[u8]| -> Vec<f64> {
            d.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        };
        let p = f64s(pos.data());
        let r = f64s(rot.data());
        let embeddings = match emb.dtype() {
            Dtype::F32 => Embeddings::F32(
                emb.data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect(),
            ),
            Dtype::F16 => Embeddings::F16(
                emb.data()
                    .chunks_exact(2)
                    .map(|c| f16::from_le_bytes(c.try_into().expect("2 bytes")))
                    .collect(),
            ),
            d => {
                return Err(corrupt(format!(
                    "embeddings have dtype {d:?}, expected F32 or F16"
                )))
            }
        };
        let meta = DbMetadata {
            extractor: get("extractor")?,
            extractor_version: get("extractor_version")?,
            scene: get("scene")?,
            created_unix_s: get("created_unix_s")?
                .parse()
                .map_err(|_| corrupt("bad created_unix_s".into()))?,
        };
        Ok(Self {
            meta,
            dim,
            names,
            positions: p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            rotations: r
                .chunks_exact(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect(),
            embeddings,
        })
    }
}

fn checksum(names: &str, emb: &[u8], pos: &[u8], rot: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(names.as_bytes());
    h.update(emb);
    h.update(pos);
    h.update(rot);
    h.finalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_io::pose_file::parse_pose_file;

    fn small() -> FeatureDb {
        let poses = parse_pose_file(
            "a.png 0 0 0 1 0 0 0\nb.png 1 0 0 0.7071 0 0.7071 0\nc.png 0 2 0 1 0 0 0\n",
            Path::new("train.txt"),
        )
        .unwrap();
        let feats = Matrix {
            rows: 3,
            cols: 4,
            data: (0..12).map(|v| v as f32 + 0.5).collect(),
        };
        FeatureDb::from_poses(
            &poses,
            &feats,
            DbMetadata {
                scene: "test".into(),
                ..Default::default()
            },
            EmbeddingDtype::F32,
        )
        .unwrap()
    }

    #[test]
    fn save_load_round_trip_both_dtypes() {
        let dir = tempfile::tempdir().unwrap();
        for dtype in [EmbeddingDtype::F32, EmbeddingDtype::F16] {
            let db = small().with_dtype(dtype);
            let p = dir.path().join(format!("db_{dtype}.safetensors"));
            db.save(&p).unwrap();
            let back = FeatureDb::load(&p).unwrap();
            assert_eq!(back, db);
            assert_eq!(back.dtype(), dtype);
        }
        let f32_db = small();
        assert_eq!(
            f32_db.with_dtype(EmbeddingDtype::F16).embedding_bytes() * 2,
            f32_db.embedding_bytes()
        );
    }

    #[test]
    fn truncated_and_corrupted_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("db.safetensors");
        small().save(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let e = FeatureDb::from_bytes(&bytes[..bytes.len() - 10], &p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated"), "{e}");
        let mut flipped = bytes.clone();
        let last = flipped.len() - 3;
        flipped[last] ^= 0x40;
        let e = FeatureDb::from_bytes(&flipped, &p).unwrap_err().to_string();
        assert!(e.contains("checksum mismatch"), "{e}");
        assert!(e.contains("db.safetensors"), "{e}");
    }

    #[test]
    fn invalid_rows_are_named() {
        let poses =
            parse_pose_file("a.png 0 0 0 1 0 0 0\nb.png 1 0 0 1 0 0 0\n", Path::new("t")).unwrap();
        let m = |data: Vec<f32>| Matrix {
            rows: 2,
            cols: 2,
            data,
        };
        let e = |m: Matrix| {
            FeatureDb::from_poses(&poses, &m, DbMetadata::default(), EmbeddingDtype::F32)
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            e(m(vec![1.0, 0.0, 0.0, 0.0])),
            "invalid database input: row 1 (`b.png`) has zero norm"
        );
        assert_eq!(
            e(m(vec![1.0, f32::NAN, 0.0, 1.0])),
            "invalid database input: row 0 (`a.png`) has a non-finite value at column 1"
        );
        assert_eq!(
            e(Matrix { rows: 1, cols: 2, data: vec![1.0, 0.0] }),
            "invalid database input: 1 feature rows for 2 poses: row i must belong to line i of the pose file"
        );
    }
}
