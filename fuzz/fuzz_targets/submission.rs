//! `hrapr_io::submission::read_submission` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("submission.txt", data, |p| {
        let _ = hrapr_io::submission::read_submission(p);
    });
});
