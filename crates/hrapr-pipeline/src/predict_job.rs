//! A prediction or extraction (`hrapr predict`, `hrapr extract`) as plain settings, shared by
//! the built-in PoseNet's stages (`learn`) and DFNet's and MS-Transformer's (`dfnet`,
//! `mstransformer`), which `learn` dispatches to.

pub use crate::dataset::DatasetSplit;
use crate::onnx::OnnxIo;
use crate::util::{given, Record};
use anyhow::{bail, Result};
use std::path::PathBuf;

/// Which inference engine runs a trained model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Engine {
    /// tract on the CPU, burn on a GPU.
    #[default]
    Auto,
    /// The network as an ONNX graph run by tract, batch norms folded, one image per core (the
    /// fastest on a CPU; docs/performance.md).
    Tract,
    /// The training backend, in batches.
    Burn,
}

impl Engine {
    /// The engine that runs: `Auto` resolved by `gpu`.
    pub(crate) fn resolve(self, gpu: bool) -> Result<Engine> {
        Ok(match self {
            Engine::Auto if gpu => Engine::Burn,
            Engine::Auto => Engine::Tract,
            Engine::Tract if gpu => {
                bail!("tract runs on the CPU; a run on the GPU needs burn")
            }
            e => e,
        })
    }
}

/// A prediction (`hrapr predict`) or extraction (`hrapr extract`) of a model over a split:
/// which model, which images, where to, and how. The record keeps it whole.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PredictJob {
    /// Trained model folder.
    pub model: Option<PathBuf>,
    /// Or an ONNX graph.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub onnx: Option<PathBuf>,
    /// With `onnx`: how to feed and read the graph.
    #[serde(flatten)]
    pub onnx_io: OnnxIo,
    /// Dataset folder.
    pub dataset: PathBuf,
    /// How to read the dataset.
    #[serde(flatten)]
    pub read: hrapr_io::dataset::DatasetOptions,
    /// Which split.
    pub split: DatasetSplit,
    /// Output file (or folder: an MS-Transformer over every scene).
    pub out: PathBuf,
    /// Predict: also the embeddings, in the same pass.
    pub embeddings: Option<PathBuf>,
    /// Images per batch.
    pub batch: usize,
    /// Run on GPU 0.
    pub gpu: bool,
    /// Inference engine of a trained model.
    pub engine: Engine,
    /// An MS-Transformer's scene of a multi-scene dataset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
}

impl PredictJob {
    /// Images per batch by default.
    pub const BATCH: usize = 16;

    /// `model` over `dataset`'s test split into `out`: 16 images a batch on the CPU's default
    /// engine, the dataset read by default.
    pub fn new(model: PathBuf, dataset: PathBuf, out: PathBuf) -> Self {
        PredictJob {
            model: Some(model),
            onnx: None,
            onnx_io: Default::default(),
            dataset,
            read: Default::default(),
            split: DatasetSplit::Test,
            out,
            embeddings: None,
            batch: Self::BATCH,
            gpu: false,
            engine: Default::default(),
            scene: None,
        }
    }

    /// Checks the job: a model or an ONNX graph (not both), at least one image a batch, an
    /// ONNX graph's embedding output named when embeddings are asked of it, tract on the CPU.
    pub fn validate(&self) -> Result<()> {
        match (&self.model, &self.onnx) {
            (None, None) => bail!("a prediction needs a trained model or an ONNX graph"),
            (Some(_), Some(_)) => {
                bail!("a prediction runs a trained model or an ONNX graph, not both")
            }
            _ => {}
        }
        if self.batch == 0 {
            bail!("a batch holds at least one image");
        }
        if self.onnx.is_some() && self.gpu {
            bail!("an ONNX graph runs on the CPU (tract)");
        }
        if self.embeddings.is_some()
            && self.onnx.is_some()
            && self.onnx_io.embedding_output.is_none()
        {
            bail!("embeddings from an ONNX graph need the name of its embedding output");
        }
        self.engine.resolve(self.gpu).map(|_| ())
    }

    pub(crate) fn record(&self, stage: &str) -> Result<Record> {
        let model = self.onnx.as_ref().or(self.model.as_ref());
        let inputs = given(&[
            ("the model", model.map(PathBuf::as_path)),
            ("the dataset", Some(&self.dataset)),
        ]);
        Record::beside(&self.out, stage, self, &inputs)
    }
}
