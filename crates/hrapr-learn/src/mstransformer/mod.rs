//! MS-Transformer (Shavit, Ferens and Keller, ICCV 2021), the paper's multi-scene APR: one
//! network regresses poses in every scene of a dataset and tells which scene an image shows.
//!
//! EfficientNet-B0 gives two activation maps, `reduction_4` (stride 16, 112 channels) for
//! position and `reduction_3` (stride 8, 40 channels) for orientation. Each is projected to
//! `d` channels by a 1×1 convolution, given a learned position embedding (shared by both maps)
//! and fed to its own DETR-style encoder–decoder whose queries are one learned embedding per
//! scene. A linear layer over both decoders' outputs, log-softmaxed over the scenes, classifies
//! the scene; the chosen scene's outputs go through MLP heads (`d → 1024 → GELU → 3` and `→ 4`),
//! one pair per scene ([`Heads::PerScene`], the authors' `MSTransPoseNet`) or one pair for all
//! ([`Heads::Shared`], their `EMSTransPoseNet`, the variant of their released checkpoints).
//!
//! Parameter names mirror the authors' `state_dict`, so their checkpoints load by name
//! ([`MsTransformer::load`]); Rust fields cannot be called `0` and `1`, so the backbone's
//! `backbone.0.body.` and `backbone.1.` prefixes are read as `backbone.` and
//! `position_embedding.`, and a shared head's `regressor_head_t.fc_h` as
//! `regressor_head_t.0.fc_h`.
//!
//! The authors' transformer reads its head count from the key `nhead`, but their configs spell
//! it `nheads`, so every model they trained has the default 8 heads; [`MsTransformerConfig`]'s
//! default is 8 for that reason.

mod dropout;
pub mod model;
mod predictions;
pub mod tract;
pub mod train;
mod transformer;

use std::path::Path;

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Embedding, EmbeddingConfig, Initializer, Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::store::{BurnToPyTorchAdapter, KeyRemapper, ModuleSnapshot, SafetensorsStore};
use burn::tensor::activation::{gelu, log_softmax};
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::data::to_vec;
use crate::efficientnet::{EfficientNet, EfficientNetKind};
use crate::{LearnError, WeightsError};
use transformer::{xavier_linear, Transformer, TransformerSize};

/// Rows and columns of the learned position embedding: activation maps up to 50 × 50, so
/// images up to 400 × 400 pixels (the orientation map has stride 8).
pub const POSITION_EMBEDDING_SIZE: usize = 50;

/// One pair of pose heads per scene, or one pair shared by all scenes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Heads {
    /// `MSTransPoseNet`: the chosen scene's own heads regress its pose.
    PerScene,
    /// `EMSTransPoseNet`: one pair of heads for every scene.
    Shared,
}

/// The network's sizes. The defaults are the authors' 7Scenes configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MsTransformerConfig {
    /// Number of scenes (one learned query and, with [`Heads::PerScene`], one head pair each).
    pub num_scenes: usize,
    /// Transformer width `d` (256).
    pub hidden_dim: usize,
    /// Attention heads (8: see the module documentation).
    pub nhead: usize,
    /// Feed-forward width (256).
    pub dim_feedforward: usize,
    /// Dropout in the transformers (0.1).
    pub dropout: f64,
    /// Encoder and decoder layers of the position branch (6, 6).
    pub t_layers: [usize; 2],
    /// Encoder and decoder layers of the orientation branch (4, 4).
    pub rot_layers: [usize; 2],
    /// The head layout.
    pub heads: Heads,
    /// The backbone: B0 as the authors' (their checkpoints), or Lite0, whose ImageNet weights
    /// a registry package ships (B0's cannot be fetched here).
    pub backbone: EfficientNetKind,
}

impl MsTransformerConfig {
    /// The authors' 7Scenes sizes for `num_scenes` scenes with per-scene heads.
    pub fn new(num_scenes: usize) -> Self {
        MsTransformerConfig {
            num_scenes,
            hidden_dim: 256,
            nhead: 8,
            dim_feedforward: 256,
            dropout: 0.1,
            t_layers: [6, 6],
            rot_layers: [4, 4],
            heads: Heads::PerScene,
            backbone: EfficientNetKind::B0,
        }
    }

    /// A randomly initialised network (the backbone too: load ImageNet or trained weights into
    /// it with [`MsTransformer::load`]).
    ///
    /// ```
    /// use burn::tensor::{Device, Tensor};
    /// use hrapr_learn::mstransformer::MsTransformerConfig;
    /// let device = Device::flex();
    /// let mut config = MsTransformerConfig::new(3);
    /// config.t_layers = [1, 1];
    /// config.rot_layers = [1, 1];
    /// let net = config.init(&device);
    /// let out = net.forward(Tensor::zeros([2, 3, 64, 64], &device), None).unwrap();
    /// assert_eq!(out.pose.dims(), [2, 7]);
    /// assert_eq!(out.scene_log_probs.dims(), [2, 3]);
    /// assert_eq!(out.scenes.len(), 2);
    /// ```
    pub fn init(&self, device: &Device) -> MsTransformer {
        let d = self.hidden_dim;
        let size = |layers: [usize; 2]| TransformerSize {
            d,
            nhead: self.nhead,
            ff: self.dim_feedforward,
            dropout: self.dropout,
            encoder_layers: layers[0],
            decoder_layers: layers[1],
        };
        let n_heads = match self.heads {
            Heads::PerScene => self.num_scenes,
            Heads::Shared => 1,
        };
        let queries = || {
            EmbeddingConfig::new(self.num_scenes, d)
                .with_initializer(Initializer::Normal {
                    mean: 0.0,
                    std: 1.0,
                })
                .init(device)
        };
        let proj = |c_in| Conv2dConfig::new([c_in, d], [1, 1]).init(device);
        MsTransformer {
            backbone: EfficientNet::new(self.backbone, device),
            position_embedding: PositionEmbeddingLearned::new(d / 2, device),
            transformer_t: Transformer::new(size(self.t_layers), device),
            transformer_rot: Transformer::new(size(self.rot_layers), device),
            input_proj_t: proj(REDUCTION_4_CHANNELS),
            input_proj_rot: proj(REDUCTION_3_CHANNELS),
            query_embed_t: queries(),
            query_embed_rot: queries(),
            scene_embed: LinearConfig::new(2 * d, 1).init(device),
            regressor_head_t: (0..n_heads)
                .map(|_| PoseRegressor::new(d, 3, device))
                .collect(),
            regressor_head_rot: (0..n_heads)
                .map(|_| PoseRegressor::new(d, 4, device))
                .collect(),
            num_scenes: self.num_scenes,
        }
    }
}

const REDUCTION_3_CHANNELS: usize = 40;
const REDUCTION_4_CHANNELS: usize = 112;

/// DETR's learned absolute position embedding: position `(y, x)` of a map gets
/// `[col_embed[x], row_embed[y]]`.
#[derive(Module, Debug)]
pub struct PositionEmbeddingLearned {
    row_embed: Embedding,
    col_embed: Embedding,
}

impl PositionEmbeddingLearned {
    fn new(features: usize, device: &Device) -> Self {
        let table = || {
            EmbeddingConfig::new(POSITION_EMBEDDING_SIZE, features)
                .with_initializer(Initializer::Uniform { min: 0.0, max: 1.0 })
                .init(device)
        };
        PositionEmbeddingLearned {
            row_embed: table(),
            col_embed: table(),
        }
    }

    /// The embedding of an `h × w` map as tokens in row-major order, `[h·w, 2·features]`.
    fn tokens(&self, h: usize, w: usize) -> Tensor<2> {
        let cols = self.col_embed.weight.val().narrow(0, 0, w); // [w, f]
        let rows = self.row_embed.weight.val().narrow(0, 0, h); // [h, f]
        let f = cols.dims()[1];
        let cols = cols.unsqueeze::<3>().expand([h, w, f]);
        let rows = rows.unsqueeze_dim::<3>(1).expand([h, w, f]);
        Tensor::cat(vec![cols, rows], 2).reshape([h * w, 2 * f])
    }
}

/// One pose head: `fc_h (d → 1024) → GELU → fc_o (1024 → 3 or 4)`.
#[derive(Module, Debug)]
pub struct PoseRegressor {
    fc_h: Linear,
    fc_o: Linear,
}

impl PoseRegressor {
    fn new(d: usize, out: usize, device: &Device) -> Self {
        PoseRegressor {
            fc_h: xavier_linear(d, 1024, device),
            fc_o: xavier_linear(1024, out, device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.fc_o.forward(gelu(self.fc_h.forward(x)))
    }
}

/// What the network gives for a batch.
#[derive(Debug, Clone)]
pub struct MsOutput {
    /// `[B, 7]`: position (3) and quaternion (4, not normalised), in the training labels'
    /// frame and order.
    pub pose: Tensor<2>,
    /// `[B, S]`: log-probabilities of the scenes.
    pub scene_log_probs: Tensor<2>,
    /// The scene whose heads gave each pose: the given one, else the most probable.
    pub scenes: Vec<usize>,
}

/// MS-Transformer: backbone, position embedding, two transformers, scene classifier and heads.
#[derive(Module, Debug)]
pub struct MsTransformer {
    backbone: EfficientNet,
    position_embedding: PositionEmbeddingLearned,
    transformer_t: Transformer,
    transformer_rot: Transformer,
    input_proj_t: Conv2d,
    input_proj_rot: Conv2d,
    query_embed_t: Embedding,
    query_embed_rot: Embedding,
    scene_embed: Linear,
    regressor_head_t: Vec<PoseRegressor>,
    regressor_head_rot: Vec<PoseRegressor>,
    num_scenes: usize,
}

impl MsTransformer {
    /// Number of scenes it knows.
    pub fn num_scenes(&self) -> usize {
        self.num_scenes
    }

    /// The backbone.
    pub fn backbone(&self) -> &EfficientNet {
        &self.backbone
    }

    /// The backbone, to load ImageNet or trained weights into.
    pub fn backbone_mut(&mut self) -> &mut EfficientNet {
        &mut self.backbone
    }

    /// The device the weights are on.
    pub fn device(&self) -> Device {
        self.scene_embed.weight.val().device()
    }

    /// The backbone's two activation maps, `(reduction_3, reduction_4)`: what a training loop
    /// with a fixed backbone caches.
    pub fn backbone_maps(&self, images: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        self.backbone.reductions_3_4(images)
    }

    /// Images `[B, 3, H, W]` (ImageNet-normalised) to poses and scene log-probabilities.
    /// `scenes` picks the heads (training uses the true scene); `None` takes the most probable.
    pub fn forward(
        &self,
        images: Tensor<4>,
        scenes: Option<&[usize]>,
    ) -> Result<MsOutput, LearnError> {
        let (r3, r4) = self.backbone_maps(images);
        self.forward_maps(r3, r4, scenes)
    }

    /// [`Self::forward`] from the backbone's maps.
    pub fn forward_maps(
        &self,
        reduction_3: Tensor<4>,
        reduction_4: Tensor<4>,
        scenes: Option<&[usize]>,
    ) -> Result<MsOutput, LearnError> {
        self.check_maps(&reduction_3, scenes)?;
        let desc_t = self.branch(
            &self.input_proj_t,
            &self.transformer_t,
            &self.query_embed_t,
            reduction_4,
        );
        let desc_rot = self.branch(
            &self.input_proj_rot,
            &self.transformer_rot,
            &self.query_embed_rot,
            reduction_3,
        );
        Ok(self.tail(desc_t, desc_rot, scenes))
    }

    /// [`Self::forward_maps`] for a training step on an autodiff device, with both
    /// transformers' passes written by hand ([`transformer::Tape`]): the same values and, through
    /// [`MsTape::backward`], the same gradients as burn's autodiff, in less time.
    pub(crate) fn forward_maps_tape(
        &self,
        reduction_3: Tensor<4>,
        reduction_4: Tensor<4>,
        scenes: &[usize],
    ) -> Result<(MsOutput, MsTape), LearnError> {
        self.check_maps(&reduction_3, Some(scenes))?;
        let t = self.branch_tape(
            &self.input_proj_t,
            &self.transformer_t,
            &self.query_embed_t,
            reduction_4,
        );
        let rot = self.branch_tape(
            &self.input_proj_rot,
            &self.transformer_rot,
            &self.query_embed_rot,
            reduction_3,
        );
        let out = self.tail(t.desc.clone(), rot.desc.clone(), Some(scenes));
        Ok((out, MsTape { branches: [t, rot] }))
    }

    /// Refuses maps beyond the position embedding and scene indices that do not fit.
    fn check_maps(
        &self,
        reduction_3: &Tensor<4>,
        scenes: Option<&[usize]>,
    ) -> Result<(), LearnError> {
        let [b, _, h3, w3] = reduction_3.dims();
        if h3.max(w3) > POSITION_EMBEDDING_SIZE {
            return Err(LearnError::Run(format!(
                "MS-Transformer's position embedding covers maps up to {0}×{0}; the stride-8 map \
                 of these images is {h3}×{w3} (images up to {1}×{1} pixels)",
                POSITION_EMBEDDING_SIZE,
                8 * POSITION_EMBEDDING_SIZE
            )));
        }
        if let Some(s) = scenes {
            if s.len() != b {
                return Err(LearnError::Run(format!(
                    "{} scene indices for a batch of {b}",
                    s.len()
                )));
            }
            if let Some(&bad) = s.iter().find(|&&i| i >= self.num_scenes) {
                return Err(LearnError::Run(format!(
                    "scene index {bad} out of range: the model knows {} scenes",
                    self.num_scenes
                )));
            }
        }
        Ok(())
    }

    /// The scene classifier and the chosen scene's heads on the decoders' outputs `[B, S, d]`.
    fn tail(&self, desc_t: Tensor<3>, desc_rot: Tensor<3>, scenes: Option<&[usize]>) -> MsOutput {
        let b = desc_t.dims()[0];
        let s = self.num_scenes;
        let logits = self
            .scene_embed
            .forward(Tensor::cat(vec![desc_t.clone(), desc_rot.clone()], 2))
            .reshape([b, s]);
        let scene_log_probs = log_softmax(logits, 1);
        let chosen: Vec<usize> = match scenes {
            Some(s) => s.to_vec(),
            None => argmax_rows(&scene_log_probs),
        };
        // The chosen scene's outputs, by a one-hot weighting as the authors' (the gradient
        // reaches only that scene's outputs).
        let device = desc_t.device();
        let one_hot: Vec<f32> = chosen
            .iter()
            .flat_map(|&c| (0..s).map(move |j| if j == c { 1.0 } else { 0.0 }))
            .collect();
        let one_hot = Tensor::<2>::from_data(TensorData::new(one_hot, [b, s]), &device);
        let pick = |x: Tensor<3>| {
            let d = x.dims()[2];
            (x * one_hot.clone().unsqueeze_dim::<3>(2))
                .sum_dim(1)
                .reshape([b, d])
        };
        let (global_t, global_rot) = (pick(desc_t), pick(desc_rot));
        let pose = if self.regressor_head_t.len() == 1 {
            Tensor::cat(
                vec![
                    self.regressor_head_t[0].forward(global_t),
                    self.regressor_head_rot[0].forward(global_rot),
                ],
                1,
            )
        } else {
            // Every scene's heads on the batch, then each row's own: cheaper than one call per
            // image, and the same values.
            let per_scene = |heads: &[PoseRegressor], x: Tensor<2>| {
                let outs: Vec<Tensor<3>> = heads
                    .iter()
                    .map(|h| h.forward(x.clone()).unsqueeze_dim::<3>(1))
                    .collect();
                pick(Tensor::cat(outs, 1))
            };
            Tensor::cat(
                vec![
                    per_scene(&self.regressor_head_t, global_t),
                    per_scene(&self.regressor_head_rot, global_rot),
                ],
                1,
            )
        };
        MsOutput {
            pose,
            scene_log_probs,
            scenes: chosen,
        }
    }

    /// Projection, position embedding and transformer of one branch: `[B, S, d]`.
    fn branch(
        &self,
        proj: &Conv2d,
        transformer: &Transformer,
        queries: &Embedding,
        map: Tensor<4>,
    ) -> Tensor<3> {
        let x = proj.forward(map);
        let [b, d, h, w] = x.dims();
        let src = x.reshape([b, d, h * w]).swap_dims(1, 2);
        let pos = self
            .position_embedding
            .tokens(h, w)
            .unsqueeze::<3>()
            .expand([b, h * w, d]);
        transformer.forward(src, pos, queries.weight.val())
    }

    /// [`Self::branch`] with the transformer's pass by hand: the projection and embeddings stay
    /// in burn's graph, the decoder's output is a fresh leaf whose gradient the tape reads.
    fn branch_tape(
        &self,
        proj: &Conv2d,
        transformer: &Transformer,
        queries: &Embedding,
        map: Tensor<4>,
    ) -> BranchTape {
        let device = map.device();
        let x = proj.forward(map);
        let [b, d, h, w] = x.dims();
        let src = x.reshape([b, d, h * w]).swap_dims(1, 2);
        let pos = self.position_embedding.tokens(h, w);
        let queries = queries.weight.val();
        let s = queries.dims()[0];
        let (out, tape) = transformer.forward_tape(
            &to_vec(src.clone()),
            &to_vec(pos.clone()),
            &to_vec(queries.clone()),
            b,
            &device,
        );
        let desc = Tensor::<3>::from_data(TensorData::new(out, [b, s, d]), &device).require_grad();
        BranchTape {
            src,
            pos,
            queries,
            tape,
            desc,
        }
    }

    /// The parameters before the transformers (projections, embeddings), which a tape's
    /// backward reaches through burn's graph.
    fn input_params(&self) -> Vec<ParamRef<'_>> {
        fn conv(c: &Conv2d) -> Vec<ParamRef<'_>> {
            let mut v = vec![ParamRef::D4(&c.weight)];
            v.extend(c.bias.as_ref().map(ParamRef::D1));
            v
        }
        let mut v = conv(&self.input_proj_t);
        v.extend(conv(&self.input_proj_rot));
        v.extend([
            ParamRef::D2(&self.position_embedding.row_embed.weight),
            ParamRef::D2(&self.position_embedding.col_embed.weight),
            ParamRef::D2(&self.query_embed_t.weight),
            ParamRef::D2(&self.query_embed_rot.weight),
        ]);
        v
    }

    /// Saves the network as a `.safetensors` file in the authors' layout (their names and
    /// PyTorch's tensor layouts), which [`Self::load`] reads back and PyTorch loads into their
    /// modules (`load_state_dict(..., strict=False)`: BatchNorm's `num_batches_tracked` is not
    /// written). Written to a temporary name first, so a failed save leaves no file.
    pub fn save(&self, path: &Path) -> Result<(), LearnError> {
        let mut remap = KeyRemapper::new()
            .add_pattern(r"^backbone\.", "backbone.0.body.")
            .and_then(|r| r.add_pattern(r"^position_embedding\.", "backbone.1."));
        if self.regressor_head_t.len() == 1 {
            remap = remap.and_then(|r| {
                r.add_pattern(r"^regressor_head_(t|rot)\.0\.", "regressor_head_${1}.")
            });
        }
        let remap = remap.map_err(|e| LearnError::file(path, format!("key remapping: {e}")))?;
        let tmp = path.with_extension("safetensors.partial");
        let mut store = SafetensorsStore::from_file(&tmp)
            .with_to_adapter(BurnToPyTorchAdapter)
            .remap(remap);
        self.save_into(&mut store)
            .map_err(|e| LearnError::file(path, format!("cannot save: {e}")))?;
        std::fs::rename(&tmp, path).map_err(|e| LearnError::file(path, e.to_string()))
    }

    /// Loads a checkpoint in the authors' layout (a `.pth` `state_dict` of `MSTransPoseNet` or
    /// `EMSTransPoseNet`, or a `.safetensors` with the same names). Every tensor of the network
    /// must be in the file with its shape and every tensor of the file must be used
    /// (`num_batches_tracked` aside); otherwise the error names them.
    pub fn load(&mut self, path: &Path) -> Result<(), WeightsError> {
        let remap = KeyRemapper::new()
            .add_pattern(r"^backbone\.0\.body\.", "backbone.")
            .and_then(|r| r.add_pattern(r"^backbone\.1\.", "position_embedding."))
            .and_then(|r| {
                r.add_pattern(r"^regressor_head_(t|rot)\.fc_", "regressor_head_${1}.0.fc_")
            })
            .expect("the patterns are valid");
        crate::weights::load_by_name(
            self,
            path,
            "MS-Transformer",
            remap,
            "give the authors' .pth state_dict or a .safetensors with their names",
        )
    }
}

/// One branch's hand-written pass: its inputs in burn's graph, its tape, its output leaf.
struct BranchTape {
    src: Tensor<3>,
    pos: Tensor<2>,
    queries: Tensor<2>,
    tape: transformer::Tape,
    desc: Tensor<3>,
}

/// A parameter of any rank, to read its gradient.
enum ParamRef<'a> {
    D1(&'a Param<Tensor<1>>),
    D2(&'a Param<Tensor<2>>),
    D4(&'a Param<Tensor<4>>),
}

/// Both branches' hand-written passes of one training step ([`MsTransformer::forward_maps_tape`]).
pub(crate) struct MsTape {
    branches: [BranchTape; 2],
}

impl MsTape {
    /// The gradients of every parameter of `module` (which holds `net`) from the loss's
    /// backward `grads`: burn's for the scene classifier and heads (and whatever else of
    /// `module` the loss reached), the tapes' for the transformers, and burn's again for the
    /// projections and embeddings, from the tapes' input gradients.
    pub(crate) fn backward<M: Module>(
        self,
        grads: Gradients,
        module: &M,
        net: &MsTransformer,
    ) -> GradientsParams {
        let device = self.branches[0].src.device();
        let inner = device.clone().inner();
        let descs: Vec<Vec<f32>> = self
            .branches
            .iter()
            .map(|br| {
                to_vec(
                    br.desc
                        .grad(&grads)
                        .expect("the loss depends on both decoders' outputs"),
                )
            })
            .collect();
        let mut params = GradientsParams::from_grads(grads, module);
        let mut surrogate: Option<Tensor<1>> = None;
        for (br, g) in self.branches.into_iter().zip(descs) {
            let BranchTape {
                src,
                pos,
                queries,
                tape,
                ..
            } = br;
            let ig = tape.backward(&g, &mut params, &inner);
            // Σ input ⊙ its gradient: backward of this gives the parameters before the
            // transformer their gradients through burn's graph.
            let dot3 = |x: Tensor<3>, g: Vec<f32>| {
                let shape = x.shape();
                (x * Tensor::<3>::from_data(TensorData::new(g, shape), &device)).sum()
            };
            let dot2 = |x: Tensor<2>, g: Vec<f32>| {
                let shape = x.shape();
                (x * Tensor::<2>::from_data(TensorData::new(g, shape), &device)).sum()
            };
            let term = dot3(src, ig.src) + dot2(pos, ig.pos) + dot2(queries, ig.queries);
            surrogate = Some(match surrogate {
                None => term,
                Some(s) => s + term,
            });
        }
        let back = surrogate.expect("two branches").backward();
        for p in net.input_params() {
            match p {
                ParamRef::D1(p) => register(&mut params, p, &back),
                ParamRef::D2(p) => register(&mut params, p, &back),
                ParamRef::D4(p) => register(&mut params, p, &back),
            }
        }
        params
    }
}

fn register<const D: usize>(params: &mut GradientsParams, p: &Param<Tensor<D>>, grads: &Gradients) {
    if let Some(g) = p.val().grad(grads) {
        params.register(p.id, g);
    }
}

fn argmax_rows(x: &Tensor<2>) -> Vec<usize> {
    let [_, s] = x.dims();
    let v = crate::data::to_vec(x.clone());
    v.chunks(s).map(argmax).collect()
}

/// The first index of the largest value: the scene the network picks.
pub(crate) fn argmax(row: &[f32]) -> usize {
    row.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (i, &p)| {
            if p > best.1 {
                (i, p)
            } else {
                best
            }
        })
        .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::ModuleVisitor;
    use burn::tensor::Distribution;

    /// Compares every parameter's gradient in two sets.
    struct Compare<'a> {
        burn: &'a GradientsParams,
        hand: &'a GradientsParams,
        compared: usize,
        worst: f32,
    }

    impl ModuleVisitor for Compare<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let (a, b) = (self.burn.get::<D>(param.id), self.hand.get::<D>(param.id));
            match (a, b) {
                (None, None) => {}
                (Some(a), Some(b)) => {
                    let (a, b) = (to_vec(a), to_vec(b));
                    // Relative to the tensor's largest entry, 1e-2 at least (a lone bias whose
                    // gradient is ~0 differs by rounding alone).
                    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-2);
                    let diff = a
                        .iter()
                        .zip(&b)
                        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
                    self.worst = self.worst.max(diff / scale);
                    self.compared += 1;
                }
                (a, b) => panic!(
                    "parameter {:?}: burn has a gradient: {}, the tape: {}",
                    param.id,
                    a.is_some(),
                    b.is_some()
                ),
            }
        }
    }

    /// A loss touching every output: random weights on the poses and the log-probabilities.
    fn loss(out: &MsOutput, device: &Device) -> Tensor<1> {
        let [b, s] = out.scene_log_probs.dims();
        let wp = Tensor::<2>::random([b, 7], Distribution::Normal(0.0, 1.0), device);
        let ws = Tensor::<2>::random([b, s], Distribution::Normal(0.0, 1.0), device);
        (out.pose.clone() * wp).sum() + (out.scene_log_probs.clone() * ws).sum()
    }

    #[test]
    fn the_hand_written_pass_equals_burns_autodiff_with_dropout() {
        let ad = Device::flex().autodiff();
        let mut config = MsTransformerConfig::new(3);
        config.hidden_dim = 32;
        config.nhead = 4;
        config.dim_feedforward = 48;
        config.t_layers = [2, 2];
        config.rot_layers = [1, 2];
        ad.seed(3);
        let net = config.init(&ad).train();
        let r3 = Tensor::<4>::random([2, 40, 4, 6], Distribution::Normal(0.0, 1.0), &ad);
        let r4 = Tensor::<4>::random([2, 112, 2, 3], Distribution::Normal(0.0, 1.0), &ad);
        let scenes = [2, 0];

        ad.seed(11);
        let out = net
            .forward_maps(r3.clone(), r4.clone(), Some(&scenes))
            .unwrap();
        let burn = GradientsParams::from_grads(loss(&out, &ad).backward(), &net);
        ad.seed(11);
        let (out_hand, tape) = net.forward_maps_tape(r3, r4, &scenes).unwrap();
        let hand = tape.backward(loss(&out_hand, &ad).backward(), &net, &net);

        let (p, q) = (to_vec(out.pose), to_vec(out_hand.pose));
        for (x, y) in p.iter().zip(&q) {
            assert!((x - y).abs() < 1e-4, "{p:?} vs {q:?}");
        }
        let mut cmp = Compare {
            burn: &burn,
            hand: &hand,
            compared: 0,
            worst: 0.0,
        };
        net.visit(&mut cmp);
        // Every tensor of the transformers, projections, embeddings, classifier and heads (the
        // backbone is not on the path from the maps).
        assert!(cmp.compared > 100, "{} gradients compared", cmp.compared);
        assert!(cmp.worst < 1e-4, "worst relative difference {}", cmp.worst);
    }
}
