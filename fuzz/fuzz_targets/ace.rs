//! `hrapr_io::dsac::read_ace_poses` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("poses_ace.txt", data, |p| {
        let _ = hrapr_io::dsac::read_ace_poses(p);
    });
});
