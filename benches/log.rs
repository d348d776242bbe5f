//! Log format benchmarks: write throughput, read + decode throughput and bytes per entry for
//! each codec, with a plain parallel memory scan of the same file bytes as the floor.
//!
//! Run: `cargo bench --bench log`. The log is synthesised through the public writer API:
//! 256×256 pixels, 16 samples each, paths of 1–6 bounces over a Cornell-box-like alphabet,
//! noisy colours; about 40 aggregated entries per pixel.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pathlog::event::{Alphabet, Event, EventType, LightId, MaterialId, ObjectId, Scatter};
use pathlog::log::PixelId;
use pathlog::log::reader::LogReader;
use pathlog::log::writer::{LogWriter, WriterOptions};
use pathlog::log::{BlockCodec, ColourCodec, LogMode, RenderInfo, ValuePolicy};
use rayon::prelude::*;

mod common;
use common::{hash, unit};

const W: u32 = 256;
const H: u32 = 256;
const SPP: u32 = 16;
const TILE: u32 = 32;

fn alphabet() -> Alphabet {
    let mut a = Alphabet::new();
    for o in [
        "floor",
        "ceiling",
        "back",
        "left",
        "right",
        "tall_box",
        "short_box",
    ] {
        a.objects.intern(o);
    }
    for m in ["white", "red", "green"] {
        a.materials.intern(m);
    }
    a.lights.intern("light");
    a
}

/// Writes the synthetic log with `colour` and `codec`; returns its path, entries and bytes.
fn write(dir: &std::path::Path, colour: ColourCodec, codec: BlockCodec) -> (PathBuf, u64, u64) {
    let a = alphabet();
    let path = dir.join(format!("bench-{colour:?}-{codec:?}.plog"));
    let info = RenderInfo {
        width: W,
        height: H,
        spp: SPP,
        sample_range: (0, SPP),
        ..RenderInfo::default()
    };
    let opts = WriterOptions {
        mode: LogMode::Aggregated,
        colour,
        codec,
        policy: ValuePolicy::Keep,
    };
    let w = LogWriter::create(&path, info, &a, opts).expect("create");
    let tiles: Vec<(u32, u32)> = (0..H / TILE)
        .flat_map(|ty| (0..W / TILE).map(move |tx| (tx, ty)))
        .collect();
    tiles.par_iter().for_each(|&(tx, ty)| {
        let mut b = w.new_block();
        let mut cache = pathlog::log::TrieCache::default();
        for y in ty * TILE..(ty + 1) * TILE {
            for x in tx * TILE..(tx + 1) * TILE {
                let p = PixelId::new(x, y, W);
                for s in 0..SPP {
                    let seed = (u64::from(p.0) << 8) | u64::from(s);
                    let mut node = w.trie().child_cached(
                        &mut cache,
                        pathlog::log::NodeId::ROOT,
                        Event::camera(),
                    );
                    let depth = 1 + (hash(seed) % 6) as u32;
                    for k in 0..depth {
                        let r = hash(seed ^ (u64::from(k) << 40));
                        let mut e = Event::new(
                            EventType::Reflect,
                            if r.is_multiple_of(5) {
                                Scatter::Glossy
                            } else {
                                Scatter::Diffuse
                            },
                        );
                        e.object = Some(ObjectId((r >> 8) as u32 % 7));
                        e.material = Some(MaterialId((r >> 16) as u32 % 3));
                        node = w.trie().child_cached(&mut cache, node, e);
                        // Next-event estimation at every vertex.
                        let l =
                            w.trie()
                                .child_cached(&mut cache, node, Event::light(Some(LightId(0))));
                        let v = unit(r) * 0.8;
                        b.add(p, l, s, [v, v * 0.9, v * 0.7]);
                    }
                    b.add_samples(p, 1);
                }
            }
        }
        w.submit(b).expect("submit");
    });
    let summary = w.finish().expect("finish");
    (path, summary.header.counts.entries, summary.file_len)
}

fn sum_block_colours(r: &LogReader) -> f64 {
    r.par_map_blocks(|_, v| {
        let mut s = 0.0f64;
        for rgb in v.colours_f32().iter() {
            s += f64::from(rgb[0] + rgb[1] + rgb[2]);
        }
        for i in 0..v.len() {
            s += f64::from(v.node(i) & 1);
        }
        s
    })
    .into_iter()
    .map(|x| x.expect("block decodes"))
    .sum()
}

fn bench(c: &mut Criterion) {
    let dir = tempdir();
    let codecs = [
        (ColourCodec::F32, BlockCodec::Raw),
        (ColourCodec::F32, BlockCodec::Zstd(1)),
        (ColourCodec::F32, BlockCodec::Zstd(3)),
        (ColourCodec::F16, BlockCodec::Raw),
        (ColourCodec::F16, BlockCodec::Zstd(1)),
    ];
    let mut g = c.benchmark_group("write");
    g.sample_size(10);
    for (colour, codec) in codecs {
        let (_, entries, bytes) = write(&dir, colour, codec);
        eprintln!(
            "{colour:?} {codec:?}: {entries} entries, {bytes} bytes, {:.2} bytes/entry",
            bytes as f64 / entries as f64
        );
        g.throughput(Throughput::Elements(u64::from(W * H * SPP)));
        g.bench_function(format!("{colour:?}_{codec:?}"), |b| {
            b.iter(|| black_box(write(&dir, colour, codec)))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("read_decode");
    g.sample_size(20);
    for (colour, codec) in codecs {
        let (path, entries, bytes) = write(&dir, colour, codec);
        let r = LogReader::open(&path).expect("open");
        g.throughput(Throughput::Elements(entries));
        g.bench_function(format!("{colour:?}_{codec:?}"), |b| {
            b.iter(|| black_box(sum_block_colours(&r)))
        });
        // The floor: a plain parallel scan of the same bytes.
        let data = std::fs::read(&path).expect("read");
        assert_eq!(data.len() as u64, bytes);
        g.bench_function(format!("{colour:?}_{codec:?}_memory_scan_floor"), |b| {
            b.iter(|| {
                let s: u64 = data
                    .par_chunks(1 << 20)
                    .map(|ch| {
                        ch.chunks_exact(8)
                            .map(|w| u64::from_le_bytes(w.try_into().expect("8")))
                            .fold(0u64, u64::wrapping_add)
                    })
                    .reduce(|| 0, u64::wrapping_add);
                black_box(s)
            })
        });
    }
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempdir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("pathlog-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

criterion_group!(benches, bench);
criterion_main!(benches);
