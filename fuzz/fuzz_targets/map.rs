//! `hrapr_io::map::Map::from_bytes` (the geometric refiner's map) on arbitrary bytes: an error,
//! never a panic.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = hrapr_io::map::Map::from_bytes(data, "map.safetensors".as_ref());
});
