//! `hrapr_io::sfm_pgt::read_sfm_pgt` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("pgt.txt", data, |p| {
        let _ = hrapr_io::sfm_pgt::read_sfm_pgt(p);
    });
});
