//! `hrapr_io::transforms::read_transforms` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("transforms.json", data, |p| {
        let _ = hrapr_io::transforms::read_transforms(p);
    });
});
