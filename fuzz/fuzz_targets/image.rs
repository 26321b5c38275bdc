//! Image decoding as the datasets do it (`hrapr_io::dataset::{image_size, load_rgb}`: format by
//! content) on arbitrary bytes: an error, never a panic.
#![no_main]

use hrapr_geometry::{Camera, Intrinsics, Pose};
use hrapr_io::dataset::{image_size, load_rgb, DatasetFrame};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("frame-000000.color.png", data, |p| {
        let _ = image_size(p);
        let frame = DatasetFrame {
            name: "seq-01/frame-000000.color.png".into(),
            image: p.to_path_buf(),
            depth: None,
            pose: Pose::identity(),
            camera: Camera::pinhole(Intrinsics::seven_scenes_like(64, 48)),
        };
        let _ = load_rgb(&frame);
    });
});
