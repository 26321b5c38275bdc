//! `hrapr_uncertainty::FeatureDb::load` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("db.safetensors", data, |p| {
        let _ = hrapr_uncertainty::FeatureDb::load(p);
    });
});
