//! `reproduce` over all 11 DFNet scenes of the authors' files: parse every file, evaluate the
//! APR, filter, refinements and hierarchical schedule, check every similarity file against the
//! training poses, and sweep γ — what `hrapr reproduce` does before printing.
//!
//! Run: `cargo bench -p hrapr-eval --bench reproduce` (HRAPR_SHARED points at shared/).

use criterion::{criterion_group, criterion_main, Criterion};
use hrapr_eval::reproduce::{reproduce, ReproduceConfig};
use std::path::PathBuf;

fn results() -> PathBuf {
    std::env::var_os("HRAPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"))
        .join("data/hr-apr-results")
}

fn bench(c: &mut Criterion) {
    let root = results();
    assert!(
        root.join("DFNet").is_dir(),
        "the benchmark needs the authors' files at {} (set HRAPR_SHARED)",
        root.display()
    );
    let config = ReproduceConfig::paper();
    let mut g = c.benchmark_group("reproduce");
    g.sample_size(10);
    g.bench_function("dfnet_11_scenes", |b| {
        b.iter(|| reproduce(&root, "DFNet", &config).unwrap().scenes.len())
    });
    g.bench_function("dfnet_11_scenes_with_markdown", |b| {
        b.iter(|| reproduce(&root, "DFNet", &config).unwrap().markdown().len())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
