//! Procedural textures, functions of a surface's 2-D coordinates in metres.

/// Linear RGB in 0..1.
pub type Rgb = [f32; 3];

/// A 32-bit integer hash (lowbias32), the source of all procedural randomness.
#[inline]
pub fn hash(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^ (x >> 16)
}

/// Hash of a 2-D lattice point and a seed, in 0..1.
#[inline]
pub fn hash2(i: i32, j: i32, seed: u32) -> f32 {
    let h = hash(
        (i as u32).wrapping_mul(0x9e37_79b9) ^ hash((j as u32) ^ seed.wrapping_mul(0x85eb_ca6b)),
    );
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Smooth value noise in 0..1.
#[inline]
pub fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (xi as i32, yi as i32);
    let a = hash2(i, j, seed);
    let b = hash2(i + 1, j, seed);
    let c = hash2(i, j + 1, seed);
    let d = hash2(i + 1, j + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Fractal (three-octave) value noise in 0..1.
#[inline]
pub fn fbm(x: f32, y: f32, seed: u32) -> f32 {
    0.5 * value_noise(x, y, seed)
        + 0.3 * value_noise(2.03 * x, 2.03 * y, seed ^ 0x51)
        + 0.2 * value_noise(4.1 * x, 4.1 * y, seed ^ 0xa7)
}

fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// A surface pattern.
#[derive(Debug, Clone, PartialEq)]
pub enum Texture {
    /// One colour (a texture-poor surface).
    Solid(Rgb),
    /// Squares of side `size` metres.
    Checker {
        /// Side of a square.
        size: f32,
        /// Colours.
        a: Rgb,
        /// Colours.
        b: Rgb,
    },
    /// Stripes of period `period` at `angle` radians.
    Stripes {
        /// Period.
        period: f32,
        /// Direction.
        angle: f32,
        /// Colours.
        a: Rgb,
        /// Colours.
        b: Rgb,
    },
    /// Smooth noise (wood, plaster, stone).
    Noise {
        /// Feature size in metres.
        scale: f32,
        /// Colours.
        a: Rgb,
        /// Colours.
        b: Rgb,
        /// Seed.
        seed: u32,
    },
    /// Bricks or tiles with mortar lines, each slightly different in shade.
    Bricks {
        /// Brick width.
        w: f32,
        /// Brick height.
        h: f32,
        /// Brick colour.
        brick: Rgb,
        /// Mortar colour.
        mortar: Rgb,
        /// Seed.
        seed: u32,
    },
    /// A poster: random coloured blocks and rows of text-like blobs in a frame, origin at its
    /// lower-left corner.
    Poster {
        /// Width and height in metres.
        size: [f32; 2],
        /// Seed.
        seed: u32,
    },
    /// Rows of text-like blobs (book spines, notices).
    TextBlobs {
        /// Line height in metres.
        line: f32,
        /// Background.
        paper: Rgb,
        /// Ink.
        ink: Rgb,
        /// Seed.
        seed: u32,
    },
    /// A facade: wall with a grid of windows and, on the ground floor, doors.
    Facade {
        /// Horizontal spacing of windows.
        bay: f32,
        /// Storey height.
        storey: f32,
        /// Wall colour.
        wall: Rgb,
        /// Frame colour.
        frame: Rgb,
        /// Seed.
        seed: u32,
    },
}

impl Texture {
    /// The albedo at surface coordinates `(u, v)` metres.
    pub fn albedo(&self, u: f32, v: f32) -> Rgb {
        match *self {
            Texture::Solid(c) => c,
            Texture::Checker { size, a, b } => {
                let k = ((u / size).floor() as i64 + (v / size).floor() as i64).rem_euclid(2);
                if k == 0 {
                    a
                } else {
                    b
                }
            }
            Texture::Stripes {
                period,
                angle,
                a,
                b,
            } => {
                let t = (u * angle.cos() + v * angle.sin()) / period;
                if t - t.floor() < 0.5 {
                    a
                } else {
                    b
                }
            }
            Texture::Noise { scale, a, b, seed } => mix(a, b, fbm(u / scale, v / scale, seed)),
            Texture::Bricks {
                w,
                h,
                brick,
                mortar,
                seed,
            } => {
                let row = (v / h).floor();
                let off = if (row as i64).rem_euclid(2) == 1 {
                    0.5 * w
                } else {
                    0.0
                };
                let col = ((u + off) / w).floor();
                let (fu, fv) = ((u + off) / w - col, v / h - row);
                let m = 0.06;
                if fu < m * h / w || fv < m {
                    mortar
                } else {
                    let shade = 0.8
                        + 0.35 * hash2(col as i32, row as i32, seed)
                        + 0.1 * value_noise(u * 20.0, v * 20.0, seed);
                    [brick[0] * shade, brick[1] * shade, brick[2] * shade]
                }
            }
            Texture::Poster { size, seed } => poster(u, v, size, seed),
            Texture::TextBlobs {
                line,
                paper,
                ink,
                seed,
            } => {
                let row = (v / line).floor() as i32;
                let fv = v / line - row as f32;
                if !(0.25..0.75).contains(&fv) {
                    return paper;
                }
                let word = (u / (0.6 * line)).floor() as i32;
                if hash2(word, row, seed) < 0.72 {
                    ink
                } else {
                    paper
                }
            }
            Texture::Facade {
                bay,
                storey,
                wall,
                frame,
                seed,
            } => facade(u, v, bay, storey, wall, frame, seed),
        }
    }
}

fn palette(k: u32) -> Rgb {
    const P: [Rgb; 8] = [
        [0.80, 0.15, 0.12],
        [0.10, 0.35, 0.75],
        [0.95, 0.75, 0.10],
        [0.15, 0.55, 0.25],
        [0.55, 0.20, 0.60],
        [0.95, 0.45, 0.10],
        [0.10, 0.10, 0.12],
        [0.90, 0.90, 0.85],
    ];
    P[(k % 8) as usize]
}

fn poster(u: f32, v: f32, size: [f32; 2], seed: u32) -> Rgb {
    let (x, y) = (u / size[0], v / size[1]);
    if !(0.04..0.96).contains(&x) || !(0.04..0.96).contains(&y) {
        return [0.05, 0.05, 0.05]; // frame
    }
    if y < 0.3 {
        // Caption: text-like blobs on the poster's background.
        let bg = palette(hash(seed) % 8);
        let row = (y / 0.06).floor() as i32;
        let word = (x / 0.07).floor() as i32;
        let fy = y / 0.06 - row as f32;
        return if (0.3..0.7).contains(&fy) && hash2(word, row, seed) < 0.7 {
            [0.02, 0.02, 0.02]
        } else {
            mix(bg, [1.0; 3], 0.6)
        };
    }
    // Picture: a few nested random blocks.
    let (i, j) = ((x * 4.0).floor() as i32, ((y - 0.3) * 5.0).floor() as i32);
    let k = hash((i as u32) ^ ((j as u32) << 8) ^ seed);
    let c = palette(k);
    let (fx, fy) = (x * 4.0 - i as f32, (y - 0.3) * 5.0 - j as f32);
    if (k >> 5).is_multiple_of(3) && ((fx - 0.5).powi(2) + (fy - 0.5).powi(2)) < 0.12 {
        palette(k >> 9)
    } else {
        c
    }
}

fn facade(u: f32, v: f32, bay: f32, storey: f32, wall: Rgb, frame: Rgb, seed: u32) -> Rgb {
    let (col, floor) = ((u / bay).floor(), (v / storey).floor());
    let (fu, fv) = (u / bay - col, v / storey - floor);
    let stain = 0.85 + 0.25 * fbm(u * 0.7, v * 0.7, seed);
    let wall = [wall[0] * stain, wall[1] * stain, wall[2] * stain];
    let ground = floor < 1.0;
    let door = ground && hash2(col as i32, 0, seed) < 0.3;
    let (u0, u1, v0, v1) = if door {
        (0.3, 0.7, 0.0, 0.75)
    } else {
        (0.22, 0.78, 0.25, 0.8)
    };
    if fu > u0 && fu < u1 && fv > v0 && fv < v1 {
        let border = 0.04;
        if fu < u0 + border
            || fu > u1 - border
            || fv > v1 - border
            || (!door && fv < v0 + border)
            || (fu - 0.5).abs() < 0.015
        {
            return frame;
        }
        if door {
            return [0.25, 0.12, 0.06];
        }
        // Glass: dark with a vertical sky reflection gradient, shade per window.
        let g = 0.10 + 0.15 * fv + 0.1 * hash2(col as i32, floor as i32, seed);
        return [g * 0.8, g * 0.9, g * 1.2];
    }
    // Cornice between storeys.
    if fv < 0.05 {
        return [wall[0] * 0.7, wall[1] * 0.7, wall[2] * 0.7];
    }
    wall
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_and_in_range() {
        for k in 0..1000 {
            let (x, y) = (k as f32 * 0.37 - 50.0, k as f32 * 0.11);
            let n = fbm(x, y, 3);
            assert!((0.0..=1.0).contains(&n));
            assert_eq!(n, fbm(x, y, 3));
        }
        // Continuity: nearby points have nearby noise.
        assert!((value_noise(1.5, 2.5, 9) - value_noise(1.5001, 2.5, 9)).abs() < 1e-2);
    }
}
