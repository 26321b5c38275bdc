//! `hrapr synth`: the flags of the procedural dataset generator.

use clap::Args;
use hrapr_pipeline::synth::{
    synthesize, write_previews, Coverage, OutputLayout, Scenes, SynthSettings,
};
use std::path::PathBuf;

/// Arguments of `hrapr synth`.
#[derive(Args, Debug, Clone)]
pub struct SynthArgs {
    /// Scene: `room` (7Scenes-sized, 7Scenes layout), `street` (Cambridge-sized, Cambridge
    /// layout), one of the indoor scenes `chess`, `fire`, `kitchen`, `stairs`, or several:
    /// `indoor` (those four) or a comma-separated list, written as one dataset folder per scene
    /// inside --out (`OUT/chess/seq-01/…`, as 7Scenes is distributed; scene i gets seed + i).
    #[arg(long, value_parser = str::parse::<Scenes>)]
    pub scene: Scenes,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Training frames (4 sequences).
    #[arg(long, default_value_t = SynthSettings::default().train_frames)]
    pub train_frames: usize,
    /// Test frames (3 sequences, whose roles --test-coverage sets).
    #[arg(long, default_value_t = SynthSettings::default().test_frames)]
    pub test_frames: usize,
    /// What test sequences 5, 6 and 7 do, each `near` (along the training walks), `leaving`
    /// (walking out of them) or `far` (away from them), e.g. `near,near,leaving` [default:
    /// indoors near,leaving,far; on the street near,near,leaving].
    #[arg(long, value_parser = parse_test_coverage)]
    pub test_coverage: Option<[Coverage; 3]>,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = hrapr_pipeline::util::parse_wxh)]
    pub size: (u32, u32),
    /// Seed: the same seed gives a byte-identical dataset.
    #[arg(long, default_value_t = SynthSettings::default().seed)]
    pub seed: u64,
    /// 2×2 supersampling (4× slower).
    #[arg(long)]
    pub antialias: bool,
    /// Layout: `7scenes` or `cambridge` [default: the scene's own].
    #[arg(long, value_parser = parse_layout)]
    pub layout: Option<OutputLayout>,
    /// Also write a contact sheet and a top-down trajectory plot into this folder.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Regenerate when --out already holds a generated dataset.
    #[arg(long)]
    pub overwrite: bool,
}

fn parse_test_coverage(s: &str) -> Result<[Coverage; 3], String> {
    let list = s
        .split(',')
        .map(|c| c.trim().parse::<Coverage>())
        .collect::<Result<Vec<_>, _>>()?;
    <[Coverage; 3]>::try_from(list).map_err(|l| {
        format!(
            "--test-coverage names the 3 test sequences, got {} in `{s}`",
            l.len()
        )
    })
}

fn parse_layout(s: &str) -> Result<OutputLayout, String> {
    match s {
        "7scenes" => Ok(OutputLayout::SevenScenes),
        "cambridge" => Ok(OutputLayout::Cambridge),
        o => Err(format!(
            "unknown layout `{o}` (expected 7scenes or cambridge)"
        )),
    }
}

impl SynthArgs {
    /// The settings the flags ask for.
    fn settings(&self) -> SynthSettings {
        SynthSettings {
            train_frames: self.train_frames,
            test_frames: self.test_frames,
            test_coverage: self.test_coverage,
            size: self.size,
            seed: self.seed,
            antialias: self.antialias,
            layout: self.layout,
        }
    }
}

/// Runs `hrapr synth`.
pub fn run(a: SynthArgs) -> anyhow::Result<()> {
    synthesize(&a.scene, &a.settings(), &a.out, a.overwrite)?;
    match &a.preview {
        Some(dir) => write_previews(&a.scene, &a.out, dir),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flags left out are `SynthSettings::default()`.
    #[test]
    fn the_flags_defaults_are_the_librarys() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            synth: SynthArgs,
        }
        let a = Cli::parse_from(["hrapr", "--scene", "room", "--out", "o"]).synth;
        assert_eq!(a.settings(), SynthSettings::default());
    }

    #[test]
    fn test_coverage_names_three_known_roles() {
        assert_eq!(
            parse_test_coverage("near, near,leaving"),
            Ok([Coverage::Near, Coverage::Near, Coverage::Leaving])
        );
        let err = parse_test_coverage("near,far").unwrap_err();
        assert!(err.contains("got 2"), "{err}");
        let err = parse_test_coverage("near,train,far").unwrap_err();
        assert!(err.contains("`train`"), "{err}");
    }
}
