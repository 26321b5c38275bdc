//! A loaded, checked and optimised graph.

use crate::decode;
use crate::preprocess::to_nchw;
use crate::OnnxConfig;
use hrapr_geometry::Pose;
use image::RgbImage;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;

/// An error loading or running a graph, naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct OnnxError {
    /// The graph's file.
    pub path: PathBuf,
    /// What is wrong.
    pub message: String,
}

/// What a batch of images gave.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Outputs {
    /// One camera-to-world pose per image (when the configuration reads poses).
    pub poses: Option<Vec<Pose>>,
    /// `[N, D]` row-major embeddings (when the configuration names an embedding output).
    pub embeddings: Option<Vec<f32>>,
    /// D.
    pub embedding_dim: usize,
}

/// A graph ready to run: input size and batch fixed, outputs chosen and checked.
#[derive(Debug)]
pub struct OnnxModel {
    path: PathBuf,
    plan: Arc<TypedSimplePlan>,
    batch: usize,
    width: u32,
    height: u32,
    config: OnnxConfig,
    /// Output name and values per image.
    outputs: Vec<(String, usize)>,
    position: Option<usize>,
    rotation: Option<usize>,
    embedding: Option<usize>,
}

/// The batch a graph with a free batch dimension is run at by default (the last one is padded).
const FREE_BATCH: usize = 8;

/// The ONNX reader: the graph's shapes are inferred from the input fact hrapr fixes, not taken
/// from its `value_info` and output shapes. Exporters write those with the symbols of a free
/// batch or size (torch's dynamo exporter: `batch`, `s0`, expressions of them), which cannot
/// unify with the concrete input the graph is run at.
fn onnx_reader() -> tract_onnx::Onnx {
    tract_onnx::onnx()
        .with_ignore_value_info(true)
        .with_ignore_output_shapes(true)
}

thread_local! {
    /// Set while this thread loads a graph: its panics become errors, not printed messages.
    static LOADING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Wraps the process's panic hook, once, so that a panic on a thread that is loading a graph is
/// not printed; every other thread's panic reaches the hook as before (a server keeps its
/// messages while a request loads a model). Wrapping takes the hook and sets the wrapper (std
/// has no stable swap): a panic of another thread between the two, at the process's first
/// load, meets Rust's default hook, which prints it.
fn quiet_while_loading() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !LOADING.with(std::cell::Cell::get) {
                previous(info);
            }
        }));
    });
}

/// Runs `load`, turning a panic of tract's on a malformed graph (fuzzing finds them, e.g. a
/// node naming a missing initialiser) into an error naming the file.
fn caught<T>(path: &Path, load: impl FnOnce() -> Result<T, OnnxError>) -> Result<T, OnnxError> {
    quiet_while_loading();
    let was = LOADING.with(|l| l.replace(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(load));
    LOADING.with(|l| l.set(was));
    result.unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(OnnxError {
            path: path.to_path_buf(),
            message: format!("not a graph hrapr can read (tract stopped on it: {why})"),
        })
    })
}

impl OnnxModel {
    /// Loads `path` and checks it against `config`: the first input must be a float NCHW batch
    /// with 3 channels, of a fixed size or the one `config` gives; the named outputs must
    /// exist with the number of values their meaning needs.
    pub fn load(path: &Path, config: &OnnxConfig) -> Result<Self, OnnxError> {
        caught(path, || {
            let model = onnx_reader().model_for_path(path).map_err(|e| OnnxError {
                path: path.to_path_buf(),
                message: format!("{e:#}"),
            })?;
            Self::from_inference(model, path, config)
        })
    }

    /// As [`OnnxModel::load`], from a graph built in memory ([`crate::graph::GraphBuilder`]);
    /// `label` names it in errors.
    pub fn from_proto(
        proto: &tract_onnx::pb::ModelProto,
        label: &Path,
        config: &OnnxConfig,
    ) -> Result<Self, OnnxError> {
        caught(label, || {
            let model = onnx_reader()
                .model_for_proto_model(proto)
                .map_err(|e| OnnxError {
                    path: label.to_path_buf(),
                    message: format!("{e:#}"),
                })?;
            Self::from_inference(model, label, config)
        })
    }

    fn from_inference(
        model: InferenceModel,
        path: &Path,
        config: &OnnxConfig,
    ) -> Result<Self, OnnxError> {
        let tract = |e: TractError| fail(path, format!("{e:#}"));
        let input = input_geometry(&model, path, config)?;
        let names: Vec<String> = model
            .output_outlets()
            .map_err(tract)?
            .iter()
            .map(|o| {
                model
                    .outlet_label(*o)
                    .map(str::to_string)
                    .unwrap_or_else(|| model.node(o.node).name.clone())
            })
            .collect();
        let (batch, width, height) = (input.batch, input.width, input.height);
        let typed = model
            .with_input_fact(
                0,
                f32::fact([batch, 3, height as usize, width as usize]).into(),
            )
            .and_then(|m| m.into_optimized())
            .map_err(tract)?;
        let mut outputs = Vec::new();
        for (i, name) in names.iter().enumerate() {
            let fact = typed.output_fact(i).map_err(tract)?;
            let shape: Option<Vec<usize>> = fact.shape.as_concrete().map(|s| s.to_vec());
            let per_image = match shape {
                Some(s) if s.first() == Some(&batch) => s[1..].iter().product(),
                other => {
                    return Err(fail(
                        path,
                        format!(
                            "output `{name}` has shape {other:?}, not [batch, …] for batch {batch}"
                        ),
                    ))
                }
            };
            outputs.push((name.clone(), per_image));
        }
        let (position, rotation, embedding) = choose_outputs(&outputs, path, config)?;
        let plan = typed.into_runnable().map_err(tract)?;
        Ok(Self {
            path: path.to_path_buf(),
            plan,
            batch,
            width,
            height,
            config: config.clone(),
            outputs,
            position,
            rotation,
            embedding,
        })
    }

    /// The input size (width, height) images are resized to.
    pub fn input_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The batch the graph runs at.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The embedding dimension, when an embedding output is read.
    pub fn embedding_dim(&self) -> Option<usize> {
        self.embedding.map(|e| self.outputs[e].1)
    }

    /// Runs images through the graph, `batch` at a time (the last batch padded with zeros).
    pub fn run(&self, images: &[RgbImage]) -> Result<Outputs, OnnxError> {
        let mut out = self.empty_outputs(images.len());
        let plane = (self.width * self.height) as usize;
        let mut data = Vec::with_capacity(self.batch * 3 * plane);
        for chunk in images.chunks(self.batch) {
            data.clear();
            for img in chunk {
                to_nchw(
                    img,
                    self.width,
                    self.height,
                    self.config.normalize,
                    &mut data,
                );
            }
            self.run_batch(&mut data, chunk.len(), &mut out)?;
        }
        Ok(out)
    }

    /// Runs `n` images already in the graph's layout (`[n, 3, H, W]` row-major, normalised).
    pub fn run_tensor(&self, data: &[f32], n: usize) -> Result<Outputs, OnnxError> {
        let per = 3 * (self.width * self.height) as usize;
        if data.len() != n * per {
            return Err(OnnxError {
                path: self.path.clone(),
                message: format!("{} values for {n} images of 3 × {}", data.len(), per / 3),
            });
        }
        let mut out = self.empty_outputs(n);
        let mut buf = Vec::with_capacity(self.batch * per);
        for chunk in data.chunks(self.batch * per) {
            buf.clear();
            buf.extend_from_slice(chunk);
            self.run_batch(&mut buf, chunk.len() / per, &mut out)?;
        }
        Ok(out)
    }

    fn empty_outputs(&self, n: usize) -> Outputs {
        Outputs {
            poses: self.position.map(|_| Vec::with_capacity(n)),
            embeddings: self.embedding.map(|_| Vec::new()),
            embedding_dim: self.embedding_dim().unwrap_or(0),
        }
    }

    /// Runs one batch of `count` images in `data` (padded here to the batch) into `out`.
    fn run_batch(
        &self,
        data: &mut Vec<f32>,
        count: usize,
        out: &mut Outputs,
    ) -> Result<(), OnnxError> {
        let err = |message: String| OnnxError {
            path: self.path.clone(),
            message,
        };
        let plane = (self.width * self.height) as usize;
        data.resize(self.batch * 3 * plane, 0.0);
        let shape = [self.batch, 3, self.height as usize, self.width as usize];
        let input = Tensor::from_shape(&shape, data).map_err(|e| err(format!("{e:#}")))?;
        let results = self
            .plan
            .run(tvec![input.into()])
            .map_err(|e| err(format!("running the graph: {e:#}")))?;
        let values = |i: usize| -> Result<&[f32], OnnxError> {
            let name = &self.outputs[i].0;
            results[i]
                .to_plain_array_view::<f32>()
                .map_err(|e| err(format!("output `{name}`: {e:#}")))?
                .to_slice()
                .ok_or_else(|| err(format!("output `{name}` is not contiguous")))
        };
        for k in 0..count {
            let row = |i: usize| -> Result<&[f32], OnnxError> {
                let n = self.outputs[i].1;
                Ok(&values(i)?[k * n..(k + 1) * n])
            };
            if let (Some(p), Some(r), Some(poses)) = (self.position, self.rotation, &mut out.poses)
            {
                let pose = decode::pose(row(p)?, row(r)?, p == r, self.config.rotation_format)
                    .map_err(|m| err(format!("image {}: {m}", poses.len())))?;
                poses.push(pose);
            }
            if let (Some(e), Some(emb)) = (self.embedding, &mut out.embeddings) {
                emb.extend_from_slice(row(e)?);
            }
        }
        Ok(())
    }
}

fn show_dims(dims: &[Option<i64>]) -> String {
    let d: Vec<String> = dims
        .iter()
        .map(|d| d.map_or("?".to_string(), |v| v.to_string()))
        .collect();
    format!("[{}]", d.join(", "))
}

/// An error about the model at `path`.
fn fail(path: &Path, message: String) -> OnnxError {
    OnnxError {
        path: path.to_path_buf(),
        message,
    }
}

/// The batch and image size the graph is run at.
struct InputGeometry {
    batch: usize,
    width: u32,
    height: u32,
}

/// The input's batch and size, from the graph's first input (rank 4, NCHW, 3 channels) and
/// the config where the graph leaves them free.
fn input_geometry(
    model: &InferenceModel,
    path: &Path,
    config: &OnnxConfig,
) -> Result<InputGeometry, OnnxError> {
    let err = |message: String| fail(path, message);
    let tract = |e: TractError| err(format!("{e:#}"));
    let inputs = model.input_outlets().map_err(tract)?.to_vec();
    let Some(&input) = inputs.first() else {
        return Err(err("the graph has no input".into()));
    };
    let input_name = model.node(input.node).name.clone();
    let fact = model.outlet_fact(input).map_err(tract)?;
    let dims: Option<Vec<Option<i64>>> = fact
        .shape
        .concretize()
        .map(|d| d.iter().map(|x| x.to_i64().ok()).collect());
    let dims = match dims {
        Some(d) => d,
        // Rank known, sizes free, or nothing known: only the rank can be checked.
        None => match fact.shape.rank().concretize() {
            Some(r) => vec![None; r as usize],
            None => return Err(err(format!("input `{input_name}` has no known rank"))),
        },
    };
    if dims.len() != 4 {
        return Err(err(format!(
            "input `{input_name}` has rank {} ({}); hrapr feeds a float32 NCHW RGB batch \
             (rank 4: batch, 3 channels, height, width)",
            dims.len(),
            show_dims(&dims)
        )));
    }
    if let Some(c) = dims[1] {
        if c != 3 {
            return Err(err(format!(
                "input `{input_name}` ({}) has {c} channels; hrapr feeds RGB (3)",
                show_dims(&dims)
            )));
        }
    }
    let (width, height) = match (config.input_size, dims[3], dims[2]) {
        (Some((w, h)), gw, gh) => {
            if gw.is_some_and(|g| g != w as i64) || gh.is_some_and(|g| g != h as i64) {
                return Err(err(format!(
                    "input `{input_name}` is fixed at {}×{} (W×H); --input-size {w}x{h} \
                     does not fit it",
                    gw.unwrap_or(-1),
                    gh.unwrap_or(-1)
                )));
            }
            (w, h)
        }
        (None, Some(w), Some(h)) => (w as u32, h as u32),
        (None, _, _) => {
            return Err(err(format!(
                "input `{input_name}` ({}) has no fixed size: give --input-size WxH",
                show_dims(&dims)
            )))
        }
    };
    let batch = dims[0].map_or(config.batch.unwrap_or(FREE_BATCH).max(1), |b| b as usize);
    Ok(InputGeometry {
        batch,
        width,
        height,
    })
}

/// Output indices of the position, rotation and embedding among `outputs` (name, values an
/// image): the config's names, else the first (and second) output for an APR; checked against
/// the rotation format's counts.
#[allow(clippy::type_complexity)]
fn choose_outputs(
    outputs: &[(String, usize)],
    path: &Path,
    config: &OnnxConfig,
) -> Result<(Option<usize>, Option<usize>, Option<usize>), OnnxError> {
    let err = |message: String| fail(path, message);
    let listing = || {
        outputs
            .iter()
            .map(|(n, k)| format!("`{n}` ({k} values an image)"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let find = |flag: &str, want: &Option<String>, default: Option<usize>| match want {
        Some(n) => outputs
            .iter()
            .position(|(o, _)| o == n)
            .map(Some)
            .ok_or_else(|| {
                err(format!(
                    "{flag}: the graph has no output `{n}`; its outputs are {}",
                    listing()
                ))
            }),
        None => Ok(default.filter(|&i| i < outputs.len())),
    };
    let (position, rotation) = if config.poses {
        let position = find("--position-output", &config.position_output, Some(0))?;
        let one_output = position.is_some_and(|p| matches!(outputs[p].1, 7 | 12));
        let default_rot = if one_output { position } else { Some(1) };
        let rotation = find("--rotation-output", &config.rotation_output, default_rot)?;
        match (position, rotation) {
            (Some(p), Some(r)) => (Some(p), Some(r)),
            _ => {
                return Err(err(format!(
                    "an APR needs a position and a rotation output; the graph's outputs \
                     are {} (choose them with --position-output and --rotation-output)",
                    listing()
                )))
            }
        }
    } else {
        (None, None)
    };
    let embedding = find("--embedding-output", &config.embedding_output, None)?;
    if !config.poses && embedding.is_none() {
        return Err(err(format!(
            "a feature extractor needs --embedding-output; the graph's outputs are {}",
            listing()
        )));
    }
    if let (Some(p), Some(r)) = (position, rotation) {
        // Check the meanings by their counts.
        let (np, nr) = (outputs[p].1, outputs[r].1);
        let same = p == r;
        let ok = match config.rotation_format {
            crate::RotationFormat::Quaternion => (same && np == 7) || (!same && np == 3 && nr == 4),
            _ => nr == 12 && (same || np == 3),
        };
        if !ok {
            return Err(err(format!(
                "position `{}` ({np} values) and rotation `{}` ({nr} values) do not fit \
                 --rotation-format {:?}; the graph's outputs are {}",
                outputs[p].0,
                outputs[r].0,
                config.rotation_format,
                listing()
            )));
        }
    }
    Ok((position, rotation, embedding))
}
