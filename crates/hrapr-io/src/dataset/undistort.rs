//! Remapping frames into the dataset's working pinhole camera: lens distortion removed, other
//! focal lengths and sizes resampled. Remapped images are cached as PNGs in a folder keyed by
//! the frames' files and cameras, written whole before it is used.

use super::{Dataset, DatasetFrame};
use crate::FormatError;
use hrapr_geometry::{Camera, Intrinsics};
use image::RgbImage;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Bumped when the remapping changes, so that old caches are not reused.
pub const UNDISTORTED_FORMAT: u32 = 1;

const MANIFEST: &str = "manifest.json";

/// At most this many distinct cameras get a map computed once and shared by their frames.
const SHARED_MAPS: usize = 8;

/// For each pixel of `to` (row-major), the position in `from`'s image that it shows, in
/// pixels with pixel centres at half-integers: the pixel's ray, distorted and projected by
/// `from`.
pub fn undistortion_map(from: &Camera, to: &Intrinsics) -> Vec<[f32; 2]> {
    let mut map = Vec::with_capacity((to.width * to.height) as usize);
    for v in 0..to.height {
        for u in 0..to.width {
            let x = (u as f64 + 0.5 - to.cx) / to.fx;
            let y = (v as f64 + 0.5 - to.cy) / to.fy;
            let (su, sv) = from.project_normalised(x, y);
            map.push([su as f32, sv as f32]);
        }
    }
    map
}

/// Bilinear resampling of `img` at `map`'s positions (the edge pixels extended outside).
fn remap(img: &RgbImage, map: &[[f32; 2]], width: u32, height: u32) -> RgbImage {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let px = |x: i64, y: i64| {
        img.get_pixel(x.clamp(0, w - 1) as u32, y.clamp(0, h - 1) as u32)
            .0
    };
    let mut out = RgbImage::new(width, height);
    out.par_chunks_mut(width as usize * 3)
        .zip(map.par_chunks(width as usize))
        .for_each(|(row, m)| {
            for (o, [su, sv]) in row.chunks_mut(3).zip(m) {
                let (x, y) = (su - 0.5, sv - 0.5);
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let (x0, y0) = (x0 as i64, y0 as i64);
                let (a, b, c, d) = (
                    px(x0, y0),
                    px(x0 + 1, y0),
                    px(x0, y0 + 1),
                    px(x0 + 1, y0 + 1),
                );
                for k in 0..3 {
                    let top = a[k] as f32 * (1.0 - fx) + b[k] as f32 * fx;
                    let bottom = c[k] as f32 * (1.0 - fx) + d[k] as f32 * fx;
                    o[k] = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
                }
            }
        });
    out
}

impl Dataset {
    /// The dataset with every frame in [`Self::intrinsics`]' pinhole camera: frames whose
    /// camera differs are remapped into `cache/<folder>-<key>/` (reused when the same frames
    /// and cameras were remapped before); the others are kept as they are. A remapped frame
    /// loses its depth map (a warning says how many did).
    pub fn undistorted(
        &self,
        cache: &Path,
        progress: &indicatif::ProgressBar,
    ) -> Result<Dataset, FormatError> {
        let target = Camera::pinhole(self.intrinsics);
        let todo: Vec<&DatasetFrame> = self
            .train
            .iter()
            .chain(&self.test)
            .filter(|f| f.camera != target)
            .collect();
        if todo.is_empty() {
            return Ok(self.clone());
        }
        let dir = cache.join(format!(
            "{}-{:08x}",
            self.root
                .file_name()
                .map_or("dataset".into(), |n| n.to_string_lossy()),
            self.cache_key(&todo)?
        ));
        if !dir.join(MANIFEST).is_file() {
            self.write_remapped(&todo, &dir, progress)?;
        }
        let file_of = |i: usize| dir.join(format!("{i:06}.png"));
        let index: std::collections::HashMap<&str, usize> = todo
            .iter()
            .enumerate()
            .map(|(i, f)| (f.name.as_str(), i))
            .collect();
        let mut out = self.clone();
        let mut lost_depth = 0;
        for f in out.train.iter_mut().chain(out.test.iter_mut()) {
            if let Some(&i) = index.get(f.name.as_str()) {
                f.image = file_of(i);
                f.camera = target;
                lost_depth += usize::from(f.depth.take().is_some());
            }
        }
        if lost_depth > 0 {
            out.warnings.push(format!(
                "{lost_depth} remapped frames do not use their depth maps"
            ));
        }
        Ok(out)
    }

    /// A key of what the remap depends on: the format, the target camera, each frame's
    /// image file (path, size, time) and camera.
    fn cache_key(&self, todo: &[&DatasetFrame]) -> Result<u32, FormatError> {
        let mut h = crc32fast::Hasher::new();
        let mut eat = |s: String| h.update(s.as_bytes());
        eat(format!("{UNDISTORTED_FORMAT} {:?}", self.intrinsics));
        for f in todo {
            let meta = std::fs::metadata(&f.image).map_err(|e| FormatError::io(&f.image, e))?;
            let time = meta
                .modified()
                .ok()
                .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                .map_or(0, |d| d.as_nanos());
            eat(format!(
                "{} {} {time} {:?}\n",
                f.image.display(),
                meta.len(),
                f.camera
            ));
        }
        Ok(h.finalize())
    }

    fn write_remapped(
        &self,
        todo: &[&DatasetFrame],
        dir: &Path,
        progress: &indicatif::ProgressBar,
    ) -> Result<(), FormatError> {
        let parent = dir.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
        let tmp = PathBuf::from(format!("{}.tmp-{}", dir.display(), std::process::id()));
        std::fs::create_dir_all(&tmp).map_err(|e| FormatError::io(&tmp, e))?;
        progress.set_length(todo.len() as u64);
        let k = self.intrinsics;
        // One map per camera when the frames share a few (a capture's one camera), else one
        // per frame (Cambridge's per-image focal lengths), so as not to hold hundreds.
        let mut cameras: Vec<Camera> = Vec::new();
        for f in todo {
            if !cameras.contains(&f.camera) {
                cameras.push(f.camera);
            }
        }
        let shared: Vec<(Camera, Vec<[f32; 2]>)> = if cameras.len() <= SHARED_MAPS {
            cameras
                .par_iter()
                .map(|c| (*c, undistortion_map(c, &k)))
                .collect()
        } else {
            Vec::new()
        };
        todo.par_iter().enumerate().try_for_each(|(i, f)| {
            let img = super::load_rgb(f)?;
            // An image stored at another size than its camera's: the camera scaled to it.
            let from = f.camera.scaled_to(img.width(), img.height());
            let out = match shared.iter().find(|(c, _)| *c == from) {
                Some((_, map)) => remap(&img, map, k.width, k.height),
                None => remap(&img, &undistortion_map(&from, &k), k.width, k.height),
            };
            let p = tmp.join(format!("{i:06}.png"));
            out.save(&p)
                .map_err(|e| FormatError::file(&p, format!("cannot write image: {e}")))?;
            progress.inc(1);
            Ok::<_, FormatError>(())
        })?;
        let names: Vec<&str> = todo.iter().map(|f| f.name.as_str()).collect();
        let manifest = serde_json::json!({
            "format": UNDISTORTED_FORMAT,
            "dataset": self.root.display().to_string(),
            "intrinsics": k,
            "frames": names,
        });
        let m = tmp.join(MANIFEST);
        std::fs::write(
            &m,
            serde_json::to_string_pretty(&manifest).unwrap_or_default(),
        )
        .map_err(|e| FormatError::io(&m, e))?;
        // Another run may have finished the same folder first: then its copy is used.
        if std::fs::rename(&tmp, dir).is_err() && dir.join(MANIFEST).is_file() {
            let _ = std::fs::remove_dir_all(&tmp);
        } else if !dir.join(MANIFEST).is_file() {
            return Err(FormatError::file(
                dir,
                "cannot move the remapped images into place",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hrapr_geometry::Distortion;

    #[test]
    fn map_of_a_pinhole_to_itself_is_the_identity() {
        let k = Intrinsics::seven_scenes_like(8, 6);
        let map = undistortion_map(&Camera::pinhole(k), &k);
        assert_eq!(map[0], [0.5, 0.5]);
        assert_eq!(map[8 * 6 - 1], [7.5, 5.5]);
        let img = RgbImage::from_fn(8, 6, |x, y| image::Rgb([x as u8 * 30, y as u8 * 40, 7]));
        assert_eq!(remap(&img, &map, 8, 6), img);
    }

    #[test]
    fn remap_follows_the_map_between_pixels() {
        // Half a pixel right: the mean of neighbours.
        let img = RgbImage::from_fn(4, 1, |x, _| image::Rgb([x as u8 * 60, 0, 0]));
        let map: Vec<[f32; 2]> = (0..3).map(|u| [u as f32 + 1.0, 0.5]).collect();
        let out = remap(&img, &map, 3, 1);
        assert_eq!(
            out.pixels().map(|p| p.0[0]).collect::<Vec<_>>(),
            [30, 90, 150]
        );
        // A distorted camera's centre ray lands on its principal point.
        let cam = Camera {
            intrinsics: Intrinsics::seven_scenes_like(64, 48),
            distortion: Distortion {
                k1: 0.2,
                ..Default::default()
            },
        };
        let k = Intrinsics {
            cx: 32.5,
            cy: 24.5,
            ..cam.intrinsics
        };
        let m = undistortion_map(&cam, &k);
        let c = m[(24 * 64 + 32) as usize];
        assert!(
            (c[0] - 32.0).abs() < 1e-4 && (c[1] - 24.0).abs() < 1e-4,
            "{c:?}"
        );
    }
}
