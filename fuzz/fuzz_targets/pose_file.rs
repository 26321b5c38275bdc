//! `hrapr_io::pose_file::read_pose_file` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("poses.txt", data, |p| {
        let _ = hrapr_io::pose_file::read_pose_file(p);
    });
});
