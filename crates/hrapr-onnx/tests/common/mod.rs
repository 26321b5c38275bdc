//! The fixtures of the parity tests: graphs, images and onnxruntime's outputs.

use serde_json::Value;
use std::path::{Path, PathBuf};

/// `tests/fixtures/<name>`.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// `<folder>/reference.json` of the fixtures.
pub fn reference(folder: &str) -> Value {
    let path = fixture(folder).join("reference.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `<folder>/img{0,1,2}.png` of the fixtures.
pub fn images(folder: &str) -> Vec<image::RgbImage> {
    (0..3)
        .map(|i| {
            image::open(fixture(folder).join(format!("img{i}.png")))
                .unwrap()
                .to_rgb8()
        })
        .collect()
}
