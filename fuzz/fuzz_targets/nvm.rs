//! `hrapr_io::nvm::read_nvm_focals` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("reconstruction.nvm", data, |p| {
        let _ = hrapr_io::nvm::read_nvm_focals(p);
    });
});
