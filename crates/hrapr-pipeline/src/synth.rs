//! `hrapr synth`: a procedural relocalisation dataset in a real dataset's layout.

use crate::util::{progress, Record};
use anyhow::{bail, Result};
use clap::Args;
use hrapr_synth::generate::{generate, OutputLayout, SynthConfig};
use hrapr_synth::scene::SceneKind;
use hrapr_synth::trajectory::{Coverage, NEAR_LEAVING_FAR};
use std::path::{Path, PathBuf};

/// Arguments of `hrapr synth`.
#[derive(Args, Debug, Clone, serde::Serialize)]
pub struct SynthArgs {
    /// Scene: `room` (7Scenes-sized, 7Scenes layout), `street` (Cambridge-sized, Cambridge
    /// layout), one of the indoor scenes `chess`, `fire`, `kitchen`, `stairs`, or several:
    /// `indoor` (those four) or a comma-separated list, written as one dataset folder per scene
    /// inside --out (`OUT/chess/seq-01/…`, as 7Scenes is distributed; scene i gets seed + i).
    #[arg(long, value_parser = parse_scenes)]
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
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_coverage: Option<[Coverage; 3]>,
    /// Image size WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = crate::util::parse_wxh)]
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

/// The scenes `--scene` names, serialised as given (so that records of single-scene runs stay
/// as they were).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Scenes {
    /// What was given.
    pub text: String,
    /// The scenes, in the order given.
    pub kinds: Vec<SceneKind>,
}

impl serde::Serialize for Scenes {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.text)
    }
}

impl Scenes {
    /// One scene.
    pub fn one(kind: SceneKind) -> Self {
        Scenes {
            text: kind.name().into(),
            kinds: vec![kind],
        }
    }

    /// The four indoor scenes (`--scene indoor`).
    pub fn indoor() -> Self {
        Scenes {
            text: "indoor".into(),
            kinds: SceneKind::MULTI.to_vec(),
        }
    }

    /// Whether several scenes (one folder each) are written.
    pub fn is_multi(&self) -> bool {
        self.kinds.len() > 1 || self.text == "indoor"
    }
}

fn parse_scenes(s: &str) -> Result<Scenes, String> {
    let kinds = if s == "indoor" {
        SceneKind::MULTI.to_vec()
    } else {
        s.split(',')
            .map(|n| n.trim().parse::<SceneKind>())
            .collect::<Result<Vec<_>, _>>()?
    };
    let mut seen = std::collections::HashSet::new();
    if let Some(k) = kinds.iter().find(|k| !seen.insert(**k)) {
        return Err(format!("scene `{}` is given twice", k.name()));
    }
    Ok(Scenes {
        text: s.into(),
        kinds,
    })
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

/// What `hrapr synth` generates besides the scene: sizes, seed and layout.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SynthSettings {
    /// Training frames per scene.
    pub train_frames: usize,
    /// Test frames per scene.
    pub test_frames: usize,
    /// The test sequences' roles [default: the scene's].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_coverage: Option<[Coverage; 3]>,
    /// Image size (W, H).
    pub size: (u32, u32),
    /// Seed (of the first scene; the next ones count up).
    pub seed: u64,
    /// 2×2 supersampling.
    pub antialias: bool,
    /// Output layout [default: the scene's].
    pub layout: Option<OutputLayout>,
}

impl Default for SynthSettings {
    /// 7-Scenes' size: 1000 training and 300 test frames of 320 × 240, seed 0, each scene's
    /// own test sequences and layout.
    fn default() -> Self {
        Self {
            train_frames: 1000,
            test_frames: 300,
            test_coverage: None,
            size: (320, 240),
            seed: 0,
            antialias: false,
            layout: None,
        }
    }
}

impl SynthSettings {
    /// The generator's configuration of `scene` at `seed`.
    fn config(&self, scene: SceneKind, seed: u64) -> SynthConfig {
        let mut cfg = SynthConfig::new(scene, self.train_frames, self.test_frames, seed);
        (cfg.width, cfg.height) = self.size;
        cfg.antialias = self.antialias;
        if let Some(l) = self.layout {
            cfg.layout = l;
        }
        if let Some(c) = self.test_coverage {
            cfg.test_coverage = c;
        }
        cfg
    }
}

impl SynthArgs {
    /// The settings the flags give.
    pub fn settings(&self) -> SynthSettings {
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

/// What a generated dataset's record keeps (as `hrapr synth`'s flags name it).
#[derive(serde::Serialize)]
struct SynthRecord<'a> {
    scene: &'a Scenes,
    out: &'a Path,
    #[serde(flatten)]
    settings: SynthSettings,
}

/// Runs `hrapr synth`.
pub fn run(a: SynthArgs) -> Result<()> {
    synthesize(&a.scene, &a.settings(), &a.out, a.overwrite)?;
    if let Some(dir) = &a.preview {
        for (kind, folder) in scene_folders(&a.scene, &a.out) {
            let preview = if a.scene.is_multi() {
                dir.join(kind.name())
            } else {
                dir.clone()
            };
            let ds = hrapr_io::dataset::Dataset::open(&folder)?;
            let title = format!("synthetic {}", kind.name());
            hrapr_synth::preview::write_previews(&ds, &preview, &title)?;
            tracing::info!(
                "wrote {}/contact_sheet.png and trajectories.png/.svg",
                preview.display()
            );
        }
    }
    Ok(())
}

/// Each scene's folder: `out` itself for one scene, `out/<scene>` for several.
fn scene_folders(scenes: &Scenes, out: &Path) -> Vec<(SceneKind, PathBuf)> {
    if scenes.is_multi() {
        scenes
            .kinds
            .iter()
            .map(|k| (*k, out.join(k.name())))
            .collect()
    } else {
        vec![(scenes.kinds[0], out.to_path_buf())]
    }
}

/// Generates `scenes` as `s` says into `out` (one folder per scene when there are several,
/// seeds counting up from `s.seed`); a dataset already there of the same settings is reused
/// unless `overwrite`.
pub fn synthesize(scenes: &Scenes, s: &SynthSettings, out: &Path, overwrite: bool) -> Result<()> {
    if !scenes.is_multi() {
        return write_one(scenes, s, out, overwrite);
    }
    let recorded = SynthRecord {
        scene: scenes,
        out,
        settings: *s,
    };
    let record = Record::inside(out, "synth", &recorded, &[])?;
    let folders = scene_folders(scenes, out);
    let markers: Vec<PathBuf> = folders
        .iter()
        .map(|(_, f)| f.join(hrapr_io::dataset::SCENE_FILE))
        .collect();
    let marker_refs: Vec<&Path> = markers.iter().map(|m| m.as_path()).collect();
    if record.reuse(&marker_refs, overwrite) {
        return Ok(());
    }
    if out.exists() {
        let foreign = std::fs::read_dir(out)?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .find(|p| {
                !p.join(hrapr_io::dataset::SCENE_FILE).exists() && !hrapr_io::record::is_record(p)
            });
        if let Some(p) = foreign {
            bail!(
                "{} holds {}, which is not a generated scene: refusing to write into it",
                out.display(),
                p.display()
            );
        }
    }
    for (i, (kind, folder)) in folders.iter().enumerate() {
        let one = SynthSettings {
            seed: s.seed + i as u64,
            ..*s
        };
        write_one(&Scenes::one(*kind), &one, folder, true)?;
    }
    record.done()
}

/// Writes the dataset of one scene into `out`.
fn write_one(scenes: &Scenes, s: &SynthSettings, out: &Path, overwrite: bool) -> Result<()> {
    let scene = scenes.kinds[0];
    let cfg = s.config(scene, s.seed);
    // The record names the test sequences whenever they are not the indoor three, so that a
    // dataset written under another default is not reused.
    let recorded = SynthRecord {
        scene: scenes,
        out,
        settings: SynthSettings {
            test_coverage: (cfg.test_coverage != NEAR_LEAVING_FAR).then_some(cfg.test_coverage),
            ..*s
        },
    };
    let marker = out.join(hrapr_io::dataset::SCENE_FILE);
    let record = Record::inside(out, "synth", &recorded, &[])?;
    if record.reuse(&[&marker], overwrite) {
        return Ok(());
    }
    if out.exists() && !marker.exists() && std::fs::read_dir(out)?.next().is_some() {
        bail!("{} is not empty and holds no generated dataset (scene.json): refusing to write into it", out.display());
    }
    let pb = progress((cfg.train_frames + cfg.test_frames) as u64, "rendering");
    let t = std::time::Instant::now();
    // Into a folder beside `out` that replaces it when whole: a killed run leaves no
    // half-generated dataset (and the next run removes the temporary folder).
    let (mut labels, mut failure) = (Vec::new(), None);
    let written = hrapr_io::atomic::write_dir_atomically(out, |tmp| {
        match generate(&cfg, tmp, &|| pb.inc(1)) {
            Ok(l) => {
                labels = l;
                Ok(())
            }
            Err(e) => {
                let message = e.to_string();
                failure = Some(e);
                Err(hrapr_io::FormatError::file(tmp, message))
            }
        }
    });
    if let Some(e) = failure {
        return Err(e.into());
    }
    written?;
    pb.finish_and_clear();
    let near = labels.iter().filter(|l| l.near).count();
    tracing::info!(
        "wrote {} ({} train + {} test frames at {}x{}, {near} test frames near the training views) in {:.1} s",
        out.display(),
        cfg.train_frames,
        cfg.test_frames,
        cfg.width,
        cfg.height,
        t.elapsed().as_secs_f64()
    );
    record.done()
}

#[cfg(test)]
mod tests {
    use super::*;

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
