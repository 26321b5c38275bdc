//! `hrapr map build`: the geometric refiner's map of a dataset's training images (keypoints,
//! descriptors, 3D points from depth or triangulation), one file beside its stage record.

use crate::util::{given, progress, Record};
use anyhow::{Context, Result};
use hrapr_io::dataset::DatasetOptions;
use hrapr_io::map::{Map, PointSource};
pub use hrapr_localize::{MapSettings, PnpSettings, PnpSolution};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a map build does besides the files it reads.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct MapBuildSettings {
    /// How the map is made.
    pub map: MapSettings,
    /// How the dataset is read.
    pub read: DatasetOptions,
}

impl MapBuildSettings {
    /// Checks the map's settings (SIFT, the ratio, triangulation, the depth edges).
    pub fn validate(&self) -> Result<()> {
        Ok(self.map.validate()?)
    }
}

/// What a map build says of the map it wrote (or found).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MapBuilt {
    /// The map file.
    pub path: PathBuf,
    /// Training images.
    pub images: usize,
    /// Keypoints with a 3D point, over all images.
    pub points: usize,
    /// Where the points came from.
    pub source: PointSource,
    /// Wall time of the build (0 when reused).
    pub secs: f64,
}

/// Builds the map of `dataset`'s training images into the file `out`; a finished map of the
/// same inputs and settings is reused unless `overwrite`.
pub fn build(
    s: &MapBuildSettings,
    dataset: &Path,
    out: &Path,
    overwrite: bool,
) -> Result<MapBuilt> {
    s.validate()?;
    let record = Record::beside(
        out,
        "map build",
        s,
        &given(&[("the dataset", Some(dataset))]),
    )?;
    if record.reuse(&[out], overwrite) {
        let map = Map::load(out)?;
        return Ok(summary(out, &map, 0.0));
    }
    let t0 = Instant::now();
    let ds = crate::dataset::open_dataset(dataset, &s.read)?;
    let pb = progress(0, "map");
    let map = hrapr_localize::build_map(&ds, &s.map, &pb)
        .with_context(|| format!("building the map of {}", dataset.display()))?;
    pb.finish_and_clear();
    map.save(out)?;
    let built = summary(out, &map, t0.elapsed().as_secs_f64());
    tracing::info!(
        "map of {} training images, {} points ({:?}) in {:.1} s; wrote {}",
        built.images,
        built.points,
        built.source,
        built.secs,
        out.display()
    );
    record.done()?;
    Ok(built)
}

fn summary(out: &Path, map: &Map, secs: f64) -> MapBuilt {
    MapBuilt {
        path: out.to_path_buf(),
        images: map.len(),
        points: map.total_points(),
        source: map.header().source,
        secs,
    }
}

/// The camera pose from a correspondences file (`hrapr_io::correspondences`): PnP in RANSAC
/// with a final Levenberg–Marquardt, `None` when RANSAC finds none.
pub fn solve(path: &Path, s: &PnpSettings) -> Result<Option<PnpSolution>> {
    let c = hrapr_io::correspondences::read_correspondences(path)?;
    hrapr_localize::pnp::solve(&c.world, &c.pixels, &c.intrinsics, s)
        .with_context(|| format!("solving the pose of {}", path.display()))
}
