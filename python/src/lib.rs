//! The `hrapr` Python module: the uncertainty module's database and score S, the evaluation of
//! `hrapr eval --json` and every pose format of `hrapr convert`, numpy in and numpy out.
//!
//! Conventions are hrapr's: positions are camera centres in world coordinates, quaternions are
//! `w x y z` of the camera-to-world rotation. Errors from files carry hrapr's message (file,
//! line, field) as `hrapr.HraprError` (`FileNotFoundError` for a missing file); a bad argument
//! (shape, dtype, length) is a `ValueError` naming it.

use hrapr_eval::scene::{Hierarchical, SceneInputs, Source};
use hrapr_geometry::Pose;
use hrapr_io::format::{
    read_poses as read_any, write_poses as write_any, PoseFormat, WriteOptions,
};
use hrapr_io::kapture::SensorCamera;
use hrapr_io::{FormatError, PoseList, SimilarityList};
use hrapr_uncertainty::{DbMetadata, EmbeddingDtype, ScoreConfig, SimilarityScorer};
use numpy::{PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyFileNotFoundError, PyValueError};
use pyo3::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;

create_exception!(
    _hrapr,
    HraprError,
    PyException,
    "An error of hrapr's reading a file or computing a result; the message names the file, line and field."
);

/// The retrieval radius the database is indexed for until `score` asks for another.
const DEFAULT_DTH_M: f64 = 0.2;

fn format_error(e: FormatError) -> PyErr {
    match &e {
        FormatError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        _ => HraprError::new_err(e.to_string()),
    }
}

fn hrapr_error(e: impl std::fmt::Display) -> PyErr {
    HraprError::new_err(e.to_string())
}

fn value_error(arg: &str, message: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{arg}: {message}"))
}

/// A 2-D float array as row-major f64 values, checking its column count.
fn rows_f64(arg: &str, obj: &Bound<'_, PyAny>, cols: usize) -> PyResult<(usize, Vec<f64>)> {
    let check = |shape: &[usize]| -> PyResult<usize> {
        if shape.len() != 2 || shape[1] != cols {
            return Err(value_error(
                arg,
                format!("expected shape [N, {cols}], got {shape:?}"),
            ));
        }
        Ok(shape[0])
    };
    if let Ok(a) = obj.extract::<PyReadonlyArray2<'_, f64>>() {
        let n = check(a.shape())?;
        return Ok((n, a.as_array().iter().copied().collect()));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray2<'_, f32>>() {
        let n = check(a.shape())?;
        return Ok((n, a.as_array().iter().map(|&v| v as f64).collect()));
    }
    Err(dtype_error(
        arg,
        obj,
        "a 2-D float32 or float64 numpy array",
    ))
}

fn dtype_error(arg: &str, obj: &Bound<'_, PyAny>, want: &str) -> PyErr {
    let got = obj
        .getattr("dtype")
        .and_then(|d| d.str().map(|s| s.to_string()))
        .map(|d| format!("an array of dtype {d}"))
        .or_else(|_| obj.get_type().name().map(|n| n.to_string()))
        .unwrap_or_else(|_| "something else".into());
    value_error(arg, format!("expected {want}, got {got}"))
}

/// Poses from names, positions `[N, 3]` and quaternions `[N, 4]` (w x y z, camera-to-world).
fn pose_list(
    arg: &str,
    names: Vec<String>,
    positions: &Bound<'_, PyAny>,
    quaternions: &Bound<'_, PyAny>,
) -> PyResult<PoseList> {
    let (n, p) = rows_f64(&format!("{arg} positions"), positions, 3)?;
    let (m, q) = rows_f64(&format!("{arg} quaternions"), quaternions, 4)?;
    if n != names.len() || m != names.len() {
        return Err(value_error(
            arg,
            format!("{} names, {n} positions and {m} quaternions", names.len()),
        ));
    }
    let mut list = PoseList::new();
    for (i, name) in names.into_iter().enumerate() {
        let c = [p[3 * i], p[3 * i + 1], p[3 * i + 2]];
        let w = [q[4 * i], q[4 * i + 1], q[4 * i + 2], q[4 * i + 3]];
        let pose = Pose::from_centre_wxyz(c, w)
            .map_err(|e| value_error(arg, format!("row {i} (`{name}`): {e}")))?;
        if let Err(first) = list.push(name.clone(), pose) {
            return Err(value_error(
                arg,
                format!("duplicate name `{name}` (rows {first} and {i})"),
            ));
        }
    }
    Ok(list)
}

/// `(names, positions [N, 3], quaternions [N, 4])`, as Python gets a pose set.
type PoseArrays<'py> = (
    Vec<String>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
);

fn pose_arrays<'py>(py: Python<'py>, poses: &PoseList) -> PoseArrays<'py> {
    let names = poses.iter().map(|e| e.name.clone()).collect();
    let centres: Vec<Vec<f64>> = poses
        .iter()
        .map(|e| e.pose.centre.coords.iter().copied().collect())
        .collect();
    let quats: Vec<Vec<f64>> = poses.iter().map(|e| e.pose.wxyz().to_vec()).collect();
    let p =
        PyArray2::from_vec2(py, &centres).unwrap_or_else(|_| PyArray2::zeros(py, [0, 3], false));
    let q = PyArray2::from_vec2(py, &quats).unwrap_or_else(|_| PyArray2::zeros(py, [0, 4], false));
    (names, p, q)
}

/// A pose set given as a path or as `(names, positions, quaternions)`.
fn pose_source(arg: &str, obj: &Bound<'_, PyAny>) -> PyResult<Source<PoseList>> {
    if let Ok(path) = obj.extract::<PathBuf>() {
        let data = hrapr_io::pose_file::read_pose_file(&path).map_err(format_error)?;
        return Ok(Source { path, data });
    }
    let (names, p, q): (Vec<String>, Bound<'_, PyAny>, Bound<'_, PyAny>) =
        obj.extract().map_err(|_| {
            value_error(
                arg,
                "expected a path or a (names, positions, quaternions) tuple",
            )
        })?;
    Ok(Source {
        path: PathBuf::from(format!("<{arg}>")),
        data: pose_list(arg, names, &p, &q)?,
    })
}

fn similarity_list(
    arg: &str,
    names: Vec<String>,
    scores: &Bound<'_, PyAny>,
) -> PyResult<SimilarityList> {
    let values: Vec<f64> = if let Ok(a) = scores.extract::<numpy::PyReadonlyArray1<'_, f32>>() {
        a.as_array().iter().map(|&v| v as f64).collect()
    } else if let Ok(a) = scores.extract::<numpy::PyReadonlyArray1<'_, f64>>() {
        a.as_array().to_vec()
    } else {
        return Err(dtype_error(
            arg,
            scores,
            "a 1-D float32 or float64 numpy array",
        ));
    };
    if values.len() != names.len() {
        return Err(value_error(
            arg,
            format!("{} names and {} scores", names.len(), values.len()),
        ));
    }
    let mut list = SimilarityList::new();
    for (i, (name, v)) in names.into_iter().zip(values).enumerate() {
        if !v.is_finite() {
            return Err(value_error(
                arg,
                format!("score of row {i} (`{name}`) is not finite"),
            ));
        }
        if list.push(name.clone(), v).is_err() {
            return Err(value_error(arg, format!("duplicate name `{name}`")));
        }
    }
    Ok(list)
}

fn similarity_source(obj: &Bound<'_, PyAny>) -> PyResult<Source<SimilarityList>> {
    if let Ok(path) = obj.extract::<PathBuf>() {
        let data = hrapr_io::similarity::read_similarity_file(&path).map_err(format_error)?;
        return Ok(Source { path, data });
    }
    let (names, scores): (Vec<String>, Bound<'_, PyAny>) = obj
        .extract()
        .map_err(|_| value_error("similarity", "expected a path or a (names, scores) tuple"))?;
    Ok(Source {
        path: PathBuf::from("<similarity>"),
        data: similarity_list("similarity", names, &scores)?,
    })
}

fn pose_format(format: &str) -> PyResult<PoseFormat> {
    format.parse().map_err(|e: String| value_error("format", e))
}

/// The database of training-image poses and embeddings that S retrieves from.
#[pyclass(frozen, module = "hrapr")]
struct FeatureDb {
    scorer: Mutex<Option<SimilarityScorer>>,
}

impl FeatureDb {
    fn new(db: hrapr_uncertainty::FeatureDb) -> Self {
        Self {
            scorer: Mutex::new(Some(SimilarityScorer::new(
                db,
                ScoreConfig::with_dth(DEFAULT_DTH_M),
            ))),
        }
    }

    fn with<T>(&self, f: impl FnOnce(&mut SimilarityScorer) -> T) -> T {
        let mut guard = self.scorer.lock().unwrap_or_else(|p| p.into_inner());
        f(guard.as_mut().expect("the scorer is always put back"))
    }
}

#[pymethods]
impl FeatureDb {
    /// Builds a database: row i of each array is training image i.
    #[staticmethod]
    #[pyo3(signature = (positions, quaternions, embeddings, names=None, dtype="f32", scene="unknown", extractor="unknown"))]
    fn build(
        positions: &Bound<'_, PyAny>,
        quaternions: &Bound<'_, PyAny>,
        embeddings: &Bound<'_, PyAny>,
        names: Option<Vec<String>>,
        dtype: &str,
        scene: &str,
        extractor: &str,
    ) -> PyResult<Self> {
        let dtype: EmbeddingDtype = dtype.parse().map_err(|e| value_error("dtype", e))?;
        let (rows, cols, data) = embedding_rows("embeddings", embeddings)?;
        let names = match names {
            Some(n) => n,
            None => (0..rows).map(|i| format!("{i}")).collect(),
        };
        if names.len() != rows {
            return Err(value_error(
                "embeddings",
                format!("{rows} rows for {} poses", names.len()),
            ));
        }
        let poses = pose_list("poses", names, positions, quaternions)?;
        let matrix = hrapr_io::npy::Matrix {
            rows,
            cols,
            data: data.values().to_vec(),
        };
        let meta = DbMetadata {
            scene: scene.into(),
            extractor: extractor.into(),
            ..DbMetadata::default()
        };
        let db = hrapr_uncertainty::FeatureDb::from_poses(&poses, &matrix, meta, dtype)
            .map_err(|e| value_error("embeddings", e))?;
        Ok(Self::new(db))
    }

    /// Loads a database written by `hrapr db build` or `save`.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let db = hrapr_uncertainty::FeatureDb::load(&path).map_err(|e| match &e {
            hrapr_uncertainty::DbError::Io { source, .. }
                if source.kind() == std::io::ErrorKind::NotFound =>
            {
                PyFileNotFoundError::new_err(e.to_string())
            }
            _ => hrapr_error(e),
        })?;
        Ok(Self::new(db))
    }

    /// Writes the database (the format of `hrapr db build`).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        self.with(|s| s.db().save(&path)).map_err(hrapr_error)
    }

    fn __len__(&self) -> usize {
        self.with(|s| s.db().len())
    }

    /// The embedding dimension D.
    #[getter]
    fn dim(&self) -> usize {
        self.with(|s| s.db().dim())
    }

    /// The storage type of the embeddings, "f32" or "f16".
    #[getter]
    fn dtype(&self) -> String {
        self.with(|s| s.db().dtype().to_string())
    }

    /// The training images' names.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.with(|s| s.db().names().to_vec())
    }

    /// The training positions `[N, 3]`.
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let rows: Vec<Vec<f64>> =
            self.with(|s| s.db().positions().iter().map(|p| p.to_vec()).collect());
        PyArray2::from_vec2(py, &rows).unwrap_or_else(|_| PyArray2::zeros(py, [0, 3], false))
    }

    /// The training rotations `[N, 4]` (w, x, y, z; camera-to-world).
    #[getter]
    fn rotations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let rows: Vec<Vec<f64>> =
            self.with(|s| s.db().rotations().iter().map(|r| r.to_vec()).collect());
        PyArray2::from_vec2(py, &rows).unwrap_or_else(|_| PyArray2::zeros(py, [0, 4], false))
    }

    /// The retrieval fallback's retrieval: for each query embedding, the index of the entry
    /// most similar to it over the whole database (no radius) and that cosine similarity
    /// (int64 `[M]`, float32 `[M]`). `positions[i]` and `rotations[i]` are where a query with
    /// S < γ starts refinement (`hrapr score --fallback`).
    fn most_similar<'py>(
        &self,
        py: Python<'py>,
        embeddings: &Bound<'py, PyAny>,
    ) -> PyResult<Retrieved<'py>> {
        let (_, cols, queries) = embedding_rows("embeddings", embeddings)?;
        let dim = self.dim();
        if cols != dim {
            return Err(value_error(
                "embeddings",
                format!("{cols} columns, the database has dimension {dim}"),
            ));
        }
        let queries: &[f32] = queries.values();
        let best = py.detach(|| self.with(|s| s.most_similar_batch(queries)));
        let best = best.map_err(|e| value_error("embeddings", e))?;
        Ok((
            PyArray1::from_iter(
                py,
                best.iter().map(|s| s.best_match.map_or(-1, |i| i as i64)),
            ),
            PyArray1::from_iter(py, best.iter().map(|s| s.value)),
        ))
    }

    fn __repr__(&self) -> String {
        self.with(|s| {
            let db = s.db();
            format!(
                "FeatureDb({} entries, dim {}, {}, scene `{}`)",
                db.len(),
                db.dim(),
                db.dtype(),
                db.metadata().scene
            )
        })
    }

    /// S for each query: the largest cosine similarity of its embedding with the entries within
    /// `dth` metres of its predicted position, 0 where none is (float32 `[M]`).
    #[pyo3(signature = (positions, embeddings, dth=DEFAULT_DTH_M))]
    fn score<'py>(
        &self,
        py: Python<'py>,
        positions: &Bound<'py, PyAny>,
        embeddings: &Bound<'py, PyAny>,
        dth: f64,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        if !(dth.is_finite() && dth > 0.0) {
            return Err(value_error(
                "dth",
                format!("must be a positive number of metres, got {dth}"),
            ));
        }
        let (m, p) = rows_f64("positions", positions, 3)?;
        let (rows, cols, queries) = embedding_rows("embeddings", embeddings)?;
        if rows != m {
            return Err(value_error(
                "embeddings",
                format!("{rows} rows for {m} positions"),
            ));
        }
        let dim = self.dim();
        if cols != dim {
            return Err(value_error(
                "embeddings",
                format!("{cols} columns, the database has dimension {dim}"),
            ));
        }
        let predicted: Vec<Pose> = p
            .chunks_exact(3)
            .map(|c| Pose::new(nalgebra_point(c), Default::default()))
            .collect();
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(value_error(
                "positions",
                format!("row {} is not finite", i / 3),
            ));
        }
        let queries: &[f32] = queries.values();
        let scores = py.detach(|| {
            let mut guard = self.scorer.lock().unwrap_or_else(|p| p.into_inner());
            let mut scorer = guard.take().expect("the scorer is always put back");
            if scorer.config().dth_m != dth {
                // Index the same database for this radius (no copy of the embeddings).
                scorer = SimilarityScorer::new(scorer.into_db(), ScoreConfig::with_dth(dth));
            }
            let scores = scorer.score_batch(queries, &predicted);
            *guard = Some(scorer);
            scores
        });
        let scores = scores.map_err(|e| value_error("embeddings", e))?;
        Ok(PyArray1::from_iter(py, scores.iter().map(|s| s.value)))
    }
}

/// `FeatureDb.most_similar`'s indices and similarities.
type Retrieved<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<f32>>);

fn nalgebra_point(c: &[f64]) -> nalgebra::Point3<f64> {
    nalgebra::Point3::new(c[0], c[1], c[2])
}

/// Embeddings `[N, D]` as f32: borrowed from a C-contiguous float32 array (no copy), copied
/// from any other float array.
enum Rows<'py> {
    Borrowed(PyReadonlyArray2<'py, f32>),
    Owned(Vec<f32>),
}

impl Rows<'_> {
    fn values(&self) -> &[f32] {
        match self {
            Rows::Borrowed(a) => a.as_slice().expect("checked C-contiguous"),
            Rows::Owned(v) => v,
        }
    }
}

fn embedding_rows<'py>(arg: &str, obj: &Bound<'py, PyAny>) -> PyResult<(usize, usize, Rows<'py>)> {
    let shape_of = |shape: &[usize]| -> PyResult<(usize, usize)> {
        match shape {
            [n, d] if *d > 0 => Ok((*n, *d)),
            _ => Err(value_error(
                arg,
                format!("expected shape [N, D], got {shape:?}"),
            )),
        }
    };
    if let Ok(a) = obj.extract::<PyReadonlyArray2<'py, f32>>() {
        let (n, d) = shape_of(a.shape())?;
        if a.is_c_contiguous() {
            return Ok((n, d, Rows::Borrowed(a)));
        }
        return Ok((n, d, Rows::Owned(a.as_array().iter().copied().collect())));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray2<'py, f64>>() {
        let (n, d) = shape_of(a.shape())?;
        return Ok((
            n,
            d,
            Rows::Owned(a.as_array().iter().map(|&v| v as f32).collect()),
        ));
    }
    Err(dtype_error(
        arg,
        obj,
        "a 2-D float32 or float64 numpy array",
    ))
}

/// The evaluation of `hrapr eval --json`, as a dict with exactly its keys.
// The arguments are the keyword arguments of the Python signature.
#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(signature = (gt, predictions, similarity=None, gamma=None, refined=None, hs_steps=None, ls_steps=None))]
fn evaluate<'py>(
    py: Python<'py>,
    gt: &Bound<'py, PyAny>,
    predictions: &Bound<'py, PyAny>,
    similarity: Option<&Bound<'py, PyAny>>,
    gamma: Option<f64>,
    refined: Option<BTreeMap<u32, Bound<'py, PyAny>>>,
    hs_steps: Option<u32>,
    ls_steps: Option<u32>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut refined_sources = BTreeMap::new();
    for (n, obj) in refined.unwrap_or_default() {
        refined_sources.insert(n, pose_source(&format!("refined[{n}]"), &obj)?);
    }
    let inputs = SceneInputs {
        gt: pose_source("gt", gt)?,
        predictions: pose_source("predictions", predictions)?,
        similarity: similarity.map(similarity_source).transpose()?,
        refined: refined_sources,
    };
    let schedule = Hierarchical {
        gamma: gamma.unwrap_or(Hierarchical::INDOOR.gamma),
        hs_steps: hs_steps.unwrap_or(Hierarchical::INDOOR.hs_steps),
        ls_steps: ls_steps.unwrap_or(Hierarchical::INDOOR.ls_steps),
    };
    let json = py.detach(|| -> Result<String, String> {
        let scene = inputs.align().map_err(|e| e.to_string())?;
        let has_sim = scene.scores.is_some();
        let report = scene
            .evaluate(has_sim.then_some(schedule))
            .map_err(|e| e.to_string())?;
        serde_json::to_string(&report).map_err(|e| e.to_string())
    });
    let json = json.map_err(HraprError::new_err)?;
    py.import("json")?.call_method1("loads", (json,))
}

/// Reads poses in any format of `hrapr convert`: `(names, positions [N, 3], quaternions [N, 4])`.
#[pyfunction]
#[pyo3(signature = (path, format="hrapr"))]
fn read_poses<'py>(py: Python<'py>, path: PathBuf, format: &str) -> PyResult<PoseArrays<'py>> {
    let format = pose_format(format)?;
    let (poses, _) = read_any(format, &path).map_err(format_error)?;
    Ok(pose_arrays(py, &poses))
}

/// The confidence column of a format that has one (map-free: S; ACE: inliers): `(names, values)`.
#[pyfunction]
#[pyo3(signature = (path, format))]
fn read_confidence<'py>(
    py: Python<'py>,
    path: PathBuf,
    format: &str,
) -> PyResult<(Vec<String>, Bound<'py, PyArray1<f64>>)> {
    let f = pose_format(format)?;
    if !f.has_confidence() {
        return Err(value_error(
            "format",
            format!("`{format}` has no confidence column"),
        ));
    }
    let (_, c) = read_any(f, &path).map_err(format_error)?;
    let c = c.expect("formats with a confidence return it");
    let names = c.entries().iter().map(|(n, _)| n.clone()).collect();
    Ok((
        names,
        PyArray1::from_iter(py, c.entries().iter().map(|(_, v)| *v)),
    ))
}

/// Writes poses in any output format of `hrapr convert`; `confidence [N]` (S, row i for pose i)
/// and `scene` belong to the map-free format, `image_size (w, h)` and `intrinsics (fx, fy, cx,
/// cy)` (every image's camera; the size alone is `UNKNOWN_CAMERA`) to kapture's.
#[pyfunction]
#[pyo3(signature = (path, names, positions, quaternions, format="hrapr", confidence=None, scene=None, image_size=None, intrinsics=None))]
#[allow(clippy::too_many_arguments)]
fn write_poses(
    path: PathBuf,
    names: Vec<String>,
    positions: &Bound<'_, PyAny>,
    quaternions: &Bound<'_, PyAny>,
    format: &str,
    confidence: Option<&Bound<'_, PyAny>>,
    scene: Option<&str>,
    image_size: Option<(u32, u32)>,
    intrinsics: Option<[f64; 4]>,
) -> PyResult<()> {
    let format = pose_format(format)?;
    let poses = pose_list("poses", names.clone(), positions, quaternions)?;
    let confidence = confidence
        .map(|c| similarity_list("confidence", names, c))
        .transpose()?;
    let camera = match (image_size, intrinsics) {
        (None, None) => None,
        (None, Some(_)) => return Err(PyValueError::new_err("intrinsics need an image_size")),
        (Some((width, height)), None) => Some(SensorCamera::Unknown { width, height }),
        (Some((width, height)), Some(k)) => {
            Some(SensorCamera::Model(hrapr_geometry::Camera::pinhole(
                hrapr_geometry::Intrinsics::from_size_and_params(width, height, k),
            )))
        }
    };
    let cameras = camera.map(|c| vec![c; poses.len()]);
    let options = WriteOptions {
        confidence: confidence.as_ref(),
        scene,
        cameras: cameras.as_deref(),
    };
    write_any(format, &path, &poses, &options).map_err(format_error)
}

/// Reads a similarity file (`name score`): `(names, scores)`.
#[pyfunction]
fn read_similarity<'py>(
    py: Python<'py>,
    path: PathBuf,
) -> PyResult<(Vec<String>, Bound<'py, PyArray1<f64>>)> {
    let list = hrapr_io::similarity::read_similarity_file(&path).map_err(format_error)?;
    let names = list.entries().iter().map(|(n, _)| n.clone()).collect();
    Ok((
        names,
        PyArray1::from_iter(py, list.entries().iter().map(|(_, v)| *v)),
    ))
}

/// Writes a similarity file (`name score`).
#[pyfunction]
fn write_similarity(path: PathBuf, names: Vec<String>, scores: &Bound<'_, PyAny>) -> PyResult<()> {
    let list = similarity_list("scores", names, scores)?;
    hrapr_io::similarity::write_similarity_file(&path, &list).map_err(format_error)
}

/// The pose formats by name.
#[pyfunction]
fn formats() -> Vec<&'static str> {
    PoseFormat::ALL.iter().map(|f| f.name()).collect()
}

#[pymodule]
fn _hrapr(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("HraprError", m.py().get_type::<HraprError>())?;
    m.add_class::<FeatureDb>()?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(read_poses, m)?)?;
    m.add_function(wrap_pyfunction!(read_confidence, m)?)?;
    m.add_function(wrap_pyfunction!(write_poses, m)?)?;
    m.add_function(wrap_pyfunction!(read_similarity, m)?)?;
    m.add_function(wrap_pyfunction!(write_similarity, m)?)?;
    m.add_function(wrap_pyfunction!(formats, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
