//! `hrapr_io::colmap::read_model` on arbitrary `cameras.txt` and `images.txt`: an error, never a
//! panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_files(&["cameras.txt", "images.txt"], data, |dir| {
        let _ = hrapr_io::colmap::read_model(dir);
    });
});
