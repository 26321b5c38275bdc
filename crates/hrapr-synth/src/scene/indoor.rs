//! Indoor scenes named after 7Scenes' (chess, fire, kitchen, stairs): rooms of the same size
//! as the office-like [`super::room`] with their own layout, furniture and textures, for a
//! multi-scene dataset (MS-Transformer learns one network over all of them).
//!
//! Each keeps its furniture below 1 m inside the walkable box (cameras fly at about 1.1–1.8 m)
//! and its taller pieces within the 0.5 m margin along the walls, so that no camera is ever
//! inside an object (tested in [`crate::trajectory`]).

use super::{bx, Light, Rng, Scene, SceneKind, Shape};
use crate::texture::{Rgb, Texture};

type Size = (f32, f32, f32);

/// Floor, ceiling and the four walls (`x = 0`, `x = w`, `z = 0`, `z = d`), 0.1 m thick.
pub(super) fn shell(
    s: &mut Scene,
    (w, h, d): Size,
    [floor, ceiling, x0, x1, z0, z1]: [Texture; 6],
) {
    let t = 0.1;
    s.add(bx([-t, -t, -t], [w + t, 0.0, d + t]), floor);
    s.add(bx([-t, h, -t], [w + t, h + t, d + t]), ceiling);
    s.add(bx([-t, 0.0, -t], [0.0, h, d + t]), x0);
    s.add(bx([w, 0.0, -t], [w + t, h, d + t]), x1);
    s.add(bx([-t, 0.0, -t], [w + t, h, 0.0]), z0);
    s.add(bx([-t, 0.0, d], [w + t, h, d + t]), z1);
}

fn noise(r: &mut Rng, scale: f32, a: Rgb, b: Rgb) -> Texture {
    Texture::Noise {
        scale,
        a,
        b,
        seed: r.seed(),
    }
}

/// A poster of `w × h` metres on the wall `z = z_wall` (facing into the room) or `x = x_wall`.
fn poster(s: &mut Scene, r: &mut Rng, at: Wall, along: f32, y: f32, (pw, ph): (f32, f32)) {
    let tex = Texture::Poster {
        size: [pw, ph],
        seed: r.seed(),
    };
    let shape = match at {
        Wall::X(x) => {
            let (a, b) = if x == 0.0 { (0.0, 0.02) } else { (x - 0.02, x) };
            bx([a, y, along], [b, y + ph, along + pw])
        }
        Wall::Z(z) => {
            let (a, b) = if z == 0.0 { (0.0, 0.02) } else { (z - 0.02, z) };
            bx([along, y, a], [along + pw, y + ph, b])
        }
    };
    s.add(shape, tex);
}

#[derive(Clone, Copy)]
enum Wall {
    X(f32),
    Z(f32),
}

/// A ceiling light of intensity `main` at the centre and a dimmer one at `(x, z, intensity)`
/// (fractions of the room's width and depth).
pub(super) fn lights(s: &mut Scene, (w, h, d): Size, main: f32, fill: (f32, f32, f32)) {
    s.lights.push(Light::Point {
        position: [w * 0.5, h - 0.15, d * 0.5],
        intensity: main,
    });
    s.lights.push(Light::Point {
        position: [w * fill.0, h - 0.3, d * fill.1],
        intensity: fill.2,
    });
}

/// Where cameras go: 1.1–1.8 m high, 0.5 m from the walls (`x0` from the wall `x = 0`).
pub(super) fn walkable((w, _, d): Size, x0: f32) -> ([f32; 3], [f32; 3]) {
    ([x0, 1.1, 0.5], [w - 0.5, 1.8, d - 0.5])
}

/// A games room: a table with a chessboard and pieces in the middle, two chairs, a television
/// and a low bookcase, striped wallpaper and a grey carpet.
pub fn chess(seed: u64) -> Scene {
    let mut r = Rng::seeded(seed, 0x0c4e_5500);
    let (w, h, d) = (r.range(4.2, 4.8), r.range(2.5, 2.7), r.range(3.6, 4.2));
    let size = (w, h, d);
    let mut s = Scene::new(SceneKind::Chess, 0.2, None, walkable(size, 0.5));
    let wallpaper = Texture::Stripes {
        period: 0.09,
        angle: std::f32::consts::FRAC_PI_2,
        a: [0.72, 0.74, 0.62],
        b: [0.62, 0.66, 0.52],
    };
    let carpet = noise(&mut r, 0.04, [0.35, 0.37, 0.42], [0.45, 0.46, 0.5]);
    let plaster = noise(&mut r, 0.5, [0.86, 0.84, 0.8], [0.76, 0.74, 0.7]);
    shell(
        &mut s,
        size,
        [
            carpet,
            Texture::Solid([0.95, 0.95, 0.93]),
            wallpaper.clone(),
            plaster.clone(),
            wallpaper,
            plaster,
        ],
    );
    // The table and its board.
    let (cx, cz) = (w * r.range(0.42, 0.58), d * r.range(0.42, 0.58));
    let wood = noise(&mut r, 0.12, [0.32, 0.18, 0.08], [0.48, 0.3, 0.14]);
    s.add(
        bx([cx - 0.5, 0.7, cz - 0.5], [cx + 0.5, 0.74, cz + 0.5]),
        wood.clone(),
    );
    s.add(
        Shape::Cylinder {
            base: [cx, 0.0, cz],
            radius: 0.06,
            height: 0.7,
        },
        wood.clone(),
    );
    chess_set(&mut s, &mut r, (cx, cz));
    // Two chairs facing each other across the board.
    let fabric = Texture::Checker {
        size: 0.06,
        a: [0.55, 0.12, 0.1],
        b: [0.45, 0.08, 0.08],
    };
    for side in [-1.0f32, 1.0] {
        let z = cz + side * 0.85;
        s.add(
            bx([cx - 0.22, 0.0, z - 0.22], [cx + 0.22, 0.45, z + 0.22]),
            fabric.clone(),
        );
        let back = z + side * 0.2;
        s.add(
            bx(
                [cx - 0.22, 0.45, back.min(back + side * 0.05)],
                [cx + 0.22, 0.95, back.max(back + side * 0.05)],
            ),
            fabric.clone(),
        );
    }
    television_and_books(&mut s, &mut r, (w, d), wood);
    poster(&mut s, &mut r, Wall::X(0.0), d * 0.35, 1.1, (0.8, 0.6));
    poster(&mut s, &mut r, Wall::Z(0.0), w * 0.55, 1.2, (0.6, 0.8));
    lights(&mut s, size, 1.05, (0.8, 0.2, 0.4));
    s
}

/// A sitting room around a fireplace: a brick chimney breast with a dark hearth and a wooden
/// mantel, two armchairs, a coffee table, a fire extinguisher and a potted plant, on
/// floorboards with a tiled hearth.
pub fn fire(seed: u64) -> Scene {
    let mut r = Rng::seeded(seed, 0x0f1e_0000);
    let (w, h, d) = (r.range(3.8, 4.3), r.range(2.5, 2.8), r.range(3.9, 4.5));
    let size = (w, h, d);
    let mut s = Scene::new(SceneKind::Fire, 0.17, None, walkable(size, 0.5));
    let boards = Texture::Stripes {
        period: 0.14,
        angle: std::f32::consts::FRAC_PI_2,
        a: [0.5, 0.33, 0.18],
        b: [0.42, 0.27, 0.14],
    };
    let paint = noise(&mut r, 0.6, [0.62, 0.7, 0.78], [0.55, 0.62, 0.7]);
    let warm = noise(&mut r, 0.6, [0.85, 0.78, 0.62], [0.78, 0.7, 0.55]);
    shell(
        &mut s,
        size,
        [
            boards,
            Texture::Solid([0.93, 0.92, 0.9]),
            paint.clone(),
            warm.clone(),
            warm,
            paint,
        ],
    );
    let fx = w * r.range(0.35, 0.5);
    chimney_breast(&mut s, &mut r, fx, (h, d));
    armchairs_and_table(&mut s, &mut r, fx, d);
    // A fire extinguisher by the side wall and a plant in a corner.
    s.add(
        Shape::Cylinder {
            base: [w - 0.2, 0.0, d * 0.3],
            radius: 0.08,
            height: 0.55,
        },
        Texture::Solid([0.8, 0.06, 0.05]),
    );
    s.add(
        Shape::Cylinder {
            base: [0.3, 0.0, 0.3],
            radius: 0.16,
            height: 0.35,
        },
        Texture::Solid([0.7, 0.45, 0.3]),
    );
    s.add(
        Shape::Sphere {
            centre: [0.3, 0.72, 0.3],
            radius: 0.28,
        },
        noise(&mut r, 0.04, [0.1, 0.4, 0.12], [0.2, 0.55, 0.18]),
    );
    poster(&mut s, &mut r, Wall::X(0.0), d * 0.45, 1.2, (0.9, 0.7));
    poster(&mut s, &mut r, Wall::Z(0.0), w * 0.3, 1.1, (1.0, 0.7));
    poster(&mut s, &mut r, Wall::X(w), d * 0.55, 1.3, (0.6, 0.5));
    lights(&mut s, size, 0.95, (0.45, 0.8, 0.5));
    s
}

/// The chessboard on the table at (cx, cz) and twelve pieces on it.
fn chess_set(s: &mut Scene, r: &mut Rng, (cx, cz): (f32, f32)) {
    let sq = 0.05;
    s.add(
        bx(
            [cx - 4.0 * sq, 0.74, cz - 4.0 * sq],
            [cx + 4.0 * sq, 0.755, cz + 4.0 * sq],
        ),
        Texture::Checker {
            size: sq,
            a: [0.95, 0.93, 0.85],
            b: [0.12, 0.1, 0.08],
        },
    );
    s.begin_group();
    for k in 0..12 {
        let (file, side) = (k % 6, k / 6);
        let x = cx - 3.5 * sq + sq * (file as f32 + (k % 2) as f32 * 1.0);
        let z = cz + if side == 0 { -3.5 * sq } else { 3.5 * sq };
        let colour = if side == 0 {
            [0.92, 0.9, 0.82]
        } else {
            [0.08, 0.07, 0.06]
        };
        let tall = 0.04 + 0.03 * r.f();
        s.add(
            Shape::Cylinder {
                base: [x, 0.755, z],
                radius: 0.014,
                height: tall,
            },
            Texture::Solid(colour),
        );
        s.add(
            Shape::Sphere {
                centre: [x, 0.755 + tall + 0.012, z],
                radius: 0.016,
            },
            Texture::Solid(colour),
        );
    }
    s.end_group();
}

/// A television on the far wall (`z = d`) and a low bookcase of `wood` under it.
fn television_and_books(s: &mut Scene, r: &mut Rng, (w, d): (f32, f32), wood: Texture) {
    let tx = w * r.range(0.3, 0.5);
    s.add(
        bx([tx, 1.1, d - 0.06], [tx + 1.0, 1.7, d - 0.01]),
        Texture::Solid([0.04, 0.04, 0.05]),
    );
    s.add(
        bx([tx + 0.05, 1.15, d - 0.07], [tx + 0.95, 1.65, d - 0.06]),
        Texture::Poster {
            size: [0.9, 0.5],
            seed: r.seed(),
        },
    );
    s.begin_group();
    s.add(bx([tx - 0.2, 0.0, d - 0.4], [tx + 1.2, 0.8, d]), wood);
    for k in 0..16 {
        let x = tx - 0.15 + k as f32 * 0.085;
        s.add(
            bx([x, 0.42, d - 0.401], [x + 0.07, 0.76, d - 0.4]),
            Texture::TextBlobs {
                line: 0.025,
                paper: [r.range(0.2, 0.8), r.range(0.1, 0.5), r.range(0.2, 0.7)],
                ink: [0.95, 0.9, 0.7],
                seed: r.seed(),
            },
        );
    }
    s.end_group();
}

/// A brick chimney breast at `fx` on the far wall with its hearth, mantel and mantel pieces.
fn chimney_breast(s: &mut Scene, r: &mut Rng, fx: f32, (h, d): (f32, f32)) {
    let bricks = Texture::Bricks {
        w: 0.22,
        h: 0.07,
        brick: [0.55, 0.22, 0.15],
        mortar: [0.75, 0.72, 0.68],
        seed: r.seed(),
    };
    s.begin_group();
    s.add(bx([fx, 0.0, d - 0.4], [fx + 1.4, h, d]), bricks);
    s.add(
        bx([fx + 0.35, 0.0, d - 0.41], [fx + 1.05, 0.7, d - 0.4]),
        Texture::Solid([0.05, 0.03, 0.02]),
    );
    s.add(
        bx([fx - 0.1, 1.05, d - 0.5], [fx + 1.5, 1.12, d - 0.38]),
        noise(r, 0.1, [0.3, 0.17, 0.08], [0.45, 0.27, 0.12]),
    );
    s.add(
        bx([fx - 0.1, 0.0, d - 0.9], [fx + 1.5, 0.02, d - 0.4]),
        Texture::Bricks {
            w: 0.15,
            h: 0.15,
            brick: [0.2, 0.2, 0.22],
            mortar: [0.6, 0.6, 0.6],
            seed: r.seed(),
        },
    );
    // Candlesticks and a clock on the mantel.
    for k in 0..3 {
        s.add(
            Shape::Cylinder {
                base: [fx + 0.2 + 0.5 * k as f32, 1.12, d - 0.45],
                radius: 0.025 + 0.02 * (k % 2) as f32,
                height: 0.15 + 0.1 * (k % 2) as f32,
            },
            Texture::Solid(if k == 1 {
                [0.85, 0.75, 0.3]
            } else {
                [0.9, 0.9, 0.85]
            }),
        );
    }
    s.end_group();
}

/// Two armchairs angled towards the hearth at `fx` and a coffee table between them.
fn armchairs_and_table(s: &mut Scene, r: &mut Rng, fx: f32, d: f32) {
    let velvet = noise(r, 0.05, [0.15, 0.32, 0.2], [0.1, 0.25, 0.15]);
    for (k, x) in [fx - 0.7, fx + 1.5].into_iter().enumerate() {
        let yaw = if k == 0 { 0.5 } else { -0.5 };
        s.add(
            Shape::Box {
                min: [x, 0.0, d - 1.9],
                max: [x + 0.8, 0.45, d - 1.1],
                yaw,
            },
            velvet.clone(),
        );
        s.add(
            Shape::Box {
                min: [x, 0.45, d - 1.9],
                max: [x + 0.8, 0.95, d - 1.75],
                yaw,
            },
            velvet.clone(),
        );
    }
    s.add(
        bx([fx + 0.3, 0.0, d - 2.0], [fx + 1.1, 0.4, d - 1.5]),
        Texture::Checker {
            size: 0.1,
            a: [0.2, 0.14, 0.1],
            b: [0.3, 0.2, 0.12],
        },
    );
}

/// A kitchen: base units with worktops along two walls, wall cupboards above them, tiled
/// splashbacks, a tall fridge, an island, a kettle and bowls, on a tiled floor.
pub fn kitchen(seed: u64) -> Scene {
    let mut r = Rng::seeded(seed, 0x0ead_4b17);
    let (w, h, d) = (r.range(4.3, 4.9), r.range(2.4, 2.6), r.range(3.4, 3.9));
    let size = (w, h, d);
    let mut s = Scene::new(SceneKind::Kitchen, 0.22, None, walkable(size, 0.5));
    let floor = Texture::Checker {
        size: 0.3,
        a: [0.82, 0.8, 0.76],
        b: [0.3, 0.3, 0.32],
    };
    let paint = noise(&mut r, 0.6, [0.9, 0.88, 0.8], [0.82, 0.8, 0.72]);
    shell(
        &mut s,
        size,
        [
            floor,
            Texture::Solid([0.96, 0.96, 0.95]),
            paint.clone(),
            noise(&mut r, 0.6, [0.7, 0.78, 0.72], [0.62, 0.7, 0.64]),
            paint.clone(),
            paint,
        ],
    );
    let doors = Texture::Bricks {
        w: 0.6,
        h: 0.7,
        brick: [0.62, 0.12, 0.1],
        mortar: [0.3, 0.06, 0.05],
        seed: r.seed(),
    };
    let top = noise(&mut r, 0.08, [0.18, 0.18, 0.2], [0.3, 0.3, 0.32]);
    let tiles = Texture::Bricks {
        w: 0.1,
        h: 0.1,
        brick: [0.92, 0.94, 0.95],
        mortar: [0.55, 0.58, 0.6],
        seed: r.seed(),
    };
    // Units along the far wall (z = d) and the left wall (x = 0); the fridge ends the far run.
    let run = w - 1.0;
    s.begin_group();
    s.add(bx([0.6, 0.0, d - 0.45], [run, 0.86, d]), doors.clone());
    s.add(bx([0.6, 0.86, d - 0.47], [run, 0.9, d]), top.clone());
    s.add(bx([0.6, 0.9, d - 0.01], [run, 1.45, d]), tiles.clone());
    s.add(bx([0.6, 1.45, d - 0.33], [run, 2.1, d]), doors.clone());
    s.end_group();
    s.add(
        bx([run + 0.05, 0.0, d - 0.45], [run + 0.75, 1.95, d]),
        Texture::Solid([0.86, 0.87, 0.88]),
    );
    s.begin_group();
    s.add(bx([0.0, 0.0, 0.6], [0.45, 0.86, d - 0.45]), doors.clone());
    s.add(bx([0.0, 0.86, 0.6], [0.47, 0.9, d - 0.45]), top.clone());
    s.add(bx([0.0, 0.9, 0.6], [0.01, 1.45, d - 0.45]), tiles);
    s.add(bx([0.0, 1.45, 0.6], [0.33, 2.1, d - 1.2]), doors.clone());
    s.end_group();
    // An island in the middle, below the cameras.
    let (ix, iz) = (w * r.range(0.45, 0.55), d * r.range(0.42, 0.5));
    s.add(
        bx([ix - 0.6, 0.0, iz - 0.35], [ix + 0.6, 0.86, iz + 0.35]),
        doors,
    );
    s.add(
        bx([ix - 0.65, 0.86, iz - 0.4], [ix + 0.65, 0.9, iz + 0.4]),
        top,
    );
    // A kettle, fruit and a tray on the worktop.
    s.add(
        Shape::Cylinder {
            base: [1.2, 0.9, d - 0.25],
            radius: 0.09,
            height: 0.22,
        },
        Texture::Solid([0.75, 0.76, 0.8]),
    );
    for k in 0..3 {
        s.add(
            Shape::Sphere {
                centre: [ix - 0.3 + 0.3 * k as f32, 0.96 + 0.02 * k as f32, d - 0.25],
                radius: 0.06 + 0.02 * k as f32,
            },
            Texture::Solid([[0.95, 0.7, 0.1], [0.3, 0.6, 0.15], [0.85, 0.2, 0.1]][k]),
        );
    }
    s.add(
        bx([2.0, 0.9, d - 0.2], [2.6, 0.95, d - 0.05]),
        Texture::Checker {
            size: 0.05,
            a: [0.1, 0.3, 0.6],
            b: [0.9, 0.9, 0.9],
        },
    );
    poster(&mut s, &mut r, Wall::X(w), d * 0.3, 1.2, (0.7, 0.9));
    poster(&mut s, &mut r, Wall::Z(0.0), w * 0.4, 1.15, (0.9, 0.6));
    lights(&mut s, size, 1.15, (0.3, 0.7, 0.4));
    s
}

/// A stairwell: a straight flight of steps rising along the left wall to a landing, with a
/// handrail on posts, painted walls with notices and a tiled floor.
pub fn stairs(seed: u64) -> Scene {
    let mut r = Rng::seeded(seed, 0x05ea_1255);
    let (w, h, d) = (r.range(3.8, 4.2), r.range(3.0, 3.3), r.range(4.2, 4.8));
    let size = (w, h, d);
    let flight = 1.0;
    // The cameras keep clear of the flight (x < flight) by half a metre.
    let mut s = Scene::new(SceneKind::Stairs, 0.2, None, walkable(size, flight + 0.5));
    let paint = noise(&mut r, 0.7, [0.8, 0.82, 0.86], [0.72, 0.74, 0.8]);
    shell(
        &mut s,
        size,
        [
            Texture::Bricks {
                w: 0.4,
                h: 0.4,
                brick: [0.55, 0.5, 0.45],
                mortar: [0.35, 0.33, 0.3],
                seed: r.seed(),
            },
            Texture::Solid([0.9, 0.9, 0.92]),
            noise(&mut r, 0.3, [0.78, 0.7, 0.6], [0.7, 0.6, 0.5]),
            paint.clone(),
            paint.clone(),
            paint,
        ],
    );
    let tread = Texture::Stripes {
        period: 0.05,
        angle: 0.0,
        a: [0.35, 0.25, 0.18],
        b: [0.28, 0.2, 0.14],
    };
    let riser = Texture::Solid([0.92, 0.92, 0.9]);
    let steps = 12;
    let (rise, run) = (0.18f32, (d - 1.4) / steps as f32);
    let z0 = 0.3;
    s.begin_group();
    for k in 0..steps {
        let (y, z) = (rise * (k + 1) as f32, z0 + run * k as f32);
        s.add(
            bx([0.0, y - rise, z], [flight, y - 0.02, z + 0.02]),
            riser.clone(),
        );
        s.add(bx([0.0, y - 0.02, z], [flight, y, d - 0.9]), tread.clone());
    }
    // The landing at the top.
    let top = rise * steps as f32;
    s.add(
        bx([0.0, top - 0.05, d - 0.9], [flight + 0.6, top, d]),
        tread,
    );
    s.end_group();
    // Handrail: posts on every other step and a rail along their tops.
    let metal = Texture::Solid([0.15, 0.15, 0.17]);
    s.begin_group();
    for k in (0..steps).step_by(2) {
        let (y, z) = (rise * (k + 1) as f32, z0 + run * (k as f32 + 0.5));
        s.add(
            Shape::Cylinder {
                base: [flight - 0.05, y, z],
                radius: 0.02,
                height: 0.9,
            },
            metal.clone(),
        );
    }
    s.end_group();
    for k in 0..steps {
        let (y, z) = (rise * (k + 1) as f32 + 0.9, z0 + run * k as f32);
        s.add(
            bx([flight - 0.08, y, z], [flight - 0.02, y + 0.04, z + run]),
            Texture::Solid([0.45, 0.25, 0.1]),
        );
    }
    // Notices, a door on the right wall and a radiator.
    poster(&mut s, &mut r, Wall::X(w), d * 0.2, 1.2, (0.5, 0.7));
    poster(&mut s, &mut r, Wall::X(w), d * 0.6, 1.0, (0.4, 0.5));
    poster(&mut s, &mut r, Wall::Z(0.0), w * 0.5, 1.3, (0.8, 0.6));
    s.add(
        bx([w - 0.03, 0.0, d * 0.4], [w, 2.05, d * 0.4 + 0.9]),
        noise(&mut r, 0.1, [0.4, 0.25, 0.12], [0.5, 0.32, 0.16]),
    );
    s.add(
        bx([w * 0.4, 0.15, d - 0.1], [w * 0.4 + 1.0, 0.75, d]),
        Texture::Stripes {
            period: 0.06,
            angle: std::f32::consts::FRAC_PI_2,
            a: [0.95, 0.95, 0.95],
            b: [0.75, 0.75, 0.75],
        },
    );
    lights(&mut s, size, 1.2, (0.2, 0.8, 0.5));
    s
}
