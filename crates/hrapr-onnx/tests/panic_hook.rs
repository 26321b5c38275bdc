//! Loading a graph that makes tract panic silences that panic on the loading thread only: the
//! panics of every other thread still reach the process's hook. A binary of its own, since it
//! sets the process-wide hook.

use hrapr_onnx::{OnnxConfig, OnnxModel};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

#[test]
fn other_threads_panics_still_reach_the_hook_while_a_graph_loads() {
    let seen = Arc::new(AtomicUsize::new(0));
    let counter = seen.clone();
    std::panic::set_hook(Box::new(move |_| {
        counter.fetch_add(1, Ordering::SeqCst);
    }));
    let graph = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz_tract_panic.onnx");
    // The first load wraps the hook (take, then set: a panic elsewhere between the two meets
    // the default hook); the loads that race the panics below find it wrapped.
    let e = OnnxModel::load(&graph, &OnnxConfig::apr()).unwrap_err();
    assert!(e.to_string().contains("tract stopped on it"), "{e}");
    let loader = std::thread::spawn(move || {
        for _ in 0..40 {
            let e = OnnxModel::load(&graph, &OnnxConfig::apr()).unwrap_err();
            assert!(e.to_string().contains("tract stopped on it"), "{e}");
        }
    });
    let panics = 40;
    for i in 0..panics {
        let r = std::thread::spawn(move || panic!("panic {i} of another thread")).join();
        assert!(r.is_err());
    }
    loader.join().unwrap();
    // Every other thread's panic, none of the loader's.
    assert_eq!(seen.load(Ordering::SeqCst), panics);
}
