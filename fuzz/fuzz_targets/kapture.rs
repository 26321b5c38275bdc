//! `hrapr_io::kapture::{read_kapture, read_kapture_images}` on an arbitrary `sensors/` folder
//! (sensors, records, trajectories, rigs): an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let files = [
        "sensors/sensors.txt",
        "sensors/records_camera.txt",
        "sensors/trajectories.txt",
        "sensors/rigs.txt",
    ];
    hrapr_fuzz::with_files(&files, data, |dir| {
        let _ = hrapr_io::kapture::read_kapture(dir);
        let _ = hrapr_io::kapture::read_kapture_images(dir);
    });
});
