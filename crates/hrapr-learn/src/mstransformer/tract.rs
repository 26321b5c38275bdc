//! A trained MS-Transformer for inference on tract: the burn network's weights as an ONNX
//! graph built in memory for one image (batch norms folded into the backbone's convolutions,
//! the position embedding, queries and first decoder input as constants), run one image per
//! core as [`crate::tract::TractPoseNet`] is.
//!
//! Why: burn's CPU backend runs B0's swish, the softmaxes and the layer norms as separate
//! memory-bound passes with scalar exponentials; tract's are vectorised and its buffers planned
//! once (the figures are in docs/performance.md). Outputs equal burn's within 1e-4 (test).

use std::path::Path;

use hrapr_io::dataset::{load_rgb, DatasetFrame};
use hrapr_onnx::graph::GraphBuilder;
use hrapr_onnx::OnnxModel;
use indicatif::ProgressBar;

use super::predictions::MsPredictions;
use super::{argmax, Heads, MsTransformer, MsTransformerConfig};
use crate::data::ImageTransform;
use crate::efficientnet::{REDUCTION_3_BLOCKS, REDUCTION_4_BLOCKS};
use crate::tract::{early_taps, per_core, run_one, runnable, Tensors};
use crate::LearnError;

/// Graph output: `[1, 8·S]`, per scene its logit, then its heads' position (3) and quaternion
/// (4) from its own decoder output.
const OUTPUT: &str = "scene_logit_position_quaternion";

/// burn's `LayerNormConfig` default, which the transformers use.
const LAYER_NORM_EPS: f32 = 1e-5;

/// An MS-Transformer on tract, for `crop × crop` images.
#[derive(Debug)]
pub struct TractMsTransformer {
    model: OnnxModel,
    transform: ImageTransform,
}

/// What the network gives for one image.
#[derive(Debug, Clone, PartialEq)]
pub struct MsImageOutput {
    /// Position (3) and quaternion (4, not normalised) from the most probable scene's heads.
    pub pose: [f32; 7],
    /// The most probable scene.
    pub scene: usize,
    /// Log-probabilities of the scenes.
    pub scene_log_probs: Vec<f32>,
}

impl TractMsTransformer {
    /// The graph of `net` (sized by `config`) for images preprocessed by `transform`.
    pub fn new(
        net: &MsTransformer,
        config: &MsTransformerConfig,
        transform: ImageTransform,
    ) -> Result<Self, LearnError> {
        let what = Path::new("the MS-Transformer in memory");
        let backbone = Tensors::of_module(net.backbone(), what)?;
        let rest = Tensors::of_module(net, what)?;
        let mut n = crate::tract::net(&backbone, config.backbone, transform.crop);
        let taps = early_taps(&mut n, &[REDUCTION_3_BLOCKS, REDUCTION_4_BLOCKS])?;
        let mut b = Builder {
            g: n.g,
            t: &rest,
            config,
        };
        let desc_t = b.branch("t", &taps[1].name, taps[1].size)?;
        let desc_rot = b.branch("rot", &taps[0].name, taps[0].size)?;
        let out = b.heads(&desc_t, &desc_rot)?;
        // One row per image, as every graph hrapr runs gives.
        let out = b.g.reshape(&out, &[1, 8 * config.num_scenes]);
        let proto = b.g.finish(&[(OUTPUT, &out)]);
        let model = runnable(&proto, what, OUTPUT)?;
        Ok(Self { model, transform })
    }

    /// One preprocessed image (`[3, crop, crop]`, as [`ImageTransform::apply`] gives it)
    /// through the network, on the calling thread.
    pub fn forward(&self, image: &[f32]) -> Result<MsImageOutput, LearnError> {
        let rows = run_one(&self.model, image)?;
        let logits: Vec<f32> = rows.chunks(8).map(|r| r[0]).collect();
        let scene_log_probs = log_softmax(&logits);
        let scene = argmax(&scene_log_probs);
        let mut pose = [0f32; 7];
        pose.copy_from_slice(&rows[8 * scene + 1..8 * scene + 8]);
        Ok(MsImageOutput {
            pose,
            scene,
            scene_log_probs,
        })
    }

    /// Poses and scenes of `frames` (centred crops), in order: one image per core, or with
    /// fewer images than cores each over all cores.
    pub fn predict(
        &self,
        frames: &[DatasetFrame],
        pb: Option<&ProgressBar>,
    ) -> Result<MsPredictions, LearnError> {
        let one = |f: &DatasetFrame| {
            let image = load_rgb(f)?;
            let out = self
                .forward(&self.transform.apply(&image, None))
                .map_err(|e| LearnError::file(&f.image, e.to_string()))?;
            if let Some(pb) = pb {
                pb.inc(1);
            }
            Ok(out)
        };
        let outputs: Vec<MsImageOutput> = per_core(frames, one)?;
        let mut out = MsPredictions::with_capacity(frames.len());
        for o in outputs {
            out.push(&o.pose, o.scene, o.scene_log_probs[o.scene]);
        }
        Ok(out)
    }
}

/// `x − max − ln Σ exp(x − max)`, as burn's `log_softmax`.
fn log_softmax(x: &[f32]) -> Vec<f32> {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = x.iter().map(|&v| (v - max).exp()).sum();
    let log_sum = sum.ln();
    x.iter().map(|&v| v - max - log_sum).collect()
}

/// Appends the transformers and heads to the backbone's graph, reading the weights by the
/// names burn's module tree gives them.
struct Builder<'a> {
    g: GraphBuilder,
    t: &'a Tensors,
    config: &'a MsTransformerConfig,
}

impl Builder<'_> {
    fn d(&self) -> usize {
        self.config.hidden_dim
    }

    /// `x · W + b` of the burn `Linear` named `p` (`W` is `[in, out]` there).
    fn linear(&mut self, x: &str, p: &str) -> Result<String, LearnError> {
        let (dims, w) = self.t.get(&format!("{p}.weight"))?;
        let (_, b) = self.t.get(&format!("{p}.bias"))?;
        Ok(self.g.linear(x, dims[0], dims[1], w, Some(b)))
    }

    fn layer_norm(&mut self, x: &str, p: &str) -> Result<String, LearnError> {
        let (_, gamma) = self.t.get(&format!("{p}.gamma"))?;
        let (_, beta) = self.t.get(&format!("{p}.beta"))?;
        Ok(self.g.layer_norm(x, gamma, beta, LAYER_NORM_EPS))
    }

    /// PyTorch's packed multi-head attention `p` of `query [lq, d]` over `key`, `value`
    /// `[lk, d]`: `[lq, d]`.
    fn attention(
        &mut self,
        p: &str,
        (query, key, value): (&str, &str, &str),
        (lq, lk): (usize, usize),
    ) -> Result<String, LearnError> {
        let d = self.d();
        let h = self.config.nhead;
        let dh = d / h;
        let (_, w) = self.t.get(&format!("{p}.in_proj_weight"))?;
        let (_, b) = self.t.get(&format!("{p}.in_proj_bias"))?;
        // Rows i·d..(i+1)·d of the packed `[3d, d]` (out × in) weight, as `[in, out]`.
        let project = |g: &mut GraphBuilder, x: &str, i: usize| {
            let mut wt = vec![0f32; d * d];
            for o in 0..d {
                for k in 0..d {
                    wt[k * d + o] = w[(i * d + o) * d + k];
                }
            }
            g.linear(x, d, d, wt, Some(b[i * d..(i + 1) * d].to_vec()))
        };
        // The query scaled after its bias, as burn's and PyTorch's.
        let q = project(&mut self.g, query, 0);
        let scale = self
            .g
            .constant(&[], vec![(1.0 / (dh as f64).sqrt()) as f32]);
        let q = self.g.binary("Mul", &q, &scale);
        let q = self.g.reshape(&q, &[lq, h, dh]);
        let q = self.g.transpose(&q, &[1, 0, 2]);
        let k = project(&mut self.g, key, 1);
        let k = self.g.reshape(&k, &[lk, h, dh]);
        let k = self.g.transpose(&k, &[1, 2, 0]);
        let v = project(&mut self.g, value, 2);
        let v = self.g.reshape(&v, &[lk, h, dh]);
        let v = self.g.transpose(&v, &[1, 0, 2]);
        let scores = self.g.matmul(&q, &k);
        let weights = self.g.softmax(&scores);
        let context = self.g.matmul(&weights, &v);
        let context = self.g.transpose(&context, &[1, 0, 2]);
        let context = self.g.reshape(&context, &[lq, d]);
        self.linear(&context, &format!("{p}.out_proj"))
    }

    /// `linear1 → GELU → linear2` of layer `p`.
    fn feed_forward(&mut self, x: &str, p: &str) -> Result<String, LearnError> {
        let x = self.linear(x, &format!("{p}.linear1"))?;
        let x = self.g.gelu(&x);
        self.linear(&x, &format!("{p}.linear2"))
    }

    /// A pre-norm encoder layer on `src [l, d]`.
    fn encoder_layer(
        &mut self,
        p: &str,
        src: &str,
        pos: &str,
        l: usize,
    ) -> Result<String, LearnError> {
        let src2 = self.layer_norm(src, &format!("{p}.norm1"))?;
        let qk = self.g.binary("Add", &src2, pos);
        let attended = self.attention(&format!("{p}.self_attn"), (&qk, &qk, &src2), (l, l))?;
        let src = self.g.binary("Add", src, &attended);
        let src2 = self.layer_norm(&src, &format!("{p}.norm2"))?;
        let ff = self.feed_forward(&src2, p)?;
        Ok(self.g.binary("Add", &src, &ff))
    }

    /// A pre-norm decoder layer on `tgt [s, d]` over `memory [l, d]` (`keys`: memory + pos).
    fn decoder_layer(
        &mut self,
        p: &str,
        tgt: &str,
        (memory, keys): (&str, &str),
        query_pos: &str,
        (s, l): (usize, usize),
    ) -> Result<String, LearnError> {
        let tgt2 = self.layer_norm(tgt, &format!("{p}.norm1"))?;
        let qk = self.g.binary("Add", &tgt2, query_pos);
        let attended = self.attention(&format!("{p}.self_attn"), (&qk, &qk, &tgt2), (s, s))?;
        let tgt = self.g.binary("Add", tgt, &attended);
        let tgt2 = self.layer_norm(&tgt, &format!("{p}.norm2"))?;
        let q = self.g.binary("Add", &tgt2, query_pos);
        let attended =
            self.attention(&format!("{p}.multihead_attn"), (&q, keys, memory), (s, l))?;
        let tgt = self.g.binary("Add", &tgt, &attended);
        let tgt2 = self.layer_norm(&tgt, &format!("{p}.norm3"))?;
        let ff = self.feed_forward(&tgt2, p)?;
        Ok(self.g.binary("Add", &tgt, &ff))
    }

    /// One branch (`t`: position, over `reduction_4`; `rot`: orientation, over
    /// `reduction_3`) on the `size × size` map `map`: its decoder's output `[S, d]`.
    fn branch(&mut self, which: &str, map: &str, size: usize) -> Result<String, LearnError> {
        let d = self.d();
        let l = size * size;
        let s = self.config.num_scenes;
        let (dims, w) = self.t.get(&format!("input_proj_{which}.weight"))?;
        let (_, b) = self.t.get(&format!("input_proj_{which}.bias"))?;
        let x = self.g.conv(
            map,
            &[dims[0], dims[1], dims[2], dims[3]],
            w,
            Some(b),
            1,
            [0; 4],
            1,
        );
        let x = self.g.reshape(&x, &[d, l]);
        let src = self.g.transpose(&x, &[1, 0]);
        let pos = self.position_tokens(size)?;
        let pos = self.g.constant(&[l, d], pos);
        let p = format!("transformer_{which}");
        let [encoders, decoders] = match which {
            "t" => self.config.t_layers,
            _ => self.config.rot_layers,
        };
        let mut memory = src;
        for i in 0..encoders {
            memory = self.encoder_layer(&format!("{p}.encoder.layers.{i}"), &memory, &pos, l)?;
        }
        let memory = self.layer_norm(&memory, &format!("{p}.encoder.norm"))?;
        let keys = self.g.binary("Add", &memory, &pos);
        let (_, queries) = self.t.get(&format!("query_embed_{which}.weight"))?;
        let query_pos = self.g.constant(&[s, d], queries);
        let mut tgt = self.g.constant(&[s, d], vec![0.0; s * d]);
        for i in 0..decoders {
            tgt = self.decoder_layer(
                &format!("{p}.decoder.layers.{i}"),
                &tgt,
                (&memory, &keys),
                &query_pos,
                (s, l),
            )?;
        }
        self.layer_norm(&tgt, &format!("{p}.decoder.norm"))
    }

    /// DETR's learned embedding of a `size × size` map, token `y·size + x` =
    /// `[col_embed[x], row_embed[y]]`: `[size², d]` row-major.
    fn position_tokens(&self, size: usize) -> Result<Vec<f32>, LearnError> {
        let (dims, cols) = self.t.get("position_embedding.col_embed.weight")?;
        let (_, rows) = self.t.get("position_embedding.row_embed.weight")?;
        let f = dims[1];
        if size > dims[0] {
            return Err(LearnError::Run(format!(
                "MS-Transformer's position embedding covers maps up to {0}×{0}; a map of these \
                 images is {size}×{size} (images up to {1}×{1} pixels)",
                dims[0],
                8 * dims[0]
            )));
        }
        let mut out = Vec::with_capacity(size * size * 2 * f);
        for y in 0..size {
            for x in 0..size {
                out.extend_from_slice(&cols[x * f..(x + 1) * f]);
                out.extend_from_slice(&rows[y * f..(y + 1) * f]);
            }
        }
        Ok(out)
    }

    /// The scene logits and every scene's heads on its own decoder output: `[S, 8]`.
    fn heads(&mut self, desc_t: &str, desc_rot: &str) -> Result<String, LearnError> {
        let both = self.g.concat(&[desc_t, desc_rot], 1);
        let logits = self.linear(&both, "scene_embed")?;
        let t = self.head("t", desc_t, 3)?;
        let rot = self.head("rot", desc_rot, 4)?;
        Ok(self.g.concat(&[&logits, &t, &rot], 1))
    }

    /// `fc_h → GELU → fc_o` of the `which` heads on `x [S, d]`: row `j` through scene `j`'s
    /// heads (or the shared pair), `[S, out]`.
    fn head(&mut self, which: &str, x: &str, out: usize) -> Result<String, LearnError> {
        let s = self.config.num_scenes;
        let d = self.d();
        let p = |j: usize, layer: &str, what: &str| {
            format!("regressor_head_{which}.{j}.{layer}.{what}")
        };
        if self.config.heads == Heads::Shared {
            let h = self.linear(x, &format!("regressor_head_{which}.0.fc_h"))?;
            let h = self.g.gelu(&h);
            return self.linear(&h, &format!("regressor_head_{which}.0.fc_o"));
        }
        let stacked = |t: &Tensors, layer: &str, what: &str| -> Result<Vec<f32>, LearnError> {
            let mut all = Vec::new();
            for j in 0..s {
                all.extend(t.get(&p(j, layer, what))?.1);
            }
            Ok(all)
        };
        let fc_h = stacked(self.t, "fc_h", "weight")?;
        let hidden = fc_h.len() / (s * d);
        let w_h = self.g.constant(&[s, d, hidden], fc_h);
        let b_h = self
            .g
            .constant(&[s, 1, hidden], stacked(self.t, "fc_h", "bias")?);
        let w_o = self
            .g
            .constant(&[s, hidden, out], stacked(self.t, "fc_o", "weight")?);
        let b_o = self
            .g
            .constant(&[s, 1, out], stacked(self.t, "fc_o", "bias")?);
        let x = self.g.reshape(x, &[s, 1, d]);
        let h = self.g.matmul(&x, &w_h);
        let h = self.g.binary("Add", &h, &b_h);
        let h = self.g.gelu(&h);
        let y = self.g.matmul(&h, &w_o);
        let y = self.g.binary("Add", &y, &b_o);
        Ok(self.g.reshape(&y, &[s, out]))
    }
}

#[cfg(test)]
mod tests {
    use super::log_softmax;
    use crate::mstransformer::argmax;

    #[test]
    fn log_softmax_normalises_and_keeps_the_order() {
        let lp = log_softmax(&[1.0, 3.0, 2.0, 3.0]);
        let total: f32 = lp.iter().map(|v| v.exp()).sum();
        assert!((total - 1.0).abs() < 1e-6);
        assert!((lp[1] - lp[0] - 2.0).abs() < 1e-6);
        // Ties go to the first, as the burn network's choice.
        assert_eq!(argmax(&lp), 1);
    }
}
