//! `hrapr_io::npy::read_npy_matrix` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("features.npy", data, |p| {
        let _ = hrapr_io::npy::read_npy_matrix(p);
    });
});
