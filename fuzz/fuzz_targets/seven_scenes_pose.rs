//! `hrapr_io::seven_scenes::read_frame_pose` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("frame-000000.pose.txt", data, |p| {
        let _ = hrapr_io::seven_scenes::read_frame_pose(p);
    });
});
