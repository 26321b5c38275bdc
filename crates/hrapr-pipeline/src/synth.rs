//! `hrapr synth`: a procedural relocalisation dataset in a real dataset's layout.

use crate::util::{progress, Record};
use anyhow::{bail, Context, Result};
use clap::Args;
use hrapr_synth::generate::{generate, OutputLayout, SynthConfig};
use hrapr_synth::scene::SceneKind;
use std::path::PathBuf;

/// Arguments of `hrapr synth`.
#[derive(Args, Debug, serde::Serialize)]
pub struct SynthArgs {
    /// Scene: `room` (7Scenes-sized, 7Scenes layout) or `street` (Cambridge-sized, Cambridge layout).
    #[arg(long)]
    pub scene: SceneKind,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Training frames (4 sequences).
    #[arg(long, default_value_t = 1000)]
    pub train_frames: usize,
    /// Test frames (3 sequences: near the training views, leaving them, far from them).
    #[arg(long, default_value_t = 300)]
    pub test_frames: usize,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Seed: the same seed gives a byte-identical dataset.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// 2×2 supersampling (4× slower).
    #[arg(long)]
    pub antialias: bool,
    /// Layout: `7scenes` or `cambridge` [default: the scene's own].
    #[arg(long, value_parser = parse_layout)]
    pub layout: Option<OutputLayout>,
    /// Also write a contact sheet and a top-down trajectory plot into this folder.
    #[arg(long)]
    #[serde(skip)]
    pub preview: Option<PathBuf>,
    /// Regenerate when --out already holds a generated dataset.
    #[arg(long)]
    #[serde(skip)]
    pub overwrite: bool,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, got `{s}`"))?;
    let p = |v: &str| {
        v.parse::<u32>()
            .map_err(|_| format!("`{v}` is not a number of pixels"))
    };
    Ok((p(w)?, p(h)?))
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

/// Runs `hrapr synth`.
pub fn run(a: SynthArgs) -> Result<()> {
    let mut cfg = SynthConfig::new(a.scene, a.train_frames, a.test_frames, a.seed);
    (cfg.width, cfg.height) = a.size;
    cfg.antialias = a.antialias;
    if let Some(l) = a.layout {
        cfg.layout = l;
    }
    let marker = a.out.join("scene.json");
    let record = Record::inside(&a.out, "synth", &a, &[])?;
    if !record.reuse(&[&marker], a.overwrite) {
        if a.out.exists() {
            if marker.exists() {
                std::fs::remove_dir_all(&a.out)
                    .with_context(|| format!("removing {}", a.out.display()))?;
            } else if std::fs::read_dir(&a.out)?.next().is_some() {
                bail!("{} is not empty and holds no generated dataset (scene.json): refusing to write into it", a.out.display());
            }
        }
        let pb = progress((cfg.train_frames + cfg.test_frames) as u64, "rendering");
        let t = std::time::Instant::now();
        let labels = generate(&cfg, &a.out, &|| pb.inc(1))?;
        pb.finish_and_clear();
        let near = labels.iter().filter(|l| l.near).count();
        tracing::info!(
            "wrote {} ({} train + {} test frames at {}x{}, {near} test frames near the training views) in {:.1} s",
            a.out.display(),
            cfg.train_frames,
            cfg.test_frames,
            cfg.width,
            cfg.height,
            t.elapsed().as_secs_f64()
        );
        record.done()?;
    }
    if let Some(dir) = &a.preview {
        let ds = hrapr_io::dataset::Dataset::open(&a.out)?;
        let title = match a.scene {
            SceneKind::Room => "synthetic room",
            SceneKind::Street => "synthetic street",
        };
        hrapr_synth::preview::write_previews(&ds, dir, title)?;
        tracing::info!(
            "wrote {}/contact_sheet.png and trajectories.png/.svg",
            dir.display()
        );
    }
    Ok(())
}
