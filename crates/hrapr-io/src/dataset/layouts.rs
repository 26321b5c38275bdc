//! Each layout's reader: frames with cameras and poses, and the split.

use super::{image_size, read_scene_intrinsics, DatasetFrame, DatasetOptions, Layout};
use crate::cambridge::read_cambridge_split;
use crate::seven_scenes::{colour_camera_pose, read_split_frames, Split, COLOUR_FOCAL_640};
use crate::FormatError;
use hrapr_geometry::{Camera, Intrinsics};
use std::path::{Path, PathBuf};

/// What a layout's reader found.
pub(super) struct Read {
    pub train: Vec<DatasetFrame>,
    pub test: Vec<DatasetFrame>,
    /// The working camera when the layout fixes it (`scene.json`).
    pub working: Option<Intrinsics>,
    pub warnings: Vec<String>,
    /// The sparse points seen by at least two training images.
    pub points: Vec<[f64; 3]>,
}

const TRANSFORMS: [&str; 4] = [
    "transforms.json",
    "transforms_train.json",
    "transforms_test.json",
    "transforms_val.json",
];

/// The layout of a folder, from the files that mark it.
pub(super) fn detect(root: &Path) -> Result<Layout, FormatError> {
    let has = |f: &str| root.join(f).exists();
    if has("TrainSplit.txt") || has("TestSplit.txt") {
        Ok(Layout::SevenScenes)
    } else if has("dataset_train.txt") || has("dataset_test.txt") {
        Ok(Layout::Cambridge)
    } else if TRANSFORMS.iter().any(|f| has(f)) {
        Ok(Layout::Transforms)
    } else if crate::colmap::find_model(root).is_some() {
        Ok(Layout::Colmap)
    } else if has("sensors/records_camera.txt") || has("mapping/sensors/records_camera.txt") {
        Ok(Layout::Kapture)
    } else {
        Err(FormatError::file(
            root,
            "not a dataset folder: expected TrainSplit.txt/TestSplit.txt (7Scenes), \
             dataset_train.txt/dataset_test.txt (Cambridge), transforms*.json (instant-ngp, \
             nerfstudio), a COLMAP model (sparse/0/cameras.txt or .bin) or kapture's sensors/",
        ))
    }
}

/// Reads a folder in `layout`.
pub(super) fn read(
    root: &Path,
    layout: Layout,
    options: &DatasetOptions,
) -> Result<Read, FormatError> {
    let mut read = match layout {
        Layout::SevenScenes => seven_scenes(root)?,
        Layout::Cambridge => cambridge(root)?,
        Layout::Colmap => colmap(root, options)?,
        Layout::Transforms => transforms(root, options)?,
        Layout::Kapture => kapture(root, options)?,
    };
    let mut missing = 0;
    for frames in [&mut read.train, &mut read.test] {
        if let Some(f) = frames.iter().find(|f| !f.image.is_file()) {
            if !options.skip_missing {
                return Err(FormatError::file(
                    &f.image,
                    format!(
                        "image of frame `{}` is missing (--skip-missing leaves such frames out)",
                        f.name
                    ),
                ));
            }
        }
        let before = frames.len();
        frames.retain(|f| f.image.is_file());
        missing += before - frames.len();
    }
    if missing > 0 {
        read.warnings.push(format!(
            "left out {missing} frames whose image files are missing"
        ));
    }
    Ok(read)
}

fn first_image(root: &Path, frames: &[&[DatasetFrame]]) -> Result<PathBuf, FormatError> {
    frames
        .iter()
        .flat_map(|f| f.iter())
        .map(|f| f.image.clone())
        .find(|p| p.is_file())
        .ok_or_else(|| FormatError::file(root, "dataset has no frames with an image"))
}

fn seven_scenes(root: &Path) -> Result<Read, FormatError> {
    let scene = read_scene_intrinsics(root)?;
    let frames = |s: Split| -> Result<Vec<DatasetFrame>, FormatError> {
        Ok(read_split_frames(root, s)?
            .into_iter()
            .map(|f| DatasetFrame {
                name: f.name,
                // Real 7Scenes depth is the raw depth camera's, not registered to the colour
                // image: only scene.json's (synthetic) depth is used.
                depth: (scene.is_some() && f.depth.exists()).then_some(f.depth),
                image: f.color,
                // Real 7Scenes poses are the depth camera's: move them to the colour camera.
                pose: if scene.is_some() {
                    f.pose
                } else {
                    colour_camera_pose(&f.pose)
                },
                camera: Camera::pinhole(Intrinsics::seven_scenes_like(1, 1)),
            })
            .collect())
    };
    let (mut train, mut test) = (frames(Split::Train)?, frames(Split::Test)?);
    let camera = match scene {
        Some(k) => Camera::pinhole(k),
        None => {
            let (w, h) = image_size(&first_image(root, &[&train, &test])?)?;
            let f = COLOUR_FOCAL_640 * w as f64 / 640.0;
            Camera::pinhole(Intrinsics {
                fx: f,
                fy: f,
                ..Intrinsics::seven_scenes_like(w, h)
            })
        }
    };
    for f in train.iter_mut().chain(test.iter_mut()) {
        f.camera = camera;
    }
    Ok(Read {
        train,
        test,
        working: scene,
        warnings: Vec::new(),
        points: Vec::new(),
    })
}

fn cambridge(root: &Path) -> Result<Read, FormatError> {
    let scene = read_scene_intrinsics(root)?;
    let split = |file: &str| -> Result<Vec<DatasetFrame>, FormatError> {
        let path = root.join(file);
        Ok(read_cambridge_split(&path)?
            .iter()
            .map(|e| {
                let image = root.join(&e.name);
                let depth = image.with_extension("depth.png");
                DatasetFrame {
                    name: e.name.clone(),
                    depth: depth.exists().then_some(depth),
                    image,
                    pose: e.pose,
                    camera: Camera::pinhole(Intrinsics::cambridge_like(1, 1)),
                }
            })
            .collect())
    };
    let (mut train, mut test) = (split("dataset_train.txt")?, split("dataset_test.txt")?);
    let mut warnings = Vec::new();
    if let Some(k) = scene {
        for f in train.iter_mut().chain(test.iter_mut()) {
            f.camera = Camera::pinhole(k);
        }
    } else {
        let (w, h) = image_size(&first_image(root, &[&train, &test])?)?;
        let estimate = Intrinsics::cambridge_like(w, h);
        let nvm = root.join("reconstruction.nvm");
        let focals = if nvm.is_file() {
            crate::nvm::read_nvm_focals(&nvm)?
        } else {
            Default::default()
        };
        let mut guessed = 0;
        for f in train.iter_mut().chain(test.iter_mut()) {
            let stem = Path::new(&f.name).with_extension("");
            let focal = focals.get(stem.to_string_lossy().as_ref()).copied();
            guessed += usize::from(focal.is_none());
            let fl = focal.unwrap_or(estimate.fx);
            f.camera = Camera::pinhole(Intrinsics {
                fx: fl,
                fy: fl,
                ..estimate
            });
        }
        if guessed > 0 {
            let why = if nvm.is_file() {
                "reconstruction.nvm does not list them"
            } else {
                "there is no reconstruction.nvm"
            };
            warnings.push(format!(
                "estimated the focal length of {guessed} images as {:.0} px (0.87 × width): {why}; \
                 give --intrinsics fx,fy,cx,cy to set it",
                estimate.fx
            ));
        }
    }
    Ok(Read {
        train,
        test,
        working: scene,
        warnings,
        points: Vec::new(),
    })
}

/// Splits frames by a folder's `train.txt`/`test.txt` name lists, else by the holdout.
fn split_by_lists_or_holdout(
    root: &Path,
    frames: Vec<DatasetFrame>,
    every: usize,
) -> Result<(Vec<DatasetFrame>, Vec<DatasetFrame>), FormatError> {
    let test_list = root.join("test.txt");
    if test_list.is_file() {
        let names = read_name_list(&test_list)?;
        let train_list = root.join("train.txt");
        let train_names = if train_list.is_file() {
            Some(read_name_list(&train_list)?)
        } else {
            None
        };
        let known: std::collections::HashSet<&str> =
            frames.iter().map(|f| f.name.as_str()).collect();
        if let Some(n) = names.iter().find(|n| !known.contains(n.as_str())) {
            return Err(FormatError::file(
                &test_list,
                format!("image `{n}` is not in the dataset"),
            ));
        }
        return Ok(split_by_names(frames, &names, train_names.as_deref()));
    }
    Ok(holdout(frames, every))
}

/// The frames named in `test`, and the others (only those named in `train`, when given).
fn split_by_names(
    frames: Vec<DatasetFrame>,
    test: &[String],
    train: Option<&[String]>,
) -> (Vec<DatasetFrame>, Vec<DatasetFrame>) {
    use std::collections::HashSet;
    let test: HashSet<&str> = test.iter().map(String::as_str).collect();
    let train: Option<HashSet<&str>> = train.map(|t| t.iter().map(String::as_str).collect());
    let (test_frames, rest): (Vec<_>, Vec<_>) = frames
        .into_iter()
        .partition(|f| test.contains(f.name.as_str()));
    let train_frames = match train {
        Some(t) => rest
            .into_iter()
            .filter(|f| t.contains(f.name.as_str()))
            .collect(),
        None => rest,
    };
    (train_frames, test_frames)
}

fn read_name_list(path: &Path) -> Result<Vec<String>, FormatError> {
    let text = crate::parse::read_text(path)?;
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.trim_start_matches("./").to_string())
        .collect())
}

/// Every `every`-th frame in name order, from the first, is a test frame; both halves keep
/// name order.
pub(super) fn holdout(
    mut frames: Vec<DatasetFrame>,
    every: usize,
) -> (Vec<DatasetFrame>, Vec<DatasetFrame>) {
    frames.sort_by(|a, b| a.name.cmp(&b.name));
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for (i, f) in frames.into_iter().enumerate() {
        if i % every == 0 {
            test.push(f);
        } else {
            train.push(f);
        }
    }
    (train, test)
}

fn colmap(root: &Path, options: &DatasetOptions) -> Result<Read, FormatError> {
    let dir = crate::colmap::find_model(root).ok_or_else(|| {
        FormatError::file(root, "no COLMAP model (cameras.txt or cameras.bin in sparse/0, sparse, colmap/sparse/0 or the folder)")
    })?;
    let model = crate::colmap::read_model(&dir)?;
    let images = if root.join("images").is_dir() {
        root.join("images")
    } else {
        root.to_path_buf()
    };
    let frames = model
        .images
        .iter()
        .map(|img| DatasetFrame {
            name: img.name.clone(),
            image: images.join(&img.name),
            depth: None,
            pose: img.pose,
            camera: model.camera_of(img),
        })
        .collect();
    let (train, test) = split_by_lists_or_holdout(root, frames, options.holdout_every)?;
    let points = points_seen_in_training(&model, &train);
    Ok(Read {
        train,
        test,
        working: None,
        warnings: Vec::new(),
        points,
    })
}

/// The model's points that at least two training images saw: the test images' observations
/// never shape what the stages learn from.
fn points_seen_in_training(
    model: &crate::colmap::ColmapModel,
    train: &[DatasetFrame],
) -> Vec<[f64; 3]> {
    let names: std::collections::HashSet<&str> = train.iter().map(|f| f.name.as_str()).collect();
    let training: std::collections::HashSet<u32> = model
        .images
        .iter()
        .filter(|i| names.contains(i.name.as_str()))
        .map(|i| i.id)
        .collect();
    model
        .points
        .iter()
        .filter(|p| p.images.iter().filter(|i| training.contains(i)).count() >= 2)
        .map(|p| p.position)
        .collect()
}

fn transforms(root: &Path, options: &DatasetOptions) -> Result<Read, FormatError> {
    let frames_of = |file: &str| -> Result<Option<crate::transforms::TransformsFile>, FormatError> {
        let p = root.join(file);
        p.is_file()
            .then(|| crate::transforms::read_transforms(&p))
            .transpose()
    };
    let to_frames = |t: crate::transforms::TransformsFile| -> Vec<DatasetFrame> {
        t.frames
            .into_iter()
            .map(|f| DatasetFrame {
                image: f.image.unwrap_or_else(|| root.join(&f.name)),
                name: f.name,
                depth: None,
                pose: f.pose,
                camera: f.camera,
            })
            .collect()
    };
    let (train, test) = if let Some(test) = frames_of("transforms_test.json")? {
        let mut train = Vec::new();
        for f in ["transforms_train.json", "transforms_val.json"] {
            if let Some(t) = frames_of(f)? {
                train.extend(to_frames(t));
            }
        }
        (train, to_frames(test))
    } else {
        let file = if root.join("transforms.json").is_file() {
            "transforms.json"
        } else {
            "transforms_train.json"
        };
        let t = frames_of(file)?.ok_or_else(|| FormatError::file(root, "no transforms.json"))?;
        let lists = (t.train_filenames.clone(), t.test_filenames.clone());
        let frames = to_frames(t);
        match lists {
            (train_names, Some(test_names)) => {
                split_by_names(frames, &test_names, train_names.as_deref())
            }
            _ => split_by_lists_or_holdout(root, frames, options.holdout_every)?,
        }
    };
    Ok(Read {
        train,
        test,
        working: None,
        warnings: Vec::new(),
        points: Vec::new(),
    })
}

fn kapture(root: &Path, options: &DatasetOptions) -> Result<Read, FormatError> {
    let frames_of = |dir: &Path, prefix: &str| -> Result<Vec<DatasetFrame>, FormatError> {
        Ok(crate::kapture::read_kapture_images(dir)?
            .into_iter()
            .map(|k| DatasetFrame {
                name: format!("{prefix}{}", k.name),
                image: k.image,
                depth: None,
                pose: k.pose,
                camera: k.camera,
            })
            .collect())
    };
    let (train, test) = if root.join("mapping/sensors").is_dir() {
        let query = root.join("query");
        let test = if query.join("sensors").is_dir() {
            frames_of(&query, "query/")?
        } else {
            Vec::new()
        };
        (frames_of(&root.join("mapping"), "mapping/")?, test)
    } else {
        holdout(frames_of(root, "")?, options.holdout_every)
    };
    Ok(Read {
        train,
        test,
        working: None,
        warnings: Vec::new(),
        points: Vec::new(),
    })
}
