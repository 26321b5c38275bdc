//! `hrapr_onnx::OnnxModel::load` on arbitrary bytes: an error, never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hrapr_fuzz::with_file("model.onnx", data, |p| {
        let _ = hrapr_onnx::OnnxModel::load(p, &hrapr_onnx::OnnxConfig::apr());
    });
});
