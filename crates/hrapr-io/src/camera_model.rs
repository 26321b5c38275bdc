//! COLMAP's camera models by name and parameter list, as COLMAP's `cameras.txt`/`.bin` and
//! kapture's `sensors.txt` write them. hrapr reads the pinhole and Brown–Conrady models; the
//! fisheye and rational ones are refused by name.

use hrapr_geometry::{Camera, Distortion, Intrinsics};

/// The models hrapr reads, with their parameter names (COLMAP's order).
const MODELS: [(&str, &[&str]); 6] = [
    ("SIMPLE_PINHOLE", &["f", "cx", "cy"]),
    ("PINHOLE", &["fx", "fy", "cx", "cy"]),
    ("SIMPLE_RADIAL", &["f", "cx", "cy", "k"]),
    ("RADIAL", &["f", "cx", "cy", "k1", "k2"]),
    ("OPENCV", &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"]),
    // Read only with its rational part (k4–k6) zero: the OPENCV model with k3.
    (
        "FULL_OPENCV",
        &[
            "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
        ],
    ),
];

/// COLMAP's model ids (`cameras.bin`) in id order, the unread ones included so that an error
/// can name them.
pub(crate) const MODEL_IDS: [&str; 11] = [
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
    "OPENCV_FISHEYE",
    "FULL_OPENCV",
    "FOV",
    "SIMPLE_RADIAL_FISHEYE",
    "RADIAL_FISHEYE",
    "THIN_PRISM_FISHEYE",
];

/// The number of parameters of a model hrapr reads, or an error naming the model.
pub(crate) fn parameter_count(model: &str) -> Result<usize, String> {
    MODELS
        .iter()
        .find(|(m, _)| *m == model)
        .map(|(_, p)| p.len())
        .ok_or_else(|| unsupported(model))
}

fn unsupported(model: &str) -> String {
    let known: Vec<&str> = MODELS.iter().map(|(m, _)| *m).collect();
    format!(
        "camera model {model} is not supported (hrapr reads {})",
        known.join(", ")
    )
}

/// The camera of a model's name, image size and parameters; the error names the model or the
/// parameter that is wrong.
pub(crate) fn camera_from_model(
    model: &str,
    width: u32,
    height: u32,
    params: &[f64],
) -> Result<Camera, String> {
    let names = MODELS
        .iter()
        .find(|(m, _)| *m == model)
        .map(|(_, p)| *p)
        .ok_or_else(|| unsupported(model))?;
    if params.len() != names.len() {
        return Err(format!(
            "camera model {model} takes {} parameters `{}`, found {}",
            names.len(),
            names.join(" "),
            params.len()
        ));
    }
    if let Some((n, v)) = names.iter().zip(params).find(|(_, v)| !v.is_finite()) {
        return Err(format!("camera parameter `{n}` is not finite: {v}"));
    }
    if width == 0 || height == 0 {
        return Err(format!("camera size {width}×{height} is empty"));
    }
    let p = params;
    if model == "FULL_OPENCV" && p[9..].iter().any(|v| *v != 0.0) {
        return Err(
            "camera model FULL_OPENCV: rational distortion (k4 k5 k6 ≠ 0) is not supported".into(),
        );
    }
    let (fx, fy, cx, cy, d) = match model {
        "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], Distortion::default()),
        "PINHOLE" => (p[0], p[1], p[2], p[3], Distortion::default()),
        "SIMPLE_RADIAL" => (p[0], p[0], p[1], p[2], radial(p[3], 0.0)),
        "RADIAL" => (p[0], p[0], p[1], p[2], radial(p[3], p[4])),
        _ => (
            p[0],
            p[1],
            p[2],
            p[3],
            Distortion {
                k1: p[4],
                k2: p[5],
                p1: p[6],
                p2: p[7],
                k3: p.get(8).copied().unwrap_or(0.0),
            },
        ),
    };
    if fx <= 0.0 || fy <= 0.0 {
        return Err(format!(
            "camera focal length must be positive, found {fx}, {fy}"
        ));
    }
    Ok(Camera {
        intrinsics: Intrinsics::from_size_and_params(width, height, [fx, fy, cx, cy]),
        distortion: d,
    })
}

fn radial(k1: f64, k2: f64) -> Distortion {
    Distortion {
        k1,
        k2,
        ..Distortion::default()
    }
}

/// A camera as its model name and parameters (the inverse of [`camera_from_model`]):
/// SIMPLE_PINHOLE, PINHOLE, OPENCV or FULL_OPENCV (with k3), whichever is the simplest that holds it.
pub(crate) fn model_of(camera: &Camera) -> (&'static str, Vec<f64>) {
    let k = &camera.intrinsics;
    let d = &camera.distortion;
    if d.k3 != 0.0 {
        let p = vec![
            k.fx, k.fy, k.cx, k.cy, d.k1, d.k2, d.p1, d.p2, d.k3, 0.0, 0.0, 0.0,
        ];
        return ("FULL_OPENCV", p);
    }
    if !d.is_none() {
        return (
            "OPENCV",
            vec![k.fx, k.fy, k.cx, k.cy, d.k1, d.k2, d.p1, d.p2],
        );
    }
    if k.fx == k.fy {
        ("SIMPLE_PINHOLE", vec![k.fx, k.cx, k.cy])
    } else {
        ("PINHOLE", vec![k.fx, k.fy, k.cx, k.cy])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_read_and_write_back() {
        for (model, params) in [
            ("SIMPLE_PINHOLE", vec![500.0, 320.0, 240.0]),
            ("PINHOLE", vec![500.0, 510.0, 320.0, 240.0]),
            (
                "OPENCV",
                vec![500.0, 510.0, 320.0, 240.0, 0.1, -0.05, 0.001, 0.002],
            ),
        ] {
            let cam = camera_from_model(model, 640, 480, &params).unwrap();
            assert_eq!(model_of(&cam), (model, params));
        }
        let r = camera_from_model("RADIAL", 640, 480, &[500.0, 320.0, 240.0, 0.1, 0.2]).unwrap();
        assert_eq!((r.distortion.k1, r.distortion.k2), (0.1, 0.2));
        assert_eq!(r.intrinsics.fy, 500.0);
    }

    #[test]
    fn refusals_name_the_model_or_parameter() {
        let e = camera_from_model("OPENCV_FISHEYE", 640, 480, &[0.0; 8]).unwrap_err();
        assert!(e.contains("OPENCV_FISHEYE is not supported"), "{e}");
        let e = camera_from_model("PINHOLE", 640, 480, &[1.0, 2.0]).unwrap_err();
        assert!(
            e.contains("takes 4 parameters `fx fy cx cy`, found 2"),
            "{e}"
        );
        let e = camera_from_model("SIMPLE_PINHOLE", 640, 480, &[f64::NAN, 1.0, 1.0]).unwrap_err();
        assert!(e.contains("`f` is not finite"), "{e}");
        let e = camera_from_model("SIMPLE_PINHOLE", 640, 480, &[-1.0, 1.0, 1.0]).unwrap_err();
        assert!(e.contains("positive"), "{e}");
    }
}
