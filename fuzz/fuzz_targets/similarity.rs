//! `hrapr_io::similarity::read_similarity_file` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("simi.txt", data, |p| {
        let _ = hrapr_io::similarity::read_similarity_file(p);
    });
});
