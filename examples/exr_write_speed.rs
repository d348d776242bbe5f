//! Times `pathlog::image::write_exr` (exr's block API) against the high-level exr writer it
//! replaced, in one run, alternating, on 1920 × 1080 images of 1 and 32 layers.
//!
//! ```text
//! cargo run --release --example exr_write_speed -- [--reps N] [--dir DIR] [--half]
//! cargo run --release --example exr_write_speed -- --only new --layers 32 --compression rle
//! ```
//!
//! Default: 5 repetitions of every (layers, compression) pair, the two writers taking turns
//! (which goes first alternates, so drift on a shared machine hits both alike); the table
//! gives the median and the fastest of each. `--only old|new` writes once with one writer
//! and one configuration, for measuring peak memory from outside
//! (`/usr/bin/time -f %M ...`). Files go to `--dir` (default: the temp folder) and are
//! deleted after each write; the 32-layer f32 uncompressed one is 800 MB.

#[path = "../tests/exr_high_level/mod.rs"]
mod exr_high_level;

use std::path::{Path, PathBuf};
use std::time::Instant;

use pathlog::image::{Compression, ExrOptions, Layer, write_exr};

const W: u32 = 1920;
const H: u32 = 1080;

/// Render-like pixels: a smooth gradient with sample noise, black where the layer's light
/// path does not reach (a third of each layer, in horizontal bands).
fn pixels(seed: u64) -> Vec<[f32; 3]> {
    (0..W * H)
        .map(|i| {
            let (x, y) = (i % W, i / W);
            if (y / 60 + seed as u32).is_multiple_of(3) {
                return [0.0; 3];
            }
            let base = 0.2 + 0.6 * x as f32 / W as f32 + 0.1 * (seed % 5) as f32;
            let mut p = [0.0; 3];
            for (c, v) in p.iter_mut().enumerate() {
                let r = exr_high_level::mix((seed << 40) ^ (u64::from(i) * 3 + c as u64));
                let noise = (r >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
                *v = (base * (1.0 + 0.3 * c as f32) * (1.0 + 0.5 * noise)).max(0.0);
            }
            p
        })
        .collect()
}

fn write(old: bool, path: &Path, layers: &[Layer<'_>], opts: &ExrOptions) -> f64 {
    let t = Instant::now();
    if old {
        exr_high_level::write_exr_high_level(path, W, H, layers, &[], opts)
            .unwrap_or_else(|e| panic!("old writer: {e}"));
    } else {
        write_exr(path, W, H, layers, &[], opts).unwrap_or_else(|e| panic!("new writer: {e}"));
    }
    let s = t.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(path);
    s
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let mut reps = 5usize;
    let mut dir = std::env::temp_dir();
    let mut half = false;
    let mut only: Option<bool> = None;
    let mut layer_counts = vec![1usize, 32];
    let mut compressions = vec![
        Compression::None,
        Compression::Rle,
        Compression::Zip,
        Compression::Piz,
    ];
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--reps" => reps = value().parse().expect("--reps N"),
            "--dir" => dir = PathBuf::from(value()),
            "--half" => half = true,
            "--only" => only = Some(value() == "old"),
            "--layers" => layer_counts = vec![value().parse().expect("--layers N")],
            "--compression" => {
                compressions = vec![match value().as_str() {
                    "none" => Compression::None,
                    "rle" => Compression::Rle,
                    "zip" => Compression::Zip,
                    "piz" => Compression::Piz,
                    other => panic!("unknown compression {other}"),
                }]
            }
            other => panic!("unknown argument {other}"),
        }
    }
    let max_layers = layer_counts.iter().copied().max().unwrap_or(1);
    let data: Vec<Vec<[f32; 3]>> = (0..max_layers as u64).map(pixels).collect();
    let names: Vec<String> = (0..max_layers).map(|i| format!("layer{i:02}")).collect();
    let path = dir.join(format!("pathlog-exr-speed-{}.exr", std::process::id()));

    if let Some(old) = only {
        let n = layer_counts[0];
        let layers: Vec<Layer<'_>> = (0..n)
            .map(|i| Layer {
                name: Some(&names[i]),
                pixels: &data[i],
            })
            .collect();
        let opts = ExrOptions {
            half,
            compression: compressions[0],
        };
        let s = write(old, &path, &layers, &opts);
        println!(
            "{} {n} layers {:?} half={half}: {:.3} s",
            if old { "old" } else { "new" },
            opts.compression,
            s
        );
        return;
    }

    println!(
        "{W}×{H}, f{}, {reps} repetitions, alternating",
        if half { 16 } else { 32 }
    );
    println!(
        "{:>6} {:>5}  {:>9} {:>9}  {:>9} {:>9}  {:>7}",
        "layers", "codec", "old med", "old min", "new med", "new min", "speedup"
    );
    for &n in &layer_counts {
        let layers: Vec<Layer<'_>> = (0..n)
            .map(|i| Layer {
                name: Some(&names[i]),
                pixels: &data[i],
            })
            .collect();
        for &compression in &compressions {
            let opts = ExrOptions { half, compression };
            let (mut old, mut new) = (Vec::new(), Vec::new());
            for r in 0..reps {
                for old_turn in [r % 2 == 0, r % 2 != 0] {
                    let s = write(old_turn, &path, &layers, &opts);
                    if old_turn { old.push(s) } else { new.push(s) }
                }
            }
            let (old_min, new_min) = (
                old.iter().copied().fold(f64::INFINITY, f64::min),
                new.iter().copied().fold(f64::INFINITY, f64::min),
            );
            let (old_med, new_med) = (median(&mut old), median(&mut new));
            println!(
                "{n:>6} {:>5}  {:>8.3}s {:>8.3}s  {:>8.3}s {:>8.3}s  {:>6.2}×",
                format!("{compression:?}").to_lowercase(),
                old_med,
                old_min,
                new_med,
                new_min,
                old_med / new_med
            );
        }
    }
}
