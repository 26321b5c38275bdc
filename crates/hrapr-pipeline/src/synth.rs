//! A procedural relocalisation dataset in a real dataset's layout (`hrapr synth`): one scene,
//! or several in one folder each.

use crate::util::{progress, Record};
use anyhow::{bail, Result};
pub use hrapr_synth::generate::OutputLayout;
use hrapr_synth::generate::{generate, SynthConfig};
use hrapr_synth::scene::SceneKind;
pub use hrapr_synth::trajectory::Coverage;
use hrapr_synth::trajectory::NEAR_LEAVING_FAR;
use std::path::{Path, PathBuf};

/// The scenes to generate, serialised as named (so that records of single-scene runs stay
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

impl std::str::FromStr for Scenes {
    type Err = String;
    /// `indoor` (the four indoor scenes), or scene names separated by commas, each once.
    fn from_str(s: &str) -> Result<Self, String> {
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
    /// Refuses what the generator cannot make: images under 8 × 8, fewer than 4 training or 3
    /// test frames (one per sequence), a test sequence covering the training views.
    pub fn validate(&self) -> Result<()> {
        Ok(self.config(SceneKind::Room, self.seed).validate()?)
    }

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

/// What a generated dataset's record keeps (as `hrapr synth`'s flags name it).
#[derive(serde::Serialize)]
struct SynthRecord<'a> {
    scene: &'a Scenes,
    out: &'a Path,
    #[serde(flatten)]
    settings: SynthSettings,
}

/// A contact sheet and a top-down trajectory plot of each scene generated into `out`, written
/// into `dir` (`dir/<scene>` for several scenes).
pub fn write_previews(scenes: &Scenes, out: &Path, dir: &Path) -> Result<()> {
    for (kind, folder) in scene_folders(scenes, out) {
        let preview = if scenes.is_multi() {
            dir.join(kind.name())
        } else {
            dir.to_path_buf()
        };
        let ds = hrapr_io::dataset::Dataset::open(&folder)?;
        let title = format!("synthetic {}", kind.name());
        hrapr_synth::preview::write_previews(&ds, &preview, &title)?;
        tracing::info!(
            "wrote {}/contact_sheet.png and trajectories.png/.svg",
            preview.display()
        );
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
    s.validate()?;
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
    fn scenes_are_indoor_or_a_list_without_repeats() {
        let s: Scenes = "indoor".parse().unwrap();
        assert!(s.is_multi() && s.kinds == SceneKind::MULTI);
        let s: Scenes = "room".parse().unwrap();
        assert!(!s.is_multi() && s == Scenes::one(SceneKind::Room));
        assert!("chess,fire,chess"
            .parse::<Scenes>()
            .unwrap_err()
            .contains("twice"));
        assert!("attic".parse::<Scenes>().is_err());
    }
}
