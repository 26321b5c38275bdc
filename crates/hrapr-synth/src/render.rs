//! The CPU ray caster: colour and metric depth of a scene seen from a pose, then the nuisances
//! of real test sequences (exposure, white balance, sensor noise, motion blur) and sRGB encoding.

use crate::scene::{ray_meets_box, Light, Scene, V3};
use crate::texture::{hash, Rgb};
use hrapr_geometry::{Intrinsics, Pose};
use image::{ImageBuffer, Luma, RgbImage};
use rayon::prelude::*;

/// Rendering options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// 2×2 supersampling of colour (depth stays at pixel centres).
    pub antialias: bool,
    /// Render rows on all cores (off when frames are rendered in parallel instead).
    pub parallel_rows: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            antialias: false,
            parallel_rows: true,
        }
    }
}

/// A rendered frame in linear RGB with metric depth.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Linear RGB, row-major.
    pub rgb: Vec<Rgb>,
    /// Depth along the optical axis in metres (z in the camera frame); 0 where nothing is hit.
    pub depth: Vec<f32>,
}

/// The camera-side effects of one sequence or frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Nuisance {
    /// Exposure gain.
    pub exposure: f32,
    /// White-balance gains per channel.
    pub white_balance: [f32; 3],
    /// Standard deviation of additive sensor noise (sRGB units, 0..1).
    pub noise_sigma: f32,
    /// Motion blur: displacement in pixels over the exposure `(dx, dy)`.
    pub blur_px: [f32; 2],
    /// Seed of this frame's noise.
    pub noise_seed: u32,
}

impl Nuisance {
    /// No effect at all.
    pub const NONE: Nuisance = Nuisance {
        exposure: 1.0,
        white_balance: [1.0; 3],
        noise_sigma: 0.0,
        blur_px: [0.0; 2],
        noise_seed: 0,
    };
}

/// Frustum culling: the groups of objects whose bounds may be seen from `pose`.
#[cfg(test)]
fn visible(scene: &Scene, pose: &Pose, k: &Intrinsics) -> Vec<u32> {
    visible_in(scene, pose, k, [0.0, 0.0, k.width as f64, k.height as f64])
}

/// Frustum culling for the image rectangle `[u0, v0, u1, v1]` (pixels).
fn visible_in(scene: &Scene, pose: &Pose, k: &Intrinsics, rect: [f64; 4]) -> Vec<u32> {
    let r = pose.rotation.to_rotation_matrix();
    let c = pose.centre;
    // Inward normals of the four side planes through the camera centre (camera frame):
    // corners go clockwise in the image (x right, y down), so cᵢ × cᵢ₊₁ points inwards.
    let [u0, v0, u1, v1] = rect;
    let corners = [k.ray(u0, v0), k.ray(u1, v0), k.ray(u1, v1), k.ray(u0, v1)];
    let mut normals = Vec::with_capacity(5);
    for i in 0..4 {
        let n = corners[i].cross(&corners[(i + 1) % 4]);
        normals.push(r * n);
    }
    normals.push(r * nalgebra::Vector3::z());
    (0..scene.groups.len() as u32)
        .filter(|&i| {
            let (lo, hi) = scene.groups[i as usize].bounds;
            normals.iter().all(|n| {
                // Some corner of the box is on the inner side of the plane (with a margin).
                (0..8).any(|m| {
                    let p = [
                        if m & 1 == 0 { lo[0] } else { hi[0] },
                        if m & 2 == 0 { lo[1] } else { hi[1] },
                        if m & 4 == 0 { lo[2] } else { hi[2] },
                    ];
                    let v = nalgebra::Vector3::new(
                        p[0] as f64 - c.x,
                        p[1] as f64 - c.y,
                        p[2] as f64 - c.z,
                    );
                    n.dot(&v) > -1e-3
                })
            })
        })
        .collect()
}

struct Sample {
    rgb: Rgb,
    depth: f32,
}

#[inline]
fn trace(scene: &Scene, groups: &[u32], o: V3, d: V3) -> (Rgb, f32) {
    let mut best_t = f32::INFINITY;
    let mut best = None;
    for &g in groups {
        let g = scene.groups[g as usize];
        if g.end - g.start > 1 && !ray_meets_box(o, d, g.bounds.0, g.bounds.1, best_t) {
            continue;
        }
        for i in g.start..g.end {
            if let Some(h) = scene.objects[i as usize]
                .shape
                .intersect(o, d, 1e-4, best_t)
            {
                best_t = h.t;
                best = Some((i, h));
            }
        }
    }
    let Some((i, h)) = best else {
        let (horizon, zenith) = scene.sky.unwrap_or(([0.0; 3], [0.0; 3]));
        let t = d[1].clamp(0.0, 1.0).sqrt();
        return (
            [0, 1, 2].map(|c| horizon[c] + (zenith[c] - horizon[c]) * t),
            f32::INFINITY,
        );
    };
    let mut n = h.normal;
    if n[0] * d[0] + n[1] * d[1] + n[2] * d[2] > 0.0 {
        n = [-n[0], -n[1], -n[2]];
    }
    let p = [o[0] + h.t * d[0], o[1] + h.t * d[1], o[2] + h.t * d[2]];
    let albedo = scene.objects[i as usize].texture.albedo(h.uv[0], h.uv[1]);
    let mut light = scene.ambient;
    for l in &scene.lights {
        light += match *l {
            Light::Point {
                position,
                intensity,
            } => {
                let v = [position[0] - p[0], position[1] - p[1], position[2] - p[2]];
                let d2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
                let ndl = (n[0] * v[0] + n[1] * v[1] + n[2] * v[2]) / d2.sqrt();
                intensity * ndl.max(0.0) / (1.0 + 0.25 * d2)
            }
            Light::Sun {
                direction,
                intensity,
            } => {
                intensity
                    * (n[0] * direction[0] + n[1] * direction[1] + n[2] * direction[2]).max(0.0)
            }
        };
    }
    (albedo.map(|a| a * light), h.t)
}

/// Renders `scene` from camera-to-world `pose` with intrinsics `k`.
pub fn render(scene: &Scene, pose: &Pose, k: &Intrinsics, opts: RenderOptions) -> Rendered {
    let r = pose.rotation.to_rotation_matrix();
    let o = [
        pose.centre.x as f32,
        pose.centre.y as f32,
        pose.centre.z as f32,
    ];
    let (w, h) = (k.width as usize, k.height as usize);
    let sample = |groups: &[u32], u: f64, v: f64| -> Sample {
        let dc = k.ray(u, v);
        let norm = dc.norm();
        let dw = r * (dc / norm);
        let (rgb, t) = trace(scene, groups, o, [dw.x as f32, dw.y as f32, dw.z as f32]);
        // The unit ray's parameter t is a distance; depth is its z in the camera frame.
        Sample {
            rgb,
            depth: if t.is_finite() { t / norm as f32 } else { 0.0 },
        }
    };
    // Bands of TILE rows; each TILE×TILE tile traces only the groups its own frustum sees.
    let band = |by: usize, rgb: &mut [Rgb], depth: &mut [f32]| {
        let y0 = by * TILE;
        let rows = rgb.len() / w;
        for x0 in (0..w).step_by(TILE) {
            let x1 = (x0 + TILE).min(w);
            let groups = visible_in(
                scene,
                pose,
                k,
                [x0 as f64, y0 as f64, x1 as f64, (y0 + rows) as f64],
            );
            for dy in 0..rows {
                let y = y0 + dy;
                for x in x0..x1 {
                    let centre = sample(&groups, x as f64 + 0.5, y as f64 + 0.5);
                    let i = dy * w + x;
                    depth[i] = centre.depth;
                    rgb[i] = if opts.antialias {
                        let mut acc = [0.0f32; 3];
                        for (dx, dyy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                            let s = sample(&groups, x as f64 + dx, y as f64 + dyy);
                            for (a, v) in acc.iter_mut().zip(s.rgb) {
                                *a += 0.25 * v;
                            }
                        }
                        acc
                    } else {
                        centre.rgb
                    };
                }
            }
        }
    };
    let mut rgb = vec![[0.0f32; 3]; w * h];
    let mut depth = vec![0.0f32; w * h];
    if opts.parallel_rows {
        rgb.par_chunks_mut(w * TILE)
            .zip(depth.par_chunks_mut(w * TILE))
            .enumerate()
            .for_each(|(b, (c, d))| band(b, c, d));
    } else {
        rgb.chunks_mut(w * TILE)
            .zip(depth.chunks_mut(w * TILE))
            .enumerate()
            .for_each(|(b, (c, d))| band(b, c, d));
    }
    Rendered {
        width: k.width,
        height: k.height,
        rgb,
        depth,
    }
}

/// Side of a culling tile in pixels.
const TILE: usize = 16;

#[inline]
fn to_srgb(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// A standard normal from a pixel's hash (Box–Muller).
#[inline]
fn pixel_normal(seed: u32, i: u32) -> f32 {
    let a = hash(seed ^ hash(i.wrapping_mul(2).wrapping_add(1)));
    let b = hash(a ^ 0x68e3_1da4);
    let u1 = ((a >> 8) as f32 + 1.0) / (1u32 << 24) as f32;
    let u2 = (b >> 8) as f32 / (1u32 << 24) as f32;
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Applies the nuisances and encodes sRGB.
pub fn finish(img: &Rendered, n: &Nuisance) -> RgbImage {
    let (w, h) = (img.width as usize, img.height as usize);
    // Motion blur: average of samples along the displacement.
    let steps = (n.blur_px[0].abs().max(n.blur_px[1].abs()).ceil() as usize).max(1);
    let blurred: Vec<Rgb> = if steps > 1 {
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let mut acc = [0.0f32; 3];
                for s in 0..steps {
                    let f = s as f32 / (steps - 1) as f32 - 0.5;
                    let sx = (x + f * n.blur_px[0]).round().clamp(0.0, (w - 1) as f32) as usize;
                    let sy = (y + f * n.blur_px[1]).round().clamp(0.0, (h - 1) as f32) as usize;
                    let p = img.rgb[sy * w + sx];
                    for (a, v) in acc.iter_mut().zip(p) {
                        *a += v / steps as f32;
                    }
                }
                acc
            })
            .collect()
    } else {
        img.rgb.clone()
    };
    let mut out = RgbImage::new(img.width, img.height);
    for (i, (p, px)) in blurred.iter().zip(out.pixels_mut()).enumerate() {
        for c in 0..3 {
            let lin = p[c] * n.exposure * n.white_balance[c];
            let noise = if n.noise_sigma > 0.0 {
                n.noise_sigma * pixel_normal(n.noise_seed, (i * 3 + c) as u32)
            } else {
                0.0
            };
            px[c] = ((to_srgb(lin) + noise).clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    out
}

/// Depth as 7Scenes stores it: uint16 millimetres, 0 where invalid (nothing hit or ≥ 65.535 m).
pub fn depth_image(img: &Rendered) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    let data = img
        .depth
        .iter()
        .map(|&d| {
            if d > 0.0 && d < 65.535 {
                (d * 1000.0).round() as u16
            } else {
                0
            }
        })
        .collect();
    ImageBuffer::from_raw(img.width, img.height, data).expect("size matches")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{room, street};
    use hrapr_geometry::look_at;
    use nalgebra::Point3;

    #[test]
    fn culling_does_not_change_the_image() {
        for (scene, eye, target) in [
            (room(5), [1.5, 1.4, 1.2], [3.5, 1.0, 3.0]),
            (room(5), [2.0, 1.5, 1.8], [0.0, 1.2, 1.8]),
            (room(1), [1.0, 1.2, 2.5], [1.5, 0.0, 0.5]),
            (street(3), [0.0, 1.7, 20.0], [8.0, 3.0, 24.0]),
            (street(3), [2.0, 1.6, 40.0], [-5.0, 2.0, 30.0]),
        ] {
            let k = Intrinsics::seven_scenes_like(48, 36);
            let pose = look_at(Point3::from(eye), Point3::from(target), 0.1);
            let culled = render(&scene, &pose, &k, RenderOptions::default());
            let kept = visible(&scene, &pose, &k).len();
            assert!(
                kept > 0 && kept < scene.groups.len(),
                "{kept} of {}",
                scene.groups.len()
            );
            // Render again with every object "visible", one group per object (no hierarchy).
            let mut flat = scene.clone();
            flat.groups = (0..scene.objects.len() as u32)
                .map(|i| crate::scene::Group {
                    start: i,
                    end: i + 1,
                    bounds: scene.bounds[i as usize],
                })
                .collect();
            let all: Vec<u32> = (0..flat.groups.len() as u32).collect();
            let r = pose.rotation.to_rotation_matrix();
            let o = [
                pose.centre.x as f32,
                pose.centre.y as f32,
                pose.centre.z as f32,
            ];
            for y in 0..36 {
                for x in 0..48 {
                    let dc = k.ray(x as f64 + 0.5, y as f64 + 0.5);
                    let dw = r * dc.normalize();
                    let (rgb, _) = trace(&flat, &all, o, [dw.x as f32, dw.y as f32, dw.z as f32]);
                    assert_eq!(rgb, culled.rgb[y * 48 + x], "pixel {x},{y} from {eye:?}");
                }
            }
        }
    }

    #[test]
    fn street_has_sky_and_room_does_not() {
        let k = Intrinsics::cambridge_like(40, 30);
        let up = look_at(
            Point3::new(0.0, 1.7, 10.0),
            Point3::new(0.0, 30.0, 12.0),
            0.0,
        );
        let img = render(&street(2), &up, &k, RenderOptions::default());
        assert!(img.depth.contains(&0.0));
        let pose = look_at(Point3::new(2.0, 1.5, 1.5), Point3::new(2.0, 3.0, 3.0), 0.0);
        let img = render(
            &room(2),
            &pose,
            &Intrinsics::seven_scenes_like(40, 30),
            RenderOptions::default(),
        );
        assert!(img.depth.iter().all(|&d| d > 0.0));
    }
}
