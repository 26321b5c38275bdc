//! `hrapr_io::dsac::read_pose_folder` on a `poses/` folder of arbitrary files: an error, never
//! a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let files = [
        "seq-01-frame-000000.pose.txt",
        "seq-01-frame-000001.pose.txt",
    ];
    hrapr_fuzz::with_files(&files, data, |dir| {
        let _ = hrapr_io::dsac::read_pose_folder(dir);
    });
});
