//! `hrapr_io::nefes::read_nefes` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("nefes.txt", data, |p| {
        let _ = hrapr_io::nefes::read_nefes(p);
    });
});
