//! `hrapr_io::cambridge::read_cambridge_split` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("dataset_test.txt", data, |p| {
        let _ = hrapr_io::cambridge::read_cambridge_split(p);
    });
});
