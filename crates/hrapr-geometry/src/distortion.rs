//! Lens distortion (Brown–Conrady, OpenCV's first five coefficients) and a camera that carries
//! it: what COLMAP's SIMPLE_RADIAL, RADIAL and OPENCV models, kapture's and nerfstudio's
//! `k1 k2 p1 p2 [k3]` describe. Pixel centres sit at half-integers (COLMAP's convention, and
//! [`Intrinsics::ray`]'s).

use crate::Intrinsics;

/// Radial (`k1 k2 k3`) and tangential (`p1 p2`) distortion of normalised image coordinates, as
/// OpenCV and COLMAP's OPENCV model apply it: `x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y +
/// p2 (r² + 2 x²)`, `y_d = y (…) + p1 (r² + 2 y²) + 2 p2 x y`.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Distortion {
    /// First radial coefficient.
    pub k1: f64,
    /// Second radial coefficient.
    pub k2: f64,
    /// Third radial coefficient.
    pub k3: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
}

impl Distortion {
    /// No distortion at all.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Distorts normalised coordinates (`x = X/Z`, `y = Y/Z`).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The Jacobian of [`Self::distort`] at `(x, y)`, row-major.
    fn jacobian(&self, x: f64, y: f64) -> [f64; 4] {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d(radial)/d(r²)
        let dr = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let (drx, dry) = (2.0 * x * dr, 2.0 * y * dr);
        [
            radial + x * drx + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
            x * dry + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            y * drx + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            radial + y * dry + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
        ]
    }

    /// The normalised coordinates that [`Self::distort`] maps to `(xd, yd)`, by Newton's method
    /// from the distorted point (`None` where it does not converge: far outside the lens'
    /// valid field).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if self.is_none() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.abs().max(ey.abs()) < 1e-14 {
                return Some((x, y));
            }
            let [a, b, c, d] = self.jacobian(x, y);
            let det = a * d - b * c;
            if det.abs() < 1e-12 {
                return None;
            }
            x -= (d * ex - b * ey) / det;
            y -= (a * ey - c * ex) / det;
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).abs().max((fy - yd).abs()) < 1e-9).then_some((x, y))
    }
}

/// A camera: pinhole intrinsics and the lens' distortion.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    /// Pinhole part (image size, focal lengths, principal point).
    pub intrinsics: Intrinsics,
    /// Lens distortion (none for a pinhole camera).
    #[serde(default, skip_serializing_if = "Distortion::is_none")]
    pub distortion: Distortion,
}

impl Camera {
    /// A pinhole camera.
    pub fn pinhole(intrinsics: Intrinsics) -> Self {
        Self {
            intrinsics,
            distortion: Distortion::default(),
        }
    }

    /// The pixel where a normalised camera-frame direction `(x, y, 1)` lands.
    pub fn project_normalised(&self, x: f64, y: f64) -> (f64, f64) {
        let (xd, yd) = self.distortion.distort(x, y);
        let k = &self.intrinsics;
        (k.fx * xd + k.cx, k.fy * yd + k.cy)
    }

    /// The same camera with its image scaled to `width × height` (intrinsics scaled with it).
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let k = &self.intrinsics;
        let (sx, sy) = (
            width as f64 / k.width as f64,
            height as f64 / k.height as f64,
        );
        Self {
            intrinsics: Intrinsics {
                width,
                height,
                fx: k.fx * sx,
                fy: k.fy * sy,
                cx: k.cx * sx,
                cy: k.cy * sy,
            },
            distortion: self.distortion,
        }
    }

    /// A pinhole camera of the same size whose image shows only pixels this camera saw: the
    /// focal lengths scaled by the smallest factor at which every pixel of the pinhole image,
    /// mapped through the distortion, falls inside this camera's image (OpenCV's
    /// `getOptimalNewCameraMatrix` at alpha 0, with the principal point kept).
    pub fn undistorted(&self) -> Intrinsics {
        let k = self.intrinsics;
        if self.distortion.is_none() {
            return k;
        }
        let at = |s: f64| Intrinsics {
            fx: k.fx * s,
            fy: k.fy * s,
            ..k
        };
        let inside = |s: f64| {
            let p = at(s);
            border_pixels(k.width, k.height).all(|(u, v)| {
                let (x, y) = ((u - p.cx) / p.fx, (v - p.cy) / p.fy);
                let (su, sv) = self.project_normalised(x, y);
                (0.0..=k.width as f64).contains(&su) && (0.0..=k.height as f64).contains(&sv)
            })
        };
        // Bisection on the zoom factor: inside() holds for large zooms (a narrow view).
        let (mut lo, mut hi) = (0.25, 4.0);
        if !inside(hi) {
            return k;
        }
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if inside(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        at(hi)
    }
}

/// Pixel centres along the four edges of a `width × height` image (every pixel of each edge).
fn border_pixels(width: u32, height: u32) -> impl Iterator<Item = (f64, f64)> {
    let (w, h) = (width as f64, height as f64);
    let top_bottom =
        (0..width).flat_map(move |i| [(i as f64 + 0.5, 0.5), (i as f64 + 0.5, h - 0.5)]);
    let sides = (0..height).flat_map(move |j| [(0.5, j as f64 + 0.5), (w - 0.5, j as f64 + 0.5)]);
    top_bottom.chain(sides)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn phone() -> Distortion {
        // The instant-ngp fox capture's OPENCV coefficients (a phone's main camera).
        Distortion {
            k1: 0.0578421,
            k2: -0.0805099,
            k3: 0.0,
            p1: -0.000980296,
            p2: 0.00015575,
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let d = Distortion {
            k3: 0.01,
            ..phone()
        };
        let (x, y, h) = (0.31, -0.42, 1e-6);
        let j = d.jacobian(x, y);
        let (a, b) = (d.distort(x + h, y), d.distort(x - h, y));
        let (c, e) = (d.distort(x, y + h), d.distort(x, y - h));
        let fd = [
            (a.0 - b.0) / (2.0 * h),
            (c.0 - e.0) / (2.0 * h),
            (a.1 - b.1) / (2.0 * h),
            (c.1 - e.1) / (2.0 * h),
        ];
        for (g, f) in j.iter().zip(fd) {
            assert!((g - f).abs() < 1e-8, "{j:?} vs {fd:?}");
        }
    }

    proptest! {
        #[test]
        fn undistort_inverts_distort(x in -0.6f64..0.6, y in -0.9f64..0.9) {
            let d = phone();
            let (xd, yd) = d.distort(x, y);
            let (ux, uy) = d.undistort(xd, yd).expect("converges");
            prop_assert!((ux - x).abs() < 1e-10 && (uy - y).abs() < 1e-10);
        }
    }

    #[test]
    fn undistorted_view_stays_inside_the_image() {
        let cam = Camera {
            intrinsics: Intrinsics {
                width: 1080,
                height: 1920,
                fx: 1375.52,
                fy: 1374.49,
                cx: 554.558,
                cy: 965.268,
            },
            distortion: phone(),
        };
        let k = cam.undistorted();
        // Barrel-free (k1 > 0 pincushion at the centre, k2 < 0 at the edge): a small zoom.
        assert!((k.fx / cam.intrinsics.fx - 1.0).abs() < 0.2, "{k:?}");
        for (u, v) in border_pixels(k.width, k.height) {
            let (su, sv) = cam.project_normalised((u - k.cx) / k.fx, (v - k.cy) / k.fy);
            assert!((0.0..=1080.0).contains(&su) && (0.0..=1920.0).contains(&sv));
        }
        // And no smaller zoom would do: 1 % less pushes a border pixel outside.
        let wider = Intrinsics {
            fx: k.fx * 0.99,
            fy: k.fy * 0.99,
            ..k
        };
        let outside = border_pixels(k.width, k.height).any(|(u, v)| {
            let (su, sv) =
                cam.project_normalised((u - wider.cx) / wider.fx, (v - wider.cy) / wider.fy);
            !((0.0..=1080.0).contains(&su) && (0.0..=1920.0).contains(&sv))
        });
        assert!(outside);
    }
}
