//! Scenes of analytic primitives (boxes, spheres, vertical cylinders) with procedural textures,
//! and their ray intersection.

use crate::texture::{hash, Rgb, Texture};
use serde::Serialize;

mod indoor;
pub use indoor::{chess, fire, kitchen, stairs};

/// A 3-vector in f32 (rendering precision).
pub type V3 = [f32; 3];

#[inline]
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// A geometric primitive.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A box with extents `min..max`, rotated by `yaw` radians about the vertical axis through
    /// its centre.
    Box {
        /// Lower corner before rotation.
        min: V3,
        /// Upper corner before rotation.
        max: V3,
        /// Rotation about +y.
        yaw: f32,
    },
    /// A sphere.
    Sphere {
        /// Centre.
        centre: V3,
        /// Radius.
        radius: f32,
    },
    /// A vertical capped cylinder standing on `base`.
    Cylinder {
        /// Centre of the bottom cap.
        base: V3,
        /// Radius.
        radius: f32,
        /// Height.
        height: f32,
    },
}

/// A ray–surface intersection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter (distance for a unit direction).
    pub t: f32,
    /// Unit surface normal.
    pub normal: V3,
    /// Surface coordinates in metres for texturing.
    pub uv: [f32; 2],
}

impl Shape {
    /// The world-space bounding box.
    pub fn bounds(&self) -> (V3, V3) {
        match *self {
            Shape::Box { min, max, yaw } => {
                if yaw == 0.0 {
                    return (min, max);
                }
                let c = [(min[0] + max[0]) / 2.0, (min[2] + max[2]) / 2.0];
                let h = [(max[0] - min[0]) / 2.0, (max[2] - min[2]) / 2.0];
                let (s, co) = yaw.sin_cos();
                let ex = h[0] * co.abs() + h[1] * s.abs();
                let ez = h[0] * s.abs() + h[1] * co.abs();
                (
                    [c[0] - ex, min[1], c[1] - ez],
                    [c[0] + ex, max[1], c[1] + ez],
                )
            }
            Shape::Sphere { centre, radius } => (
                sub(centre, [radius; 3]),
                [centre[0] + radius, centre[1] + radius, centre[2] + radius],
            ),
            Shape::Cylinder {
                base,
                radius,
                height,
            } => (
                [base[0] - radius, base[1], base[2] - radius],
                [base[0] + radius, base[1] + height, base[2] + radius],
            ),
        }
    }

    /// The nearest intersection with `t` in `(t_min, t_max)` of the ray `o + t·d` (`d` unit).
    pub fn intersect(&self, o: V3, d: V3, t_min: f32, t_max: f32) -> Option<Hit> {
        self.intersect_inv(o, d, [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]], t_min, t_max)
    }

    /// [`Shape::intersect`] with the ray's reciprocal direction precomputed (one division per
    /// ray instead of three per box).
    #[inline]
    pub fn intersect_inv(&self, o: V3, d: V3, inv: V3, t_min: f32, t_max: f32) -> Option<Hit> {
        match *self {
            Shape::Box { min, max, yaw } => {
                if yaw == 0.0 {
                    return box_hit(o, d, inv, min, max, t_min, t_max);
                }
                // Into the box's frame: rotate by −yaw about the vertical through its centre.
                let c = [(min[0] + max[0]) / 2.0, 0.0, (min[2] + max[2]) / 2.0];
                let (s, co) = yaw.sin_cos();
                let rot = |v: V3, s: f32| [co * v[0] - s * v[2], v[1], s * v[0] + co * v[2]];
                let lo = rot(sub(o, c), -s);
                let ld = rot(d, -s);
                let inv = [1.0 / ld[0], 1.0 / ld[1], 1.0 / ld[2]];
                let mut h = box_hit(
                    [lo[0] + c[0], lo[1], lo[2] + c[2]],
                    ld,
                    inv,
                    min,
                    max,
                    t_min,
                    t_max,
                )?;
                h.normal = rot(h.normal, s);
                Some(h)
            }
            Shape::Sphere { centre, radius } => {
                let oc = sub(o, centre);
                let b = dot(oc, d);
                let c = dot(oc, oc) - radius * radius;
                let disc = b * b - c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let t = if -b - sq > t_min { -b - sq } else { -b + sq };
                if t <= t_min || t >= t_max {
                    return None;
                }
                let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                let n = [
                    (p[0] - centre[0]) / radius,
                    (p[1] - centre[1]) / radius,
                    (p[2] - centre[2]) / radius,
                ];
                let uv = [
                    n[2].atan2(n[0]) * radius,
                    n[1].clamp(-1.0, 1.0).asin() * radius,
                ];
                Some(Hit { t, normal: n, uv })
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let mut best: Option<Hit> = None;
                // Side: (ox + t dx − bx)² + (oz + t dz − bz)² = r².
                let (px, pz) = (o[0] - base[0], o[2] - base[2]);
                let a = d[0] * d[0] + d[2] * d[2];
                if a > 1e-12 {
                    let b = px * d[0] + pz * d[2];
                    let c = px * px + pz * pz - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let sq = disc.sqrt();
                        for t in [(-b - sq) / a, (-b + sq) / a] {
                            let y = o[1] + t * d[1] - base[1];
                            if t > t_min && t < t_max && (0.0..=height).contains(&y) {
                                let (nx, nz) = ((px + t * d[0]) / radius, (pz + t * d[2]) / radius);
                                best = Some(Hit {
                                    t,
                                    normal: [nx, 0.0, nz],
                                    uv: [nz.atan2(nx) * radius, y],
                                });
                                break;
                            }
                        }
                    }
                }
                // Caps.
                if d[1].abs() > 1e-12 {
                    for (y, ny) in [(base[1], -1.0), (base[1] + height, 1.0)] {
                        let t = (y - o[1]) / d[1];
                        let (x, z) = (px + t * d[0], pz + t * d[2]);
                        if t > t_min
                            && t < best.map_or(t_max, |h| h.t)
                            && x * x + z * z <= radius * radius
                        {
                            best = Some(Hit {
                                t,
                                normal: [0.0, ny, 0.0],
                                uv: [x, z],
                            });
                        }
                    }
                }
                best
            }
        }
    }
}

#[inline]
#[allow(clippy::too_many_arguments)]
fn box_hit(o: V3, d: V3, inv: V3, min: V3, max: V3, t_min: f32, t_max: f32) -> Option<Hit> {
    let mut t0 = t_min;
    let mut t1 = t_max;
    let mut axis0 = usize::MAX;
    let mut sign0 = 0.0;
    for k in 0..3 {
        let (mut a, mut b) = ((min[k] - o[k]) * inv[k], (max[k] - o[k]) * inv[k]);
        let mut s = -1.0;
        if a > b {
            std::mem::swap(&mut a, &mut b);
            s = 1.0;
        }
        if a > t0 {
            t0 = a;
            axis0 = k;
            sign0 = s;
        }
        t1 = t1.min(b);
        if t0 > t1 {
            return None;
        }
    }
    if axis0 == usize::MAX {
        return None; // origin inside the box: we only see boxes from outside
    }
    let p = [o[0] + t0 * d[0], o[1] + t0 * d[1], o[2] + t0 * d[2]];
    let mut normal = [0.0; 3];
    normal[axis0] = sign0;
    let uv = match axis0 {
        0 => [p[2] - min[2], p[1] - min[1]],
        1 => [p[0] - min[0], p[2] - min[2]],
        _ => [p[0] - min[0], p[1] - min[1]],
    };
    Some(Hit { t: t0, normal, uv })
}

/// A shape with its texture.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Geometry.
    pub shape: Shape,
    /// Surface pattern.
    pub texture: Texture,
}

/// How the scene is lit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Light {
    /// A point light with an intensity (1 ≈ a bright room light at 2 m).
    Point {
        /// Position.
        position: V3,
        /// Intensity.
        intensity: f32,
    },
    /// A directional light (the sun); `direction` points towards the light.
    Sun {
        /// Unit direction towards the sun.
        direction: V3,
        /// Intensity.
        intensity: f32,
    },
}

/// A run of objects `start..end` and their joint bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Group {
    /// First object.
    pub start: u32,
    /// One past the last object.
    pub end: u32,
    /// Joint bounds.
    pub bounds: (V3, V3),
}

/// Whether the ray `o + t·d` meets the box `lo..hi` before `t_max`.
#[inline]
pub fn ray_meets_box(o: V3, d: V3, lo: V3, hi: V3, t_max: f32) -> bool {
    let (mut t0, mut t1) = (0.0f32, t_max);
    for k in 0..3 {
        let inv = 1.0 / d[k];
        let (mut a, mut b) = ((lo[k] - o[k]) * inv, (hi[k] - o[k]) * inv);
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        t0 = t0.max(a);
        t1 = t1.min(b);
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// Which kind of scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// An indoor office-like room of 7Scenes size (desk, shelves, sofa).
    Room,
    /// An outdoor street of Cambridge Landmarks size.
    Street,
    /// A games room with a chessboard on a table ([`chess`]).
    Chess,
    /// A sitting room around a fireplace ([`fire`]).
    Fire,
    /// A kitchen with units, an island and a fridge ([`kitchen`]).
    Kitchen,
    /// A stairwell with a flight of steps ([`stairs`]).
    Stairs,
}

impl SceneKind {
    /// Every kind, in command-line order.
    pub const ALL: [SceneKind; 6] = [
        SceneKind::Room,
        SceneKind::Street,
        SceneKind::Chess,
        SceneKind::Fire,
        SceneKind::Kitchen,
        SceneKind::Stairs,
    ];

    /// The indoor scenes of the multi-scene dataset (`hrapr synth --scene indoor`), named like
    /// 7Scenes' scenes.
    pub const MULTI: [SceneKind; 4] = [
        SceneKind::Chess,
        SceneKind::Fire,
        SceneKind::Kitchen,
        SceneKind::Stairs,
    ];

    /// The command-line name (`room`, `chess`, …).
    ///
    /// ```
    /// use hrapr_synth::scene::SceneKind;
    /// for kind in SceneKind::ALL {
    ///     assert_eq!(kind.name().parse::<SceneKind>(), Ok(kind));
    /// }
    /// ```
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Room => "room",
            SceneKind::Street => "street",
            SceneKind::Chess => "chess",
            SceneKind::Fire => "fire",
            SceneKind::Kitchen => "kitchen",
            SceneKind::Stairs => "stairs",
        }
    }

    /// Indoors (7Scenes-sized, 7Scenes layout and camera) rather than the street.
    pub fn is_indoor(self) -> bool {
        self != SceneKind::Street
    }
}

impl std::str::FromStr for SceneKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        SceneKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = SceneKind::ALL.iter().map(|k| k.name()).collect();
                format!("unknown scene `{s}` (expected {})", names.join(", "))
            })
    }
}

/// A renderable scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Kind.
    pub kind: SceneKind,
    /// Objects.
    pub objects: Vec<Object>,
    /// Object bounds, aligned with `objects`.
    pub bounds: Vec<(V3, V3)>,
    /// Contiguous runs of objects with their joint bounds (a one-level hierarchy: a ray that
    /// misses a group's box skips its members, e.g. the books of a shelf).
    pub groups: Vec<Group>,
    /// Lights.
    pub lights: Vec<Light>,
    /// Ambient term.
    pub ambient: f32,
    /// Sky colour at the horizon and zenith (`None` indoors: every ray hits something).
    pub sky: Option<(Rgb, Rgb)>,
    /// The region cameras may occupy: `(min, max)` of positions.
    pub walkable: (V3, V3),
    open_group: bool,
}

impl Scene {
    fn new(kind: SceneKind, ambient: f32, sky: Option<(Rgb, Rgb)>, walkable: (V3, V3)) -> Self {
        Self {
            kind,
            objects: Vec::new(),
            bounds: Vec::new(),
            lights: Vec::new(),
            ambient,
            sky,
            walkable,
            groups: Vec::new(),
            open_group: false,
        }
    }

    /// Adds an object: to the open group, or as a group of its own.
    fn add(&mut self, shape: Shape, texture: Texture) {
        let b = shape.bounds();
        let i = self.objects.len() as u32;
        self.bounds.push(b);
        self.objects.push(Object { shape, texture });
        match self.groups.last_mut() {
            Some(g) if self.open_group => {
                g.end = i + 1;
                g.bounds = (
                    [0, 1, 2].map(|k| g.bounds.0[k].min(b.0[k])),
                    [0, 1, 2].map(|k| g.bounds.1[k].max(b.1[k])),
                );
            }
            _ => self.groups.push(Group {
                start: i,
                end: i + 1,
                bounds: b,
            }),
        }
    }

    /// Objects added until [`Scene::end_group`] share one bounding box.
    fn begin_group(&mut self) {
        let i = self.objects.len() as u32;
        self.groups.push(Group {
            start: i,
            end: i,
            bounds: ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
        });
        self.open_group = true;
    }

    fn end_group(&mut self) {
        self.open_group = false;
        if self.groups.last().is_some_and(|g| g.start == g.end) {
            self.groups.pop();
        }
    }

    /// The seeded scene of `kind`.
    pub fn build(kind: SceneKind, seed: u64) -> Self {
        match kind {
            SceneKind::Room => room(seed),
            SceneKind::Street => street(seed),
            SceneKind::Chess => chess(seed),
            SceneKind::Fire => fire(seed),
            SceneKind::Kitchen => kitchen(seed),
            SceneKind::Stairs => stairs(seed),
        }
    }
}

/// A seeded uniform generator for scene layout.
struct Rng(u32);
impl Rng {
    /// The generator of a scene builder: `salt` tells the builders apart.
    fn seeded(seed: u64, salt: u32) -> Self {
        Rng(hash(seed as u32 ^ hash((seed >> 32) as u32) ^ salt))
    }
    fn f(&mut self) -> f32 {
        self.0 = hash(self.0.wrapping_add(0x9e37_79b9));
        (self.0 >> 8) as f32 / (1u32 << 24) as f32
    }
    fn range(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * self.f()
    }
    fn seed(&mut self) -> u32 {
        self.0 = hash(self.0 ^ 0x5bd1_e995);
        self.0
    }
}

fn bx(min: V3, max: V3) -> Shape {
    Shape::Box { min, max, yaw: 0.0 }
}

/// An indoor room of 7Scenes size (≈ 4 × 2.5 × 3.5 m): textured walls, floor and ceiling,
/// a desk, shelves with books, a cabinet, posters, a rug and a few objects.
pub fn room(seed: u64) -> Scene {
    let mut r = Rng::seeded(seed, 0x0123_4567);
    let (w, h, d) = (r.range(3.8, 4.4), r.range(2.4, 2.7), r.range(3.2, 3.8));
    let size = (w, h, d);
    let mut s = Scene::new(SceneKind::Room, 0.18, None, indoor::walkable(size, 0.5));
    room_shell(&mut s, &mut r, size);
    room_posters(&mut s, &mut r, size);
    let (dx, wood) = room_desk(&mut s, &mut r, size);
    room_shelves(&mut s, &mut r, size, &wood);
    room_furniture(&mut s, &mut r, size);
    room_objects(&mut s, &mut r, size, dx);
    room_lights(&mut s, size);
    s
}

/// The room's shell: a wooden floor, a plain ceiling, four textured walls.
fn room_shell(s: &mut Scene, r: &mut Rng, size: (f32, f32, f32)) {
    // The textures in this order keep the generator's draws (and so the room) as they were.
    let textures = [
        Texture::Stripes {
            period: 0.18,
            angle: 0.0,
            a: [0.55, 0.36, 0.2],
            b: [0.48, 0.30, 0.16],
        },
        Texture::Solid([0.92, 0.92, 0.9]),
        Texture::Bricks {
            w: 0.25,
            h: 0.08,
            brick: [0.62, 0.3, 0.22],
            mortar: [0.8, 0.78, 0.74],
            seed: r.seed(),
        },
        Texture::Noise {
            scale: 0.4,
            a: [0.78, 0.8, 0.7],
            b: [0.6, 0.66, 0.55],
            seed: r.seed(),
        },
        Texture::Stripes {
            period: 0.12,
            angle: std::f32::consts::FRAC_PI_2,
            a: [0.85, 0.8, 0.65],
            b: [0.7, 0.62, 0.45],
        },
        Texture::Solid([0.82, 0.84, 0.86]),
    ];
    indoor::shell(s, size, textures);
}

/// Posters on three walls.
fn room_posters(s: &mut Scene, r: &mut Rng, (w, _, d): (f32, f32, f32)) {
    // Posters on three walls.
    for (k, (x0, z0, on_x)) in [
        (0.0, 0.8, true),
        (w, 1.9, true),
        (1.2, d, false),
        (2.6, d, false),
        (1.6, 0.0, false),
    ]
    .into_iter()
    .enumerate()
    {
        let (pw, ph) = (r.range(0.5, 0.9), r.range(0.6, 1.0));
        let y0 = r.range(1.0, 1.4);
        let tex = Texture::Poster {
            size: [pw, ph],
            seed: r.seed() ^ k as u32,
        };
        if on_x {
            let x = if x0 == 0.0 {
                [0.0, 0.02]
            } else {
                [w - 0.02, w]
            };
            s.add(bx([x[0], y0, z0], [x[1], y0 + ph, z0 + pw]), tex);
        } else {
            let z = if z0 == 0.0 {
                [0.0, 0.02]
            } else {
                [d - 0.02, d]
            };
            s.add(bx([x0, y0, z[0]], [x0 + pw, y0 + ph, z[1]]), tex);
        }
    }
}

/// The desk against the far wall, a monitor and a keyboard; returns the desk's x and its wood.
fn room_desk(s: &mut Scene, r: &mut Rng, (_, _, d): (f32, f32, f32)) -> (f32, Texture) {
    // Desk against the far wall: top and two side panels.
    let (dx, dz) = (r.range(0.4, 0.9), d - 0.75);
    let wood = Texture::Noise {
        scale: 0.15,
        a: [0.45, 0.28, 0.14],
        b: [0.62, 0.42, 0.22],
        seed: r.seed(),
    };
    s.add(bx([dx, 0.72, dz], [dx + 1.4, 0.76, d - 0.02]), wood.clone());
    s.add(bx([dx, 0.0, dz], [dx + 0.04, 0.72, d - 0.02]), wood.clone());
    s.add(
        bx([dx + 1.36, 0.0, dz], [dx + 1.4, 0.72, d - 0.02]),
        wood.clone(),
    );
    // A monitor and a keyboard on the desk.
    s.add(
        bx([dx + 0.45, 0.76, d - 0.3], [dx + 1.0, 1.15, d - 0.26]),
        Texture::Solid([0.05, 0.05, 0.06]),
    );
    s.add(
        bx([dx + 0.5, 0.76, dz + 0.1], [dx + 0.95, 0.79, dz + 0.25]),
        Texture::Checker {
            size: 0.02,
            a: [0.15, 0.15, 0.15],
            b: [0.3, 0.3, 0.3],
        },
    );
    (dx, wood)
}

/// Shelves on the left wall with rows of books.
fn room_shelves(s: &mut Scene, r: &mut Rng, (_, _, _): (f32, f32, f32), wood: &Texture) {
    // Shelves on the left wall with rows of books (repeated patterns).
    let (sz, sh) = (r.range(1.6, 2.0), 1.9);
    s.begin_group();
    s.add(bx([0.0, 0.0, sz], [0.35, sh, sz + 0.03]), wood.clone());
    s.add(
        bx([0.0, 0.0, sz + 1.0], [0.35, sh, sz + 1.03]),
        wood.clone(),
    );
    for k in 0..5 {
        let y = 0.05 + k as f32 * 0.45;
        s.add(bx([0.0, y, sz], [0.35, y + 0.03, sz + 1.03]), wood.clone());
        if k < 4 {
            let mut z = sz + 0.05;
            while z < sz + 0.95 {
                let bw = r.range(0.03, 0.07);
                let bh = r.range(0.25, 0.4);
                let tex = if r.f() < 0.5 {
                    Texture::TextBlobs {
                        line: 0.03,
                        paper: [r.range(0.2, 0.9), r.range(0.1, 0.6), r.range(0.1, 0.6)],
                        ink: [0.95, 0.9, 0.6],
                        seed: r.seed(),
                    }
                } else {
                    Texture::Solid([r.range(0.1, 0.9), r.range(0.1, 0.8), r.range(0.1, 0.8)])
                };
                s.add(bx([0.02, y + 0.03, z], [0.3, y + 0.03 + bh, z + bw]), tex);
                z += bw + 0.004;
            }
        }
    }
    s.end_group();
}

/// A rotated cabinet, a rug and a sofa-like block.
fn room_furniture(s: &mut Scene, r: &mut Rng, (w, _, _): (f32, f32, f32)) {
    // A cabinet, rotated, on the right; a rug (checker); a sofa-like block.
    s.add(
        Shape::Box {
            min: [w - 0.9, 0.0, 0.4],
            max: [w - 0.3, 1.2, 1.0],
            yaw: r.range(-0.4, 0.4),
        },
        Texture::Checker {
            size: 0.3,
            a: [0.2, 0.3, 0.5],
            b: [0.25, 0.35, 0.55],
        },
    );
    s.add(
        bx([1.4, 0.0, 1.2], [2.8, 0.01, 2.2]),
        Texture::Checker {
            size: 0.2,
            a: [0.7, 0.1, 0.1],
            b: [0.9, 0.85, 0.7],
        },
    );
    s.add(
        bx([1.3, 0.0, 0.05], [2.9, 0.45, 0.8]),
        Texture::Noise {
            scale: 0.05,
            a: [0.3, 0.45, 0.35],
            b: [0.25, 0.38, 0.3],
            seed: r.seed(),
        },
    );
}

/// Small objects: a ball, a vase, a lamp, a bin (placed by the desk at `dx`).
fn room_objects(s: &mut Scene, r: &mut Rng, (w, _, d): (f32, f32, f32), dx: f32) {
    // Objects: a ball, a vase, a lamp, a bin.
    s.add(
        Shape::Sphere {
            centre: [r.range(1.5, 2.5), 0.15, r.range(1.4, 2.0)],
            radius: 0.15,
        },
        Texture::Checker {
            size: 0.08,
            a: [0.95, 0.95, 0.95],
            b: [0.1, 0.1, 0.1],
        },
    );
    s.add(
        Shape::Cylinder {
            base: [dx + 1.2, 0.76, d - 0.2],
            radius: 0.07,
            height: 0.28,
        },
        Texture::Stripes {
            period: 0.04,
            angle: std::f32::consts::FRAC_PI_2,
            a: [0.1, 0.4, 0.7],
            b: [0.9, 0.9, 0.95],
        },
    );
    s.add(
        Shape::Sphere {
            centre: [dx + 1.2, 1.12, d - 0.2],
            radius: 0.09,
        },
        Texture::Solid([0.9, 0.2, 0.4]),
    );
    s.add(
        Shape::Cylinder {
            base: [w - 0.4, 0.0, d - 0.4],
            radius: 0.03,
            height: 1.6,
        },
        Texture::Solid([0.2, 0.2, 0.22]),
    );
    s.add(
        Shape::Sphere {
            centre: [w - 0.4, 1.7, d - 0.4],
            radius: 0.18,
        },
        Texture::Solid([0.98, 0.95, 0.8]),
    );
    s.add(
        Shape::Cylinder {
            base: [dx + 1.6, 0.0, d - 0.5],
            radius: 0.15,
            height: 0.35,
        },
        Texture::Noise {
            scale: 0.03,
            a: [0.3, 0.3, 0.3],
            b: [0.5, 0.5, 0.5],
            seed: r.seed(),
        },
    );
}

/// The ceiling light and a dimmer one.
fn room_lights(s: &mut Scene, size: (f32, f32, f32)) {
    indoor::lights(s, size, 1.1, (0.2, 0.85, 0.35));
}

/// An outdoor street of Cambridge size (≈ 70 m long): facades with windows and doors on both
/// sides, road with markings, pavements, lamp posts and trees, sky.
pub fn street(seed: u64) -> Scene {
    let mut r = Rng::seeded(seed, 0x89ab_cdef);
    let (len, half) = (70.0f32, 7.0f32);
    let mut s = Scene::new(
        SceneKind::Street,
        0.35,
        Some(([0.75, 0.82, 0.9], [0.35, 0.55, 0.85])),
        ([-4.5, 1.5, 3.0], [4.5, 2.0, len - 3.0]),
    );
    s.add(
        bx([-60.0, -0.2, -40.0], [60.0, 0.0, len + 40.0]),
        Texture::Noise {
            scale: 0.3,
            a: [0.22, 0.22, 0.23],
            b: [0.33, 0.33, 0.34],
            seed: r.seed(),
        },
    );
    for side in [-1.0f32, 1.0] {
        street_side(&mut s, &mut r, side, (len, half));
    }
    street_markings(&mut s, &mut r, (len, half));
    street_kiosks(&mut s, &mut r, half);
    street_sun(&mut s);
    s
}

/// One side of the street (`side` −1: left, 1: right): pavement, facades with windows and doors,
/// lamp posts and trees.
fn street_side(s: &mut Scene, r: &mut Rng, side: f32, (len, half): (f32, f32)) {
    // Pavement.
    let (x0, x1) = if side < 0.0 {
        (-half - 3.0, -half + 0.2)
    } else {
        (half - 0.2, half + 3.0)
    };
    s.add(
        bx([x0, 0.0, -5.0], [x1, 0.15, len + 5.0]),
        Texture::Bricks {
            w: 0.4,
            h: 0.4,
            brick: [0.62, 0.6, 0.56],
            mortar: [0.4, 0.4, 0.4],
            seed: r.seed(),
        },
    );
    // Buildings.
    let mut z = -5.0;
    while z < len + 5.0 {
        let bw = r.range(7.0, 14.0);
        let bh = r.range(8.0, 20.0);
        let setback = r.range(0.0, 1.0);
        let (fx0, fx1) = if side < 0.0 {
            (-half - 15.0, -half - 3.0 - setback)
        } else {
            (half + 3.0 + setback, half + 15.0)
        };
        let wall = [r.range(0.55, 0.85), r.range(0.45, 0.75), r.range(0.35, 0.6)];
        let tex = if r.f() < 0.2 {
            Texture::Bricks {
                w: 0.3,
                h: 0.1,
                brick: [0.55, 0.27, 0.2],
                mortar: [0.75, 0.72, 0.68],
                seed: r.seed(),
            }
        } else {
            Texture::Facade {
                bay: r.range(2.2, 3.5),
                storey: r.range(3.0, 3.8),
                wall,
                frame: [0.9, 0.9, 0.88],
                seed: r.seed(),
            }
        };
        s.add(bx([fx0, 0.0, z], [fx1, bh, z + bw - 0.3]), tex);
        z += bw;
    }
    // Lamp posts and trees along the kerb.
    let mut z = r.range(2.0, 8.0);
    while z < len {
        let x = side * (half - 0.6);
        if r.f() < 0.5 {
            s.add(
                Shape::Cylinder {
                    base: [x, 0.15, z],
                    radius: 0.08,
                    height: 4.5,
                },
                Texture::Solid([0.12, 0.14, 0.12]),
            );
            s.add(
                Shape::Sphere {
                    centre: [x, 4.7, z],
                    radius: 0.25,
                },
                Texture::Solid([0.95, 0.92, 0.7]),
            );
        } else {
            s.add(
                Shape::Cylinder {
                    base: [x, 0.15, z],
                    radius: 0.18,
                    height: 2.5,
                },
                Texture::Noise {
                    scale: 0.05,
                    a: [0.3, 0.2, 0.12],
                    b: [0.4, 0.3, 0.2],
                    seed: r.seed(),
                },
            );
            s.add(
                Shape::Sphere {
                    centre: [x, 4.0, z],
                    radius: r.range(1.4, 2.0),
                },
                Texture::Noise {
                    scale: 0.25,
                    a: [0.12, 0.35, 0.1],
                    b: [0.25, 0.5, 0.15],
                    seed: r.seed(),
                },
            );
        }
        z += r.range(8.0, 14.0);
    }
}

/// Road markings: a dashed centre line and a zebra crossing.
fn street_markings(s: &mut Scene, r: &mut Rng, (len, half): (f32, f32)) {
    // Road markings: dashed centre line and a zebra crossing.
    let mut z = 0.0;
    while z < len {
        s.add(
            bx([-0.08, 0.0, z], [0.08, 0.005, z + 2.0]),
            Texture::Solid([0.95, 0.95, 0.9]),
        );
        z += 5.0;
    }
    let zc = r.range(25.0, 45.0);
    s.add(
        bx([-half + 0.2, 0.0, zc], [half - 0.2, 0.006, zc + 3.0]),
        Texture::Stripes {
            period: 1.0,
            angle: 0.0,
            a: [0.95, 0.95, 0.92],
            b: [0.25, 0.25, 0.26],
        },
    );
}

/// A kiosk and a bus shelter.
fn street_kiosks(s: &mut Scene, r: &mut Rng, half: f32) {
    // A kiosk and a bus shelter.
    s.add(
        Shape::Box {
            min: [half + 0.5, 0.15, 15.0],
            max: [half + 2.3, 2.6, 17.5],
            yaw: 0.3,
        },
        Texture::Poster {
            size: [2.5, 2.4],
            seed: r.seed(),
        },
    );
    s.add(
        bx([-half - 2.5, 0.15, 52.0], [-half - 0.6, 2.4, 56.0]),
        Texture::Stripes {
            period: 0.5,
            angle: std::f32::consts::FRAC_PI_2,
            a: [0.2, 0.4, 0.25],
            b: [0.8, 0.85, 0.85],
        },
    );
}

/// The sun.
fn street_sun(s: &mut Scene) {
    let sun = [0.45f32, 0.8, 0.35];
    let n = (sun[0] * sun[0] + sun[1] * sun[1] + sun[2] * sun[2]).sqrt();
    s.lights.push(Light::Sun {
        direction: [sun[0] / n, sun[1] / n, sun[2] / n],
        intensity: 0.9,
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_hit_where_expected() {
        let b = bx([0.0, 0.0, 2.0], [1.0, 1.0, 3.0]);
        let h = b
            .intersect([0.5, 0.5, 0.0], [0.0, 0.0, 1.0], 1e-4, 1e9)
            .unwrap();
        assert!((h.t - 2.0).abs() < 1e-6 && h.normal == [0.0, 0.0, -1.0]);
        let s = Shape::Sphere {
            centre: [0.0, 0.0, 5.0],
            radius: 1.0,
        };
        assert!((s.intersect([0.0; 3], [0.0, 0.0, 1.0], 1e-4, 1e9).unwrap().t - 4.0).abs() < 1e-5);
        let c = Shape::Cylinder {
            base: [0.0, 0.0, 5.0],
            radius: 1.0,
            height: 2.0,
        };
        assert!(
            (c.intersect([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 1e-4, 1e9)
                .unwrap()
                .t
                - 4.0)
                .abs()
                < 1e-5
        );
        assert!(c
            .intersect([0.0, 3.0, 0.0], [0.0, 0.0, 1.0], 1e-4, 1e9)
            .is_none());
        // Top cap from above.
        let h = c
            .intersect([0.0, 5.0, 5.0], [0.0, -1.0, 0.0], 1e-4, 1e9)
            .unwrap();
        assert!((h.t - 3.0).abs() < 1e-5 && h.normal == [0.0, 1.0, 0.0]);
        // A rotated box still contains its centre's ray hit and its bounds contain the hit.
        let rb = Shape::Box {
            min: [-1.0, 0.0, 4.0],
            max: [1.0, 1.0, 6.0],
            yaw: 0.6,
        };
        let h = rb
            .intersect([0.0, 0.5, 0.0], [0.0, 0.0, 1.0], 1e-4, 1e9)
            .unwrap();
        let (lo, hi) = rb.bounds();
        assert!(h.t > lo[2] - 1e-4 && h.t < hi[2]);
    }

    #[test]
    fn scenes_are_seeded() {
        assert_eq!(room(3).objects, room(3).objects);
        assert_ne!(room(3).objects, room(4).objects);
        assert!(street(1).objects.len() > 30);
    }
}
