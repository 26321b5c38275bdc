//! Inputs that fuzzing (`fuzz/`, libFuzzer) found to crash or hang a reader, kept so that they
//! stay errors: each must be refused quickly with a message naming the file.

use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz")
        .join(name)
}

/// A camera count of 2 999 999 991 on a 17-byte file once reserved room for all of them.
#[test]
fn an_nvm_claiming_billions_of_cameras_is_an_error() {
    let p = fixture("nvm_huge_count.nvm");
    let e = hrapr_io::nvm::read_nvm_focals(&p).unwrap_err().to_string();
    assert!(
        e.contains("nvm_huge_count.nvm") && e.contains("ends before its 2999999991 cameras"),
        "{e}"
    );
}

/// A header whose shape claims more values than the file holds once kept the reader busy for
/// over 10 s.
#[test]
fn an_npy_whose_shape_exceeds_its_data_is_an_error() {
    let p = fixture("npy_timeout.npy");
    let e = hrapr_io::npy::read_npy_matrix(&p).unwrap_err().to_string();
    assert!(e.contains("npy_timeout.npy"), "{e}");
}
