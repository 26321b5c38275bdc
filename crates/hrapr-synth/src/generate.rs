//! Writing a synthetic dataset in a real dataset's layout.

use crate::render::{depth_image, finish, render, Nuisance, RenderOptions};
use crate::scene::{Scene, SceneKind};
use crate::texture::hash;
use crate::trajectory::{
    near_thresholds, nearest_training, sequence, Coverage, Sequence, NEAR_LEAVING_FAR,
};
use crate::SynthError;
use hrapr_geometry::{Intrinsics, Pose};
use hrapr_io::atomic::write_bytes_atomically;
use hrapr_io::cambridge::write_cambridge_split;
use hrapr_io::pose_file::write_pose_file;
use hrapr_io::seven_scenes::{frame_name, write_frame_pose, write_split_file};
use hrapr_io::{FormatError, PoseList};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;

/// The folder layout to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputLayout {
    /// `seq-XX/frame-XXXXXX.{color,depth}.png` + `.pose.txt`, `TrainSplit.txt`/`TestSplit.txt`.
    #[serde(rename = "7scenes")]
    SevenScenes,
    /// `seqN/frameXXXXX.png` (+ `.depth.png`), `dataset_train.txt`/`dataset_test.txt`.
    Cambridge,
}

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthConfig {
    /// The scene.
    pub scene: SceneKind,
    /// Training frames (over 4 sequences).
    pub train_frames: usize,
    /// Test frames (over the 3 sequences of `test_coverage`).
    pub test_frames: usize,
    /// What test sequences 5, 6 and 7 do relative to the training coverage (defaults:
    /// [`SynthConfig::default_test_coverage`]).
    pub test_coverage: [Coverage; 3],
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Seed of the scene, the trajectories and the noise.
    pub seed: u64,
    /// 2×2 supersampling.
    pub antialias: bool,
    /// Output layout (defaults: 7Scenes for the room, Cambridge for the street).
    pub layout: OutputLayout,
}

impl SynthConfig {
    /// Refuses an image under 8 × 8, a test sequence with the training coverage, fewer than 4
    /// training frames (4 sequences) or 3 test frames (3 sequences).
    pub fn validate(&self) -> Result<(), SynthError> {
        if self.width < 8 || self.height < 8 {
            return Err(SynthError::Config(format!(
                "image size {}x{} is too small (at least 8x8)",
                self.width, self.height
            )));
        }
        if let Some(c) = self.test_coverage.iter().find(|c| **c == Coverage::Train) {
            return Err(SynthError::Config(format!(
                "a test sequence cannot have the coverage `{}`",
                c.name()
            )));
        }
        if self.train_frames < 4 || self.test_frames < 3 {
            return Err(SynthError::Config(
                "need at least 4 training frames (4 sequences) and 3 test frames (3 sequences)"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Defaults for a scene: 320×240, the scene's natural layout.
    pub fn new(scene: SceneKind, train_frames: usize, test_frames: usize, seed: u64) -> Self {
        let layout = if scene.is_indoor() {
            OutputLayout::SevenScenes
        } else {
            OutputLayout::Cambridge
        };
        Self {
            scene,
            train_frames,
            test_frames,
            test_coverage: Self::default_test_coverage(scene),
            width: 320,
            height: 240,
            seed,
            antialias: false,
            layout,
        }
    }

    /// The test sequences of a scene by default. Indoors one near the training views, one
    /// leaving them and one far from them, so that the score has good and bad predictions to
    /// tell apart. On the street two walks along the training walks and one leaving them, as
    /// Cambridge Landmarks' test sequences are recorded along its training routes.
    ///
    /// ```
    /// use hrapr_synth::{generate::SynthConfig, scene::SceneKind, trajectory::Coverage::*};
    /// assert_eq!(SynthConfig::default_test_coverage(SceneKind::Room), [Near, Leaving, Far]);
    /// assert_eq!(SynthConfig::default_test_coverage(SceneKind::Street), [Near, Near, Leaving]);
    /// ```
    pub fn default_test_coverage(scene: SceneKind) -> [Coverage; 3] {
        if scene.is_indoor() {
            NEAR_LEAVING_FAR
        } else {
            [Coverage::Near, Coverage::Near, Coverage::Leaving]
        }
    }

    /// The intrinsics of the generated images.
    pub fn intrinsics(&self) -> Intrinsics {
        if self.scene.is_indoor() {
            Intrinsics::seven_scenes_like(self.width, self.height)
        } else {
            Intrinsics::cambridge_like(self.width, self.height)
        }
    }
}

/// A test frame's relation to the training coverage.
#[derive(Debug, Clone, Serialize)]
pub struct TestLabel {
    /// Image name.
    pub name: String,
    /// Its sequence's role.
    pub coverage: Coverage,
    /// Within the near thresholds of some training frame.
    pub near: bool,
    /// Distance to the nearest training frame within the angle threshold (metres).
    pub nearest_train_m: Option<f64>,
}

/// One frame to render.
struct Job {
    name: String,
    pose: Pose,
    nuisance: Nuisance,
}

fn unit(seed: u32, k: u32) -> f32 {
    (hash(seed ^ hash(k.wrapping_add(0x632b_e5ab))) >> 8) as f32 / (1u32 << 24) as f32
}

/// Per-sequence camera effects: mild for training, stronger for test sequences; motion blur
/// from each frame's own motion.
fn nuisances(seq: &Sequence, k: &Intrinsics, seed: u64) -> Vec<Nuisance> {
    let sd = hash(seed as u32 ^ hash(seq.number.wrapping_mul(0x27d4_eb2d)));
    let strong = seq.coverage != Coverage::Train;
    let spread = if strong { 0.3 } else { 0.1 };
    let exposure = 1.0 + spread * (2.0 * unit(sd, 1) - 1.0);
    let wb = [0, 1, 2].map(|c| 1.0 + spread * 0.4 * (2.0 * unit(sd, 2 + c) - 1.0));
    let sigma = if strong {
        0.012 + 0.01 * unit(sd, 6)
    } else {
        0.006
    };
    (0..seq.poses.len())
        .map(|i| {
            let next = seq.poses[(i + 1).min(seq.poses.len() - 1)];
            let here = seq.poses[i];
            // Image motion of a point 2 m ahead between this frame and the next.
            let ahead = here.camera_to_world(&nalgebra::Point3::new(0.0, 0.0, 2.0));
            let blur = match k.project(&next.world_to_camera(&ahead)) {
                Some((u, v)) => [
                    ((u - k.cx) * 0.15).clamp(-4.0, 4.0) as f32,
                    ((v - k.cy) * 0.15).clamp(-4.0, 4.0) as f32,
                ],
                None => [0.0; 2],
            };
            Nuisance {
                exposure,
                white_balance: wb,
                noise_sigma: sigma,
                blur_px: blur,
                noise_seed: hash(sd ^ i as u32),
            }
        })
        .collect()
}

/// The sequences of a configuration.
pub fn plan(cfg: &SynthConfig, scene: &Scene) -> Vec<Sequence> {
    let split =
        |n: usize, parts: usize| (0..parts).map(move |p| n / parts + usize::from(p < n % parts));
    let mut seqs = Vec::new();
    for (i, n) in split(cfg.train_frames, 4).enumerate() {
        seqs.push(sequence(
            cfg.scene,
            scene.walkable,
            Coverage::Train,
            i as u32 + 1,
            n,
            cfg.seed,
        ));
    }
    for (i, (n, c)) in split(cfg.test_frames, 3).zip(cfg.test_coverage).enumerate() {
        seqs.push(sequence(
            cfg.scene,
            scene.walkable,
            c,
            i as u32 + 5,
            n,
            cfg.seed,
        ));
    }
    seqs.retain(|s| !s.poses.is_empty());
    seqs
}

fn name_of(layout: OutputLayout, seq: u32, frame: usize) -> String {
    match layout {
        OutputLayout::SevenScenes => frame_name(seq, frame as u32),
        OutputLayout::Cambridge => format!("seq{seq}/frame{:05}.png", frame + 1),
    }
}

fn png_bytes<P: image::PixelWithColorType, C: std::ops::Deref<Target = [P::Subpixel]>>(
    img: &image::ImageBuffer<P, C>,
) -> Result<Vec<u8>, image::ImageError>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)?;
    Ok(out.into_inner())
}

/// Generates the dataset into `out`, calling `tick` once per rendered frame. Same
/// configuration → byte-identical files.
pub fn generate(
    cfg: &SynthConfig,
    out: &Path,
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<TestLabel>, SynthError> {
    cfg.validate()?;
    let scene = Scene::build(cfg.scene, cfg.seed);
    let k = cfg.intrinsics();
    let seqs = plan(cfg, &scene);
    let mut jobs = Vec::new();
    let (mut train, mut test) = (PoseList::new(), PoseList::new());
    for s in &seqs {
        for (i, (p, n)) in s.poses.iter().zip(nuisances(s, &k, cfg.seed)).enumerate() {
            let name = name_of(cfg.layout, s.number, i);
            let list = if s.coverage == Coverage::Train {
                &mut train
            } else {
                &mut test
            };
            list.push(name.clone(), *p)
                .expect("names are unique by construction");
            jobs.push(Job {
                name,
                pose: *p,
                nuisance: n,
            });
        }
    }
    render_frames(&scene, &k, cfg, &jobs, out, tick)?;
    let train_poses: Vec<Pose> = train.iter().map(|e| e.pose).collect();
    let (near_m, near_deg) = near_thresholds(cfg.scene);
    let mut labels = Vec::new();
    for s in seqs.iter().filter(|s| s.coverage != Coverage::Train) {
        for (i, p) in s.poses.iter().enumerate() {
            let nearest = nearest_training(p, &train_poses, near_deg).map(|n| n.0);
            labels.push(TestLabel {
                name: name_of(cfg.layout, s.number, i),
                coverage: s.coverage,
                near: nearest.is_some_and(|d| d <= near_m),
                nearest_train_m: nearest,
            });
        }
    }
    write_splits(cfg, &seqs, &train, &test, out)?;
    let meta = scene_json(cfg, &k, &seqs, &labels);
    let text = serde_json::to_string_pretty(&meta).expect("serialisable");
    write_bytes_atomically(&out.join(hrapr_io::dataset::SCENE_FILE), text)?;
    Ok(labels)
}

/// Renders and writes every frame (colour, depth and, in the 7-Scenes layout, its pose
/// file), in parallel.
fn render_frames(
    scene: &Scene,
    k: &Intrinsics,
    cfg: &SynthConfig,
    jobs: &[Job],
    out: &Path,
    tick: &(dyn Fn() + Sync),
) -> Result<(), SynthError> {
    let opts = RenderOptions {
        antialias: cfg.antialias,
        parallel_rows: false,
    };
    jobs.par_iter().try_for_each(|j| -> Result<(), SynthError> {
        let img = render(scene, &j.pose, k, opts);
        let color = finish(&img, &j.nuisance);
        let depth = depth_image(&img);
        let (color_path, depth_path) = match cfg.layout {
            OutputLayout::SevenScenes => {
                let stem = j.name.trim_end_matches(".color.png");
                write_frame_pose(&out.join(format!("{stem}.pose.txt")), &j.pose)?;
                (out.join(&j.name), out.join(format!("{stem}.depth.png")))
            }
            OutputLayout::Cambridge => (
                out.join(&j.name),
                out.join(&j.name).with_extension("depth.png"),
            ),
        };
        let enc = |p: &Path, e: image::ImageError| {
            FormatError::file(p, format!("PNG encoding failed: {e}"))
        };
        let c = png_bytes(&color).map_err(|e| enc(&color_path, e))?;
        let d = png_bytes(&depth).map_err(|e| enc(&depth_path, e))?;
        write_bytes_atomically(&color_path, &c)?;
        write_bytes_atomically(&depth_path, &d)?;
        tick();
        Ok(())
    })
}

/// The split files of the layout and both ground-truth pose files.
fn write_splits(
    cfg: &SynthConfig,
    seqs: &[Sequence],
    train: &PoseList,
    test: &PoseList,
    out: &Path,
) -> Result<(), SynthError> {
    match cfg.layout {
        OutputLayout::SevenScenes => {
            let nums = |train: bool| {
                seqs.iter()
                    .filter(|s| (s.coverage == Coverage::Train) == train)
                    .map(|s| s.number)
                    .collect::<Vec<_>>()
            };
            write_split_file(&out.join("TrainSplit.txt"), &nums(true))?;
            write_split_file(&out.join("TestSplit.txt"), &nums(false))?;
        }
        OutputLayout::Cambridge => {
            write_cambridge_split(&out.join("dataset_train.txt"), train)?;
            write_cambridge_split(&out.join("dataset_test.txt"), test)?;
        }
    }
    write_pose_file(&out.join("train_gt.txt"), train)?;
    write_pose_file(&out.join("test_gt.txt"), test)?;
    Ok(())
}

/// `scene.json`: what was generated, with every test frame's near/far label.
fn scene_json(
    cfg: &SynthConfig,
    k: &Intrinsics,
    seqs: &[Sequence],
    labels: &[TestLabel],
) -> serde_json::Value {
    let (near_m, near_deg) = near_thresholds(cfg.scene);
    serde_json::json!({
        "generator": "hrapr-synth",
        "format_version": 1,
        "scene": cfg.scene,
        "layout": cfg.layout,
        "seed": cfg.seed,
        "antialias": cfg.antialias,
        "intrinsics": { "width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy },
        "depth": "uint16 millimetres along the optical axis, 0 = invalid",
        "near_thresholds": { "distance_m": near_m, "angle_deg": near_deg },
        "sequences": seqs.iter().map(|s| serde_json::json!({
            "number": s.number, "coverage": s.coverage, "frames": s.poses.len(),
        })).collect::<Vec<_>>(),
        "test_frames": labels,
    })
}

/// The near/far label of every test frame of a generated dataset (from its `scene.json`):
/// `true` when the frame is within the near thresholds of some training frame.
///
/// ```no_run
/// let labels = hrapr_synth::generate::read_test_labels(std::path::Path::new("room")).unwrap();
/// println!("{} of {} test frames are near the training views", labels.values().filter(|n| **n).count(), labels.len());
/// ```
pub fn read_test_labels(
    root: &Path,
) -> Result<std::collections::HashMap<String, bool>, hrapr_io::FormatError> {
    let path = root.join(hrapr_io::dataset::SCENE_FILE);
    let text = std::fs::read_to_string(&path)
        .map_err(|e| hrapr_io::FormatError::file(&path, format!("cannot read: {e}")))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| hrapr_io::FormatError::file(&path, format!("line {}: {e}", e.line())))?;
    let frames = v["test_frames"].as_array().ok_or_else(|| {
        hrapr_io::FormatError::file(
            &path,
            "no `test_frames` list (not generated by hrapr synth?)",
        )
    })?;
    let mut out = std::collections::HashMap::new();
    for (i, f) in frames.iter().enumerate() {
        let (Some(name), Some(near)) = (f["name"].as_str(), f["near"].as_bool()) else {
            return Err(hrapr_io::FormatError::file(
                &path,
                format!("test_frames[{i}]: needs `name` and `near`"),
            ));
        };
        out.insert(name.to_string(), near);
    }
    Ok(out)
}
