//! The report's picture of one query's matches: the query beside the training image nearest
//! its geometric pose, a line per match, green where the match reprojects within the solver's
//! threshold at that pose (an inlier), red elsewhere.

use super::DemoPaths;
use anyhow::{Context, Result};
use hrapr_io::dataset::{load_rgb, Dataset};
use hrapr_io::map::Map;
use hrapr_io::pose_file::read_pose_file;
use hrapr_localize::features::{decode, detect};
use hrapr_localize::matching::mutual_matches;
use hrapr_localize::pnp::project;
use hrapr_localize::GeometricSettings;
use image::{Rgb, RgbImage};

/// What the picture shows, for its caption.
pub(super) struct MatchPicture {
    pub(super) image: RgbImage,
    pub(super) query: String,
    pub(super) reference: String,
    pub(super) inliers: usize,
    pub(super) matches: usize,
}

/// Lines drawn at most (the best matches by descriptor distance).
const MAX_LINES: usize = 120;

/// The picture for the accepted query of the median inlier count of the geometric step alone
/// (`None` when no query was accepted).
pub(super) fn picture(d: &DemoPaths, ds: &Dataset) -> Result<Option<MatchPicture>> {
    let run = d.refine_geometric();
    let rows = super::geometric::read_csv(&run.geometric(&run.uniform(0)))?;
    let mut accepted: Vec<(&String, f64)> = rows
        .iter()
        .filter(|(_, q)| q.accepted)
        .map(|(n, q)| (n, q.inliers))
        .collect();
    if accepted.is_empty() {
        return Ok(None);
    }
    accepted.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(b.0)));
    let name = accepted[accepted.len() / 2].0;
    let poses = read_pose_file(&run.uniform(0))?;
    let pose = *poses
        .get(name)
        .context("the geometric run has no pose for its query")?;
    let map = Map::load(&d.map())?;
    let k = map.header().intrinsics;
    let nearest = hrapr_localize::mapping::neighbours_of(map.poses(), &pose, 1, 60.0);
    let Some(&r) = nearest.first() else {
        return Ok(None);
    };
    let reference = map.image(r);
    let frame = |n: &str| {
        ds.test
            .iter()
            .chain(&ds.train)
            .find(|f| f.name == n)
            .with_context(|| format!("`{n}` is not in the dataset"))
    };
    let (qi, ri) = (load_rgb(frame(name)?)?, load_rgb(frame(reference.name)?)?);
    let s = GeometricSettings::default();
    let q = detect(&qi, &s.sift)?;
    let mut m = mutual_matches(
        &decode(&q.descriptors),
        &decode(reference.descriptors),
        s.ratio,
    );
    m.sort_by(|a, b| a.distance.total_cmp(&b.distance));
    let inlier = |qk: usize, rk: usize| {
        project(&k, &pose, &reference.points[rk]).is_some_and(|p| {
            let kp = q.keypoints[qk];
            (p[0] - kp[0] as f64).hypot(p[1] - kp[1] as f64) <= s.pnp.threshold_px
        })
    };
    let inliers = m.iter().filter(|x| inlier(x.query, x.reference)).count();
    let (w, h) = qi.dimensions();
    let mut out = RgbImage::new(2 * w, h);
    image::imageops::replace(&mut out, &qi, 0, 0);
    image::imageops::replace(&mut out, &ri, w as i64, 0);
    for x in m.iter().take(MAX_LINES) {
        let (a, b) = (q.keypoints[x.query], reference.keypoints[x.reference]);
        let colour = if inlier(x.query, x.reference) {
            Rgb([40, 220, 60])
        } else {
            Rgb([230, 40, 40])
        };
        line(&mut out, (a[0], a[1]), (b[0] + w as f32, b[1]), colour);
    }
    Ok(Some(MatchPicture {
        image: out,
        query: name.clone(),
        reference: reference.name.to_string(),
        inliers,
        matches: m.len(),
    }))
}

/// A straight line from `a` to `b` (pixel coordinates, centres at half-integers).
fn line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), c: Rgb<u8>) {
    let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for i in 0..=n {
        let t = i as f32 / n as f32;
        let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}
