//! `hrapr_io::similarity_details::read_similarity_details` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("details.csv", data, |p| {
        let _ = hrapr_io::similarity_details::read_similarity_details(p);
    });
});
