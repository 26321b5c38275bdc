//! Resumable training loops: a checkpoint folder (the module, the optimiser's state and the
//! history so far) written whole after an epoch, and read back only by a run with the same key
//! (its settings and a digest of its data), so that a killed run resumes where it stopped and
//! never from another run's weights.

use crate::model::{load_checkpoint_module, save_checkpoint_module};
use crate::LearnError;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

const MODULE: &str = "module.bpk";
const OPTIMISER: &str = "optim";
const STATE: &str = "state.json";

/// Where a loop keeps its checkpoint and the key a checkpoint must carry to be resumed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Resume {
    dir: PathBuf,
    key: String,
}

#[derive(Serialize, Deserialize)]
struct State<H> {
    key: String,
    history: Vec<H>,
}

/// Digests what a run is computed from into a key: its settings and its data, each
/// serialised.
#[derive(Default)]
pub struct KeyDigest(Sha256);

impl KeyDigest {
    /// Adds a value (settings, poses, names…) in its JSON form.
    pub fn add<T: Serialize + ?Sized>(&mut self, value: &T) -> &mut Self {
        let text = serde_json::to_vec(value).expect("a serialisable value");
        self.0.update((text.len() as u64).to_le_bytes());
        self.0.update(text);
        self
    }

    /// Adds raw numbers (cached activations).
    pub fn add_f32s(&mut self, values: &[f32]) -> &mut Self {
        self.begin_f32s(values.len()).add_f32_values(values)
    }

    /// Starts `len` raw numbers that follow in pieces ([`KeyDigest::add_f32_values`]): the
    /// same key as [`KeyDigest::add_f32s`] of them all at once.
    pub fn begin_f32s(&mut self, len: usize) -> &mut Self {
        self.0.update((len as u64).to_le_bytes());
        self
    }

    /// A piece of the numbers [`KeyDigest::begin_f32s`] announced.
    pub fn add_f32_values(&mut self, values: &[f32]) -> &mut Self {
        for v in values {
            self.0.update(v.to_le_bytes());
        }
        self
    }

    /// The key, hexadecimal.
    pub fn finish(&mut self) -> String {
        let digest = std::mem::take(&mut self.0).finalize();
        digest.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Poses as numbers for a key: centre and quaternion `w x y z`.
pub fn pose_values(poses: &[hrapr_geometry::Pose]) -> Vec<[f64; 7]> {
    poses
        .iter()
        .map(|p| {
            let q = p.rotation.quaternion();
            let c = p.centre;
            [c.x, c.y, c.z, q.w, q.i, q.j, q.k]
        })
        .collect()
}

impl Resume {
    /// A checkpoint in `dir` for the run with `key`.
    pub fn new(dir: impl Into<PathBuf>, key: String) -> Self {
        Self {
            dir: dir.into(),
            key,
        }
    }

    /// The history of this run's checkpoint with its module and optimiser state loaded into
    /// `module` and `optim`; an empty history (and both unchanged) when there is none or it is
    /// another run's.
    pub(crate) fn load<M: Module, H: DeserializeOwned>(
        &self,
        mut module: M,
        optim: ModuleOptimizer,
    ) -> Result<(M, ModuleOptimizer, Vec<H>), LearnError> {
        let Some(state) = std::fs::read_to_string(self.dir.join(STATE))
            .ok()
            .and_then(|t| parsed::<State<H>>(&self.dir.join(STATE), &t))
            .filter(|s| s.key == self.key)
        else {
            return Ok((module, optim, Vec::new()));
        };
        load_checkpoint_module(&mut module, &self.dir.join(MODULE))?;
        let optim = optim
            .load(self.dir.join(OPTIMISER))
            .map_err(|e| LearnError::file(&self.dir, format!("optimizer state: {e:?}")))?;
        tracing::info!(
            "{}: resuming after epoch {}",
            self.dir.display(),
            state.history.len()
        );
        Ok((module, optim, state.history))
    }

    /// Writes the checkpoint after an epoch: the folder is replaced whole, so that a kill
    /// midway leaves the previous checkpoint (or none), never a mixture.
    pub(crate) fn save<M: Module, H: Serialize>(
        &self,
        module: &M,
        optim: &ModuleOptimizer,
        history: &[H],
    ) -> Result<(), LearnError> {
        let state = State {
            key: self.key.clone(),
            history: history.iter().collect::<Vec<_>>(),
        };
        let as_format = |path: &Path, e: String| hrapr_io::FormatError::file(path, e);
        hrapr_io::atomic::write_dir_atomically(&self.dir, |tmp| {
            save_checkpoint_module(module, &tmp.join(MODULE))
                .map_err(|e| as_format(tmp, e.to_string()))?;
            optim
                .save(tmp.join(OPTIMISER))
                .map_err(|e| as_format(tmp, format!("optimizer state: {e:?}")))?;
            let text = serde_json::to_string(&state).map_err(|e| as_format(tmp, e.to_string()))?;
            hrapr_io::atomic::write_bytes_atomically(&tmp.join(STATE), text)
        })?;
        Ok(())
    }

    /// Removes the checkpoint once the run's outputs are written.
    pub(crate) fn clear(&self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A checkpoint's state parsed, or `None` with a warning (the run then starts over).
pub(crate) fn parsed<T: DeserializeOwned>(path: &Path, text: &str) -> Option<T> {
    match serde_json::from_str(text) {
        Ok(state) => Some(state),
        Err(e) => {
            tracing::warn!(
                "{}: unreadable checkpoint state ({e}); starting over",
                path.display()
            );
            None
        }
    }
}

/// Serde of an epoch's `f64` figure that is NaN when there is none (no validation frames, no
/// matching in a pose epoch): JSON has no NaN, serde_json writes it as `null` and reads `null`
/// back only into an `Option`, so without this a checkpoint holding one never resumed.
pub mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    /// NaN as `null`, any other value as itself.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_nan() {
            s.serialize_none()
        } else {
            s.serialize_some(v)
        }
    }

    /// `null` as NaN.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

#[cfg(test)]
mod nan_tests {
    #[test]
    fn epochs_with_nan_figures_read_back() {
        let e = crate::dfnet::train::DfEpoch {
            epoch: 1,
            matching: false,
            pose_loss: 0.25,
            feature_loss: f64::NAN,
            val_median_t_m: f64::NAN,
            val_median_r_deg: 1.5,
        };
        let text = serde_json::to_string(&e).unwrap();
        assert!(text.contains("\"feature_loss\":null"), "{text}");
        let back: crate::dfnet::train::DfEpoch = serde_json::from_str(&text).unwrap();
        assert!(back.feature_loss.is_nan() && back.val_median_t_m.is_nan());
        assert_eq!((back.pose_loss, back.val_median_r_deg), (0.25, 1.5));
        let path = std::path::Path::new("state.json");
        assert!(super::parsed::<crate::dfnet::train::DfEpoch>(path, "{").is_none());
    }
}
