//! `hrapr_io::mapfree::{read_mapfree, check_mapfree}` on an arbitrary zip: an error, never a
//! panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("submission.zip", data, |p| {
        let _ = hrapr_io::mapfree::read_mapfree(p);
        let _ = hrapr_io::mapfree::check_mapfree(p);
    });
});
