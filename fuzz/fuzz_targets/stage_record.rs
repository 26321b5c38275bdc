//! A stage record (`hrapr_io::record::StageRecord::compare`) read from arbitrary bytes: a
//! reason to recompute, never a panic.
#![no_main]

use hrapr_io::record::StageRecord;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let settings = serde_json::json!({"epochs": 3, "out": "model"});
    let record = StageRecord::new("train", &settings, &[]).expect("a record");
    hrapr_fuzz::with_file("model.hrapr.json", data, |p| {
        let _ = record.compare(p);
    });
});
