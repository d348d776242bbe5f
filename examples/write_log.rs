//! Writes a small path log without the tracer, as a third-party renderer would.
//!
//! ```text
//! cargo run --example write_log -- [OUT.plog]      (default: example.plog)
//! pathlog info OUT.plog
//! ```
//!
//! The "renderer" invents its paths: per sample, a camera ray that hits one of three objects
//! (or misses into the background), up to three bounces, next-event estimation towards one
//! of two lights at every vertex, and a background hit when a bounce escapes. Values come
//! from a small hash of (pixel, sample, bounce), so the log is the same on every run and
//! for every thread count. Tiles of 16 × 16 pixels are rendered on four threads and submitted
//! in whatever order they finish.
//!
//! For the crash test: with `PATHLOG_EXAMPLE_PAUSE_AFTER_BLOCKS=N` set, the thread that
//! submits the N-th block prints `paused`, flushes stdout and sleeps 60 s, so a test can kill
//! the process while the log is half written.

use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use pathlog::event::{Alphabet, Event, EventType, LightId, MaterialId, ObjectId, Scatter};
use pathlog::log::block::BlockBuilder;
use pathlog::log::{LogError, LogWriter, NodeId, PixelId, RenderInfo, WriterOptions};

const WIDTH: u32 = 64;
const HEIGHT: u32 = 48;
const SPP: u32 = 4;
const TILE: u32 = 16;
const THREADS: usize = 4;
const MAX_BOUNCES: u32 = 3;

/// The labels of the fake scene, as ids into the log's alphabet.
struct Scene {
    /// (object, material, scattering event type and kind) per surface.
    surfaces: Vec<(ObjectId, MaterialId, EventType, Scatter)>,
    lights: Vec<LightId>,
}

/// SplitMix64: a tiny, good-enough hash for deterministic pseudo-random numbers.
fn hash(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A uniform number in [0, 1) from `key`.
fn uniform(key: u64) -> f32 {
    (hash(key) >> 40) as f32 / (1u64 << 24) as f32
}

/// Renders one tile into a block: the whole tile's contributions and sample counts.
fn render_tile(writer: &LogWriter, scene: &Scene, x0: u32, y0: u32) -> BlockBuilder {
    let trie = writer.trie();
    let mut block = writer.new_block();
    for y in y0..(y0 + TILE).min(HEIGHT) {
        for x in x0..(x0 + TILE).min(WIDTH) {
            let pixel = PixelId::new(x, y, WIDTH);
            for s in 0..SPP {
                let key = ((u64::from(pixel.0) << 16) | u64::from(s)) << 8;
                let rand = |k: u64| uniform(key + k);
                // Every path starts at the camera.
                let mut node = trie.child(NodeId::ROOT, Event::camera());
                let mut throughput = 1.0f32;
                for bounce in 0..=MAX_BOUNCES {
                    let k = u64::from(bounce) * 8;
                    if rand(k) < 0.15 || bounce == MAX_BOUNCES {
                        // The ray escapes: the environment's light.
                        let bg = trie.child(node, Event::background());
                        let v = throughput * 0.2;
                        block.add(pixel, bg, s, [v * 0.6, v * 0.8, v]);
                        break;
                    }
                    let surface = (rand(k + 1) * scene.surfaces.len() as f32) as usize;
                    let (object, material, ty, scatter) = scene.surfaces[surface];
                    node = trie.child(
                        node,
                        Event {
                            object: Some(object),
                            material: Some(material),
                            ..Event::new(ty, scatter)
                        },
                    );
                    throughput *= 0.3 + 0.6 * rand(k + 2);
                    // Next-event estimation towards one light.
                    let light = scene.lights[(rand(k + 3) * scene.lights.len() as f32) as usize];
                    let lit = trie.child(node, Event::light(Some(light)));
                    let v = throughput * rand(k + 4) * 4.0;
                    block.add(pixel, lit, s, [v, v * 0.9, v * 0.7]);
                }
                block.add_samples(pixel, 1);
            }
        }
    }
    block
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "example.plog".into());
    let pause_after: Option<usize> = std::env::var("PATHLOG_EXAMPLE_PAUSE_AFTER_BLOCKS")
        .ok()
        .and_then(|v| v.parse().ok());

    // The label tables: what the scene calls its objects, materials and lights.
    let mut alphabet = Alphabet::new();
    let obj = |a: &mut Alphabet, n: &str| ObjectId(a.objects.intern(n));
    let mat = |a: &mut Alphabet, n: &str| MaterialId(a.materials.intern(n));
    let floor = obj(&mut alphabet, "floor");
    let wall = obj(&mut alphabet, "wall");
    let sphere = obj(&mut alphabet, "sphere");
    let white = mat(&mut alphabet, "white");
    let red = mat(&mut alphabet, "red");
    let glass = mat(&mut alphabet, "glass");
    let scene = Scene {
        surfaces: vec![
            (floor, white, EventType::Reflect, Scatter::Diffuse),
            (wall, red, EventType::Reflect, Scatter::Diffuse),
            (wall, red, EventType::Reflect, Scatter::Glossy),
            (sphere, glass, EventType::Transmit, Scatter::Singular),
            (sphere, glass, EventType::Reflect, Scatter::Singular),
        ],
        lights: vec![
            LightId(alphabet.lights.intern("key")),
            LightId(alphabet.lights.intern("fill")),
        ],
    };

    let info = RenderInfo {
        width: WIDTH,
        height: HEIGHT,
        spp: SPP,
        sample_range: (0, SPP),
        scene_path: "fake-scene.xml".into(),
        scene_hash: format!("{:016x}", hash(42)),
        max_depth: MAX_BOUNCES as i32 + 1,
        seed: 42,
        filter: "box".into(),
        software: format!("write_log example (pathlog {})", env!("CARGO_PKG_VERSION")),
        ..RenderInfo::default()
    };
    let writer = LogWriter::create(&path, info, &alphabet, WriterOptions::default())?;

    let tiles: Vec<(u32, u32)> = (0..HEIGHT.div_ceil(TILE))
        .flat_map(|ty| (0..WIDTH.div_ceil(TILE)).map(move |tx| (tx * TILE, ty * TILE)))
        .collect();
    let next_tile = AtomicUsize::new(0);
    let submitted = AtomicUsize::new(0);
    std::thread::scope(|s| -> Result<(), LogError> {
        let workers: Vec<_> = (0..THREADS)
            .map(|_| {
                s.spawn(|| -> Result<(), LogError> {
                    loop {
                        let t = next_tile.fetch_add(1, Ordering::Relaxed);
                        let Some(&(x0, y0)) = tiles.get(t) else {
                            return Ok(());
                        };
                        writer.submit(render_tile(&writer, &scene, x0, y0))?;
                        let n = submitted.fetch_add(1, Ordering::SeqCst) + 1;
                        if Some(n) == pause_after {
                            println!("paused");
                            std::io::stdout().flush().expect("stdout");
                            std::thread::sleep(Duration::from_secs(60));
                        }
                    }
                })
            })
            .collect();
        for w in workers {
            w.join().expect("a render thread panicked")?;
        }
        Ok(())
    })?;

    let summary = writer.finish()?;
    let c = &summary.header.counts;
    println!("wrote {}", summary.path.display());
    println!(
        "  {} bytes, {} blocks, {} pixels, {} samples",
        summary.file_len, c.blocks, c.pixels, c.samples
    );
    println!(
        "  {} contributions -> {} entries ({:.2} bytes per entry)",
        c.contributions,
        c.entries,
        summary.file_len as f64 / c.entries.max(1) as f64
    );
    println!(
        "  {} distinct paths, {} trie nodes",
        c.distinct_paths, c.trie_nodes
    );
    Ok(())
}
