//! Pictures of a generated dataset: a contact sheet of frames and a top-down plot of the
//! trajectories coloured by near/far.

use crate::SynthError;
use hrapr_io::dataset::{load_rgb, Dataset};
use hrapr_io::figure::{draw_err as e, draw_legend, save, Figure};
use hrapr_io::FormatError;
use image::{imageops, RgbImage};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::HashMap;
use std::path::Path;

/// A grid of `cols × rows` frames sampled evenly from the training and test splits.
pub fn contact_sheet(
    ds: &Dataset,
    cols: u32,
    rows: u32,
    thumb_w: u32,
) -> Result<RgbImage, SynthError> {
    let frames: Vec<_> = ds.train.iter().chain(ds.test.iter()).collect();
    let n = (cols * rows) as usize;
    let k = ds.intrinsics;
    let thumb_h = thumb_w * k.height / k.width;
    let mut sheet = RgbImage::from_pixel(
        cols * (thumb_w + 4) + 4,
        rows * (thumb_h + 4) + 4,
        image::Rgb([255, 255, 255]),
    );
    for i in 0..n.min(frames.len()) {
        let f = frames[i * frames.len() / n];
        let img = load_rgb(f)?;
        let t = imageops::resize(&img, thumb_w, thumb_h, imageops::FilterType::Triangle);
        let (x, y) = (
            4 + (i as u32 % cols) * (thumb_w + 4),
            4 + (i as u32 / cols) * (thumb_h + 4),
        );
        imageops::overlay(&mut sheet, &t, x as i64, y as i64);
    }
    Ok(sheet)
}

/// Top-down (x–z) plot of training and test camera positions, test frames coloured by whether
/// they are near the training coverage (from `scene.json`).
pub struct TrajectoryFigure {
    /// Title.
    pub title: String,
    /// Training positions (x, z).
    pub train: Vec<(f64, f64)>,
    /// Test positions (x, z) with their near flag.
    pub test: Vec<(f64, f64, bool)>,
}

impl TrajectoryFigure {
    /// From a generated dataset (its `scene.json` gives the near/far labels).
    pub fn from_dataset(ds: &Dataset, title: String) -> Result<Self, SynthError> {
        let p = ds.root.join(hrapr_io::dataset::SCENE_FILE);
        let text = std::fs::read_to_string(&p)
            .map_err(|e| FormatError::file(&p, format!("cannot read: {e}")))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| FormatError::file(&p, format!("invalid JSON: {e}")))?;
        let near: HashMap<String, bool> = v["test_frames"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|t| Some((t["name"].as_str()?.to_string(), t["near"].as_bool()?)))
                    .collect()
            })
            .unwrap_or_default();
        Ok(Self {
            title,
            train: ds
                .train
                .iter()
                .map(|f| (f.pose.centre.x, f.pose.centre.z))
                .collect(),
            test: ds
                .test
                .iter()
                .map(|f| {
                    (
                        f.pose.centre.x,
                        f.pose.centre.z,
                        near.get(&f.name).copied().unwrap_or(false),
                    )
                })
                .collect(),
        })
    }
}

impl Figure for TrajectoryFigure {
    fn size(&self) -> (u32, u32) {
        (640, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e)?;
        let all = self
            .train
            .iter()
            .copied()
            .chain(self.test.iter().map(|t| (t.0, t.1)));
        let mut chart = hrapr_io::figure::top_down_chart(&root, &self.title, 20, all)?;
        let grey = RGBColor(120, 120, 120);
        chart
            .draw_series(self.train.iter().map(|p| Circle::new(*p, 2, grey.filled())))
            .map_err(e)?
            .label(format!("training cameras ({})", self.train.len()))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, grey.filled()));
        for (near, color, label) in [
            (
                true,
                RGBColor(0x2c, 0xa0, 0x2c),
                "test, near training views",
            ),
            (
                false,
                RGBColor(0xd6, 0x27, 0x28),
                "test, far from training views",
            ),
        ] {
            let pts: Vec<_> = self
                .test
                .iter()
                .filter(|t| t.2 == near)
                .map(|t| (t.0, t.1))
                .collect();
            let n = pts.len();
            chart
                .draw_series(
                    pts.into_iter()
                        .map(move |p| Circle::new(p, 3, color.filled())),
                )
                .map_err(e)?
                .label(format!("{label} ({n})"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        root.present().map_err(e)
    }
}

/// Writes `dir/contact_sheet.png` and `dir/trajectories.{png,svg}` for a dataset.
pub fn write_previews(ds: &Dataset, dir: &Path, title: &str) -> Result<(), SynthError> {
    let sheet = contact_sheet(ds, 6, 3, 160)?;
    let path = dir.join("contact_sheet.png");
    let mut bytes = std::io::Cursor::new(Vec::new());
    sheet
        .write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| FormatError::file(&path, format!("PNG encoding failed: {e}")))?;
    hrapr_io::atomic::write_bytes_atomically(&path, bytes.get_ref())?;
    save(
        &TrajectoryFigure::from_dataset(ds, format!("{title}: camera positions, top view"))?,
        &dir.join("trajectories"),
    )?;
    Ok(())
}
