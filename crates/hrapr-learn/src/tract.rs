//! A trained PoseNet (E and the built-in APR) for inference on tract instead of burn: the same
//! weights, read from the model folder's safetensors, as an ONNX graph built in memory with every
//! batch norm folded into its convolution.
//!
//! Why: burn's CPU backend runs EfficientNet's depthwise convolutions, batch norms and
//! activations as separate memory-bound passes; tract fuses and packs them (the figures are in
//! docs/performance.md). Training stays on burn; outputs equal burn's within 1e-4 (test).
//!
//! ```no_run
//! use hrapr_learn::tract::TractPoseNet;
//! let model = TractPoseNet::load("results/demo/model".as_ref()).unwrap();
//! # let frames = vec![];
//! let inference = model.infer(&frames, None).unwrap();
//! ```

use crate::data::ImageTransform;
use crate::efficientnet::{EfficientNet, EfficientNetKind, BN_EPS, HEAD_CHANNELS, STAGES};
use crate::model::{read_config, Inference, ModelConfig, ModelDir};
use crate::posenet::EMBED_DIM;
use crate::LearnError;
use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use hrapr_io::dataset::{load_rgb, DatasetFrame};
use hrapr_onnx::graph::{pb::ModelProto, GraphBuilder};
use hrapr_onnx::{OnnxConfig, OnnxModel};
use image::RgbImage;
use indicatif::ProgressBar;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Graph output: `[N, 3 + 4 + 1024]`, the normalised position, the raw quaternion and the
/// embedding, split again after the run.
const OUTPUT: &str = "position_quaternion_embedding";

/// A trained model folder's PoseNet on tract.
#[derive(Debug)]
pub struct TractPoseNet {
    model: OnnxModel,
    config: ModelConfig,
}

impl TractPoseNet {
    /// Builds the graph of the model in `dir` (from `hrapr train`), run one image at a time on
    /// each core.
    pub fn load(dir: &Path) -> Result<Self, LearnError> {
        let config = read_config(dir)?;
        let paths = ModelDir(dir.to_path_buf());
        let backbone = Tensors::read(&paths.backbone())?;
        let head = Tensors::read(&paths.head())?;
        let proto = posenet_graph(&backbone, &head, config.backbone, config.transform.crop)?;
        let model = runnable(&proto, dir, OUTPUT)?;
        Ok(Self { model, config })
    }

    /// The model's configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// One preprocessed image (`[3, crop, crop]`, ImageNet-normalised, as
    /// [`ImageTransform::apply`] gives it) through the network: the normalised position, the
    /// raw quaternion and the embedding. Runs on the calling thread.
    pub fn forward(&self, image: &[f32]) -> Result<PoseNetOutput, LearnError> {
        let r = run_one(&self.model, image)?;
        Ok(PoseNetOutput {
            position: [r[0], r[1], r[2]],
            quaternion: [r[3], r[4], r[5], r[6]],
            embedding: r[7..].to_vec(),
        })
    }

    /// Embeddings and poses of `frames`, in order, as [`crate::model::TrainedModel::infer`]
    /// gives them: one image at a time on each core (tract's per-image graph is faster per image
    /// than a batched one on a CPU), or, with fewer images than cores, each image over all
    /// cores ([`hrapr_onnx::multithreaded`]).
    pub fn infer(
        &self,
        frames: &[DatasetFrame],
        progress: Option<&ProgressBar>,
    ) -> Result<Inference, LearnError> {
        self.infer_with(frames, progress, |f| {
            let image = load_rgb(f)?;
            Ok((image, f.image.clone()))
        })
    }

    /// Embeddings and poses of decoded images, in order, exactly as [`Self::infer`] gives them
    /// for the same pixels: what `hrapr serve` runs on each batch of requests.
    pub fn infer_images(&self, images: &[RgbImage]) -> Result<Inference, LearnError> {
        self.infer_with(images, None, |img| {
            Ok((img.clone(), PathBuf::from("request")))
        })
    }

    /// The work of [`Self::infer`] over any items that `load` decodes (with the path that names
    /// an item in errors).
    fn infer_with<T: Sync>(
        &self,
        items: &[T],
        progress: Option<&ProgressBar>,
        load: impl Fn(&T) -> Result<(RgbImage, PathBuf), LearnError> + Sync,
    ) -> Result<Inference, LearnError> {
        let transform: ImageTransform = self.config.transform;
        let one = |item: &T| {
            let (image, what) = load(item)?;
            let x = transform.apply(&image, None);
            let out = self
                .forward(&x)
                .map_err(|e| LearnError::file(&what, e.to_string()))?;
            if let Some(pb) = progress {
                pb.inc(1);
            }
            Ok(out)
        };
        let outputs: Vec<PoseNetOutput> = per_core(items, one)?;
        let mut embeddings = Vec::with_capacity(items.len() * EMBED_DIM);
        let mut poses = Vec::with_capacity(items.len());
        for out in outputs {
            poses.push(self.config.normalizer.pose(out.position, out.quaternion));
            embeddings.extend_from_slice(&out.embedding);
        }
        Ok(Inference { embeddings, poses })
    }
}

/// `one` over `items`, in order: one item per core, or with fewer items than cores one after
/// the other, each over all cores (tract's per-image graph is faster per image than a batched
/// one on a CPU).
pub(crate) fn per_core<T: Sync, R: Send>(
    items: &[T],
    one: impl Fn(&T) -> Result<R, LearnError> + Sync + Send,
) -> Result<Vec<R>, LearnError> {
    if items.len() < rayon::current_num_threads() {
        hrapr_onnx::multithreaded(|| items.iter().map(one).collect())
    } else {
        items.par_iter().map(one).collect()
    }
}

/// What the PoseNet gives for one image.
#[derive(Debug, Clone)]
pub struct PoseNetOutput {
    /// Position in the scene's normalised frame.
    pub position: [f32; 3],
    /// Quaternion (w, x, y, z), not normalised.
    pub quaternion: [f32; 4],
    /// The 1024-d embedding.
    pub embedding: Vec<f32>,
}

/// A graph with the one output `output`, ready to run one image at a time.
pub(crate) fn runnable(
    proto: &ModelProto,
    what: &Path,
    output: &str,
) -> Result<OnnxModel, LearnError> {
    let onnx = OnnxConfig {
        embedding_output: Some(output.into()),
        batch: Some(1),
        ..OnnxConfig::default()
    };
    OnnxModel::from_proto(proto, what, &onnx).map_err(|e| LearnError::file(what, e.to_string()))
}

/// One preprocessed image through a [`runnable`] graph: its output's values.
pub(crate) fn run_one(model: &OnnxModel, image: &[f32]) -> Result<Vec<f32>, LearnError> {
    Ok(model
        .run_tensor(image, 1)
        .map_err(|e| LearnError::Run(e.to_string()))?
        .embeddings
        .expect("the graph has its one output"))
}

/// The float tensors of one safetensors file, by name.
pub(crate) struct Tensors {
    path: PathBuf,
    bytes: Vec<u8>,
}

impl Tensors {
    /// The tensors of a module in memory, by the names [`crate::model::save_module`] gives.
    pub(crate) fn of_module<M: Module>(module: &M, what: &Path) -> Result<Self, LearnError> {
        let mut store = SafetensorsStore::from_bytes(None);
        module
            .save_into(&mut store)
            .map_err(|e| LearnError::file(what, format!("cannot export the weights: {e}")))?;
        let bytes = store
            .get_bytes()
            .map_err(|e| LearnError::file(what, format!("cannot export the weights: {e}")))?;
        Ok(Self {
            path: what.to_path_buf(),
            bytes,
        })
    }

    fn read(path: &Path) -> Result<Self, LearnError> {
        let bytes = std::fs::read(path).map_err(|e| LearnError::file(path, e.to_string()))?;
        safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| LearnError::file(path, format!("not a safetensors file: {e}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    fn has(&self, name: &str) -> bool {
        safetensors::SafeTensors::deserialize(&self.bytes)
            .map(|t| t.tensor(name).is_ok())
            .unwrap_or(false)
    }

    /// Shape and values of `name` (f32).
    pub(crate) fn get(&self, name: &str) -> Result<(Vec<usize>, Vec<f32>), LearnError> {
        let st = safetensors::SafeTensors::deserialize(&self.bytes)
            .map_err(|e| LearnError::file(&self.path, e.to_string()))?;
        let t = st
            .tensor(name)
            .map_err(|_| LearnError::file(&self.path, format!("no tensor `{name}`")))?;
        if t.dtype() != safetensors::Dtype::F32 {
            return Err(LearnError::file(
                &self.path,
                format!("tensor `{name}` is {:?}, not f32", t.dtype()),
            ));
        }
        let values = t
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        Ok((t.shape().to_vec(), values))
    }
}

/// TensorFlow's "SAME" padding of a `k`-wide, `stride`-step convolution over `n` values:
/// (before, after), the odd one after — what burn's `PaddingConfig2d::Same` does and the ported
/// weights expect.
fn same_padding(n: usize, k: usize, stride: usize) -> (usize, usize) {
    let out = n.div_ceil(stride);
    let total = ((out - 1) * stride + k).saturating_sub(n);
    (total / 2, total - total / 2)
}

/// Builds convolutions with their batch norms folded in, tracking the spatial size for "SAME".
pub(crate) struct Net<'a> {
    pub(crate) g: GraphBuilder,
    t: &'a Tensors,
    size: usize,
    relu6: bool,
}

impl Net<'_> {
    /// `conv` (no bias) then batch norm `bn`, folded: `w·γ/σ`, `β − μ·γ/σ`.
    fn conv_bn(
        &mut self,
        x: &str,
        conv: &str,
        bn: &str,
        stride: usize,
        group: usize,
    ) -> Result<String, LearnError> {
        let (dims, mut w) = self.t.get(&format!("{conv}.weight"))?;
        let (_, gamma) = self.t.get(&format!("{bn}.gamma"))?;
        let (_, beta) = self.t.get(&format!("{bn}.beta"))?;
        let (_, mean) = self.t.get(&format!("{bn}.running_mean"))?;
        let (_, var) = self.t.get(&format!("{bn}.running_var"))?;
        let per_out = w.len() / dims[0];
        let mut bias = vec![0.0f32; dims[0]];
        for o in 0..dims[0] {
            let scale = (gamma[o] as f64 / (var[o] as f64 + BN_EPS).sqrt()) as f32;
            for v in &mut w[o * per_out..(o + 1) * per_out] {
                *v *= scale;
            }
            bias[o] = beta[o] - mean[o] * scale;
        }
        let k = dims[2];
        let (before, after) = same_padding(self.size, k, stride);
        let y = self.g.conv(
            x,
            &[dims[0], dims[1], dims[2], dims[3]],
            w,
            Some(bias),
            stride,
            [before, before, after, after],
            group,
        );
        self.size = self.size.div_ceil(stride);
        Ok(y)
    }

    /// A 1 × 1 convolution with its own bias (squeeze-and-excitation).
    fn conv_bias(&mut self, x: &str, conv: &str) -> Result<String, LearnError> {
        let (dims, w) = self.t.get(&format!("{conv}.weight"))?;
        let (_, b) = self.t.get(&format!("{conv}.bias"))?;
        Ok(self.g.conv(
            x,
            &[dims[0], dims[1], dims[2], dims[3]],
            w,
            Some(b),
            1,
            [0; 4],
            1,
        ))
    }

    fn act(&mut self, x: &str) -> String {
        if self.relu6 {
            self.g.relu6(x)
        } else {
            self.g.swish(x)
        }
    }
}

/// The backbone's stem and its first `blocks` MBConv blocks on `n.g`'s input: the output's name
/// and channels.
fn early_graph(n: &mut Net, blocks: usize) -> Result<(String, usize), LearnError> {
    let tap = early_taps(n, &[blocks])?.remove(0);
    Ok((tap.name, tap.channels))
}

/// A map inside the backbone's graph: the input of one MBConv block.
pub(crate) struct Tap {
    /// The tensor's name in the graph.
    pub name: String,
    /// Its channels.
    pub channels: usize,
    /// Its rows and columns (square crops).
    pub size: usize,
}

/// The stem and MBConv blocks on `n.g`'s input, up to the largest of `taps` (increasing block
/// counts; `usize::MAX`: every block): the input of each tapped block, in order.
pub(crate) fn early_taps(n: &mut Net, taps: &[usize]) -> Result<Vec<Tap>, LearnError> {
    let x = n.g.input();
    let x = n.conv_bn(&x, "_conv_stem", "_bn0", 2, 1)?;
    let mut x = n.act(&x);
    let mut channels = STAGES[0].4;
    let mut block = 0;
    let mut out = Vec::with_capacity(taps.len());
    let tap = |x: &String, channels: usize, size: usize, block: usize, out: &mut Vec<Tap>| {
        while out.len() < taps.len() && taps[out.len()] == block {
            out.push(Tap {
                name: x.clone(),
                channels,
                size,
            });
        }
        out.len() == taps.len()
    };
    for &(repeats, _k, stride, _expand, c_in, c_out) in &STAGES {
        for r in 0..repeats {
            if tap(&x, channels, n.size, block, &mut out) {
                return Ok(out);
            }
            let (s, i) = if r == 0 { (stride, c_in) } else { (1, c_out) };
            x = mbconv(n, &x, block, s, i, c_out)?;
            channels = c_out;
            block += 1;
        }
    }
    let size = n.size;
    while out.len() < taps.len() {
        out.push(Tap {
            name: x.clone(),
            channels,
            size,
        });
    }
    Ok(out)
}

/// MBConv block `block` on `x`: expansion, depthwise convolution, squeeze-and-excitation,
/// projection, and the skip where the shape allows.
fn mbconv(
    n: &mut Net,
    x: &str,
    block: usize,
    stride: usize,
    c_in: usize,
    c_out: usize,
) -> Result<String, LearnError> {
    let t = n.t;
    let p = format!("_blocks.{block}");
    let mut h = x.to_string();
    if t.has(&format!("{p}._expand_conv.weight")) {
        h = n.conv_bn(&h, &format!("{p}._expand_conv"), &format!("{p}._bn0"), 1, 1)?;
        h = n.act(&h);
    }
    let (dims, _) = t.get(&format!("{p}._depthwise_conv.weight"))?;
    h = n.conv_bn(
        &h,
        &format!("{p}._depthwise_conv"),
        &format!("{p}._bn1"),
        stride,
        dims[0],
    )?;
    h = n.act(&h);
    if t.has(&format!("{p}._se_reduce.weight")) {
        let sq = n.g.global_average_pool(&h);
        let sq = n.conv_bias(&sq, &format!("{p}._se_reduce"))?;
        let sq = n.act(&sq);
        let sq = n.conv_bias(&sq, &format!("{p}._se_expand"))?;
        let gate = n.g.node("Sigmoid", &[&sq], vec![]);
        h = n.g.binary("Mul", &h, &gate);
    }
    h = n.conv_bn(
        &h,
        &format!("{p}._project_conv"),
        &format!("{p}._bn2"),
        1,
        1,
    )?;
    if stride == 1 && c_in == c_out {
        h = n.g.binary("Add", &h, x);
    }
    Ok(h)
}

/// The whole backbone's pooled features `[N, 1280]` on `n.g`'s input.
fn pooled_graph(n: &mut Net) -> Result<String, LearnError> {
    let (x, _) = early_graph(n, usize::MAX)?;
    let x = n.conv_bn(&x, "_conv_head", "_bn1", 1, 1)?;
    let x = n.act(&x);
    let pooled = n.g.global_average_pool(&x);
    Ok(n.g.flatten(&pooled))
}

pub(crate) fn net<'a>(t: &'a Tensors, kind: EfficientNetKind, crop: u32) -> Net<'a> {
    let size = crop as usize;
    Net {
        g: GraphBuilder::new("image", [1, 3, size, size]),
        t,
        size,
        relu6: kind == EfficientNetKind::Lite0,
    }
}

/// The PoseNet's graph: EfficientNet features → pool → FC 1280 → 1024 (the embedding) → GELU →
/// position and quaternion, concatenated into one output.
fn posenet_graph(
    backbone: &Tensors,
    head: &Tensors,
    kind: EfficientNetKind,
    crop: u32,
) -> Result<ModelProto, LearnError> {
    let mut n = net(backbone, kind, crop);
    let pooled = pooled_graph(&mut n)?;
    let mut g = n.g;
    let (_, w) = head.get("fc_embed.weight")?;
    let (_, b) = head.get("fc_embed.bias")?;
    let embedding = g.linear(&pooled, HEAD_CHANNELS, EMBED_DIM, w, Some(b));
    let h = g.gelu(&embedding);
    let (_, w) = head.get("fc_xyz.weight")?;
    let position = g.linear(&h, EMBED_DIM, 3, w, None);
    let (_, w) = head.get("fc_wpqr.weight")?;
    let quaternion = g.linear(&h, EMBED_DIM, 4, w, None);
    let all = g.concat(&[&position, &quaternion, &embedding], 1);
    Ok(g.finish(&[(OUTPUT, &all)]))
}

/// The fixed part of a backbone on tract, for training's caches ([`crate::train`]): the
/// input of block `blocks` (`[C, H, W]` per image) or, with `None`, the pooled features
/// (`[1280, 1, 1]`), as [`EfficientNet::early_features`] and [`EfficientNet::pooled`] give them
/// (within 1e-4; test).
#[derive(Debug)]
pub struct TractBackbone {
    model: OnnxModel,
    dims: [usize; 3],
}

impl TractBackbone {
    /// Builds the graph from `backbone`'s weights for `crop × crop` images.
    pub fn new(
        backbone: &EfficientNet,
        crop: u32,
        blocks: Option<usize>,
    ) -> Result<Self, LearnError> {
        let what = Path::new("the backbone in memory");
        let t = Tensors::of_module(backbone, what)?;
        let mut n = net(&t, backbone.kind(), crop);
        let (out, dims) = match blocks {
            None => (pooled_graph(&mut n)?, [HEAD_CHANNELS, 1, 1]),
            Some(b) => {
                let (out, c) = early_graph(&mut n, b)?;
                (out, [c, n.size, n.size])
            }
        };
        let model = runnable(&n.g.finish(&[(OUTPUT, &out)]), what, OUTPUT)?;
        Ok(Self { model, dims })
    }

    /// `[C, H, W]` of one image's output.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// One preprocessed image (`[3, crop, crop]`) through the fixed part, on the calling thread.
    pub fn forward(&self, image: &[f32]) -> Result<Vec<f32>, LearnError> {
        run_one(&self.model, image)
    }
}

#[cfg(test)]
mod tests {
    use super::same_padding;

    #[test]
    fn same_padding_is_tensorflows() {
        // 224 → 112 with a 3-wide stride-2 window: 1 pad, after (TF puts the odd one last).
        assert_eq!(same_padding(224, 3, 2), (0, 1));
        assert_eq!(same_padding(224, 5, 2), (1, 2));
        assert_eq!(same_padding(56, 3, 1), (1, 1));
        assert_eq!(same_padding(7, 5, 1), (2, 2));
        assert_eq!(same_padding(7, 1, 1), (0, 0));
    }
}
