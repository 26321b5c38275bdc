//! Times a graph's forward pass at a batch size: `cargo run --release -p hrapr-onnx --example
//! time_graph -- GRAPH.onnx OUTPUT BATCH [RUNS]` (an embedding output, 224 × 224 input).

use hrapr_onnx::{OnnxConfig, OnnxModel};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (path, output, batch) = (&args[1], &args[2], args[3].parse::<usize>().unwrap());
    let runs: usize = args.get(4).map_or(10, |r| r.parse().unwrap());
    let config = OnnxConfig {
        embedding_output: Some(output.clone()),
        batch: Some(batch),
        ..OnnxConfig::default()
    };
    let t = Instant::now();
    let model = OnnxModel::load(path.as_ref(), &config).unwrap();
    let load = t.elapsed();
    let (w, h) = model.input_size();
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x % 255) as u8, (y % 255) as u8, 128])
    });
    let images = vec![img; batch];
    model.run(&images).unwrap();
    let mut times = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        model.run(&images).unwrap();
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{path} batch {batch}: load+optimise {:.2} s; forward best {:.1} ms, median {:.1} ms ({:.1} ms an image)",
        load.as_secs_f64(),
        1e3 * times[0],
        1e3 * times[runs / 2],
        1e3 * times[0] / batch as f64
    );
}
