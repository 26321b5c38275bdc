//! `hrapr import`: the flags of a checkpoint import.

use crate::arg_enums::{parser, BackboneFlag, HeadsFlag};
use clap::Args;
use hrapr_pipeline::mstransformer::{import, EfficientNetKind, Heads, ImportSettings};
use std::path::PathBuf;

/// Arguments of `hrapr import`.
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// The APR of the checkpoint (only `mstransformer` today).
    #[arg(long, value_parser = ["mstransformer"])]
    pub apr: String,
    /// The authors' checkpoint: a `.pth` state_dict of MSTransPoseNet or EMSTransPoseNet (or a
    /// `.safetensors` with their names).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The scenes in the checkpoint's order, comma-separated (the authors number the scenes of
    /// their labels file alphabetically: chess,fire,heads,office,pumpkin,redkitchen,stairs for
    /// 7Scenes).
    #[arg(long, value_delimiter = ',', required = true)]
    pub scenes: Vec<String>,
    /// `shared` (EMSTransPoseNet, their released checkpoints) or `per-scene` (MSTransPoseNet).
    #[arg(long, value_parser = parser::<HeadsFlag, Heads>(), default_value = "shared")]
    pub heads: Heads,
    /// The backbone the checkpoint holds (theirs: b0).
    #[arg(long, value_parser = parser::<BackboneFlag, EfficientNetKind>(), default_value = "b0")]
    pub backbone: EfficientNetKind,
    /// Shorter image side after resizing (theirs: 256).
    #[arg(long, default_value_t = ImportSettings::default().resize)]
    pub resize: u32,
    /// Side of the centred crop (theirs: 224).
    #[arg(long, default_value_t = ImportSettings::default().crop)]
    pub crop: u32,
    /// Output model folder, for `hrapr predict --model`.
    #[arg(long)]
    pub out: PathBuf,
    /// Redo when the folder exists.
    #[arg(long)]
    pub overwrite: bool,
}

impl ImportArgs {
    /// The settings the flags ask for.
    fn settings(&self) -> ImportSettings {
        ImportSettings {
            heads: self.heads,
            backbone: self.backbone,
            resize: self.resize,
            crop: self.crop,
            ..ImportSettings::authors(self.scenes.clone())
        }
    }
}

/// Runs `hrapr import`.
pub fn run(a: ImportArgs) -> anyhow::Result<()> {
    if a.crop > a.resize {
        anyhow::bail!("--crop {} is larger than --resize {}", a.crop, a.resize);
    }
    import(&a.settings(), &a.checkpoint, &a.out, a.overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// The flags left out are the authors' settings.
    #[test]
    fn the_flags_defaults_are_the_authors() {
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            import: ImportArgs,
        }
        let base = ["hrapr", "--apr", "mstransformer", "--checkpoint", "c.pth"];
        let scenes = [
            "--scenes",
            "chess,fire,heads,office,pumpkin,redkitchen,stairs",
        ];
        let a = Cli::parse_from(base.iter().chain(&scenes).chain(&["--out", "o"])).import;
        assert_eq!(a.settings(), ImportSettings::default());
    }
}
