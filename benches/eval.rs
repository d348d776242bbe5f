//! Evaluator benchmark (issue 5): one 1920×1080 log, measured in one run against the floor
//! of a plain parallel memory scan of the same block bytes.
//!
//! Run: `cargo bench --bench eval -- --warm-up-time 1 --measurement-time 3`, or with
//! `PATHLOG_BENCH_LOG=frame.plog` to measure an existing log (a render) instead. The log is
//! synthesised through the public writer API: a pool of distinct complete paths (1–5
//! bounces over a Cornell-box-like alphabet, NEE to two lights, some O and B ends), and per
//! pixel 10–30 of them (aggregated, so per-pixel entries are sorted by node id), all starting
//! on the object of the pixel's region (a pixel sees one object first, as in a render). Both raw
//! and zstd-1 blocks are measured (set `PATHLOG_BENCH_RAW_ONLY=1` to skip zstd).
//!
//! Measured: the floor; `evaluate_with` (the block pass) for 1 expression (`gi`), 8 and 32
//! (presets); the whole `evaluate` for 32 (node table included); the node table alone; and
//! `evaluate_indexed` from the log's path-space index (default depth) for 1, 8 and 32. With
//! `PATHLOG_BENCH_LOG`, also both passes with their images reused from the previous run (an
//! [`ImagePool`], as a batch of frames runs: no fresh pages to fault in).

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pathlog::eval::{self, EvalOptions, ImagePool, NodeMatches};
use pathlog::event::{Alphabet, Event, EventType, LightId, MaterialId, ObjectId, Scatter};
use pathlog::log::reader::LogReader;
use pathlog::log::writer::{LogWriter, WriterOptions};
use pathlog::log::{BlockCodec, NodeId, PixelId, RenderInfo};
use pathlog::lpe::{CompileOptions, Dialect, LpeSet, LpeSpec, presets};
use rayon::prelude::*;

mod common;
use common::{hash, unit};

const W: u32 = 1920;
const H: u32 = 1080;
const TILE: u32 = 64;
const POOL: usize = 4000;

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
        "glass_ball",
    ] {
        a.objects.intern(o);
    }
    for m in ["white", "red", "green", "glass", "coat"] {
        a.materials.intern(m);
    }
    a.lights.intern("key");
    a.lights.intern("fill");
    a
}

/// A pool of distinct complete paths.
fn path_pool() -> Vec<Vec<Event>> {
    let kinds = [
        (EventType::Reflect, Scatter::Diffuse),
        (EventType::Reflect, Scatter::Diffuse),
        (EventType::Reflect, Scatter::Diffuse),
        (EventType::Reflect, Scatter::Glossy),
        (EventType::Reflect, Scatter::Singular),
        (EventType::Transmit, Scatter::Singular),
    ];
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    let mut k = 0u64;
    while out.len() < POOL {
        k += 1;
        let r = hash(k);
        let depth = 1 + (r % 5) as usize;
        let mut p = vec![Event::camera()];
        for d in 0..depth {
            let s = hash(r ^ ((d as u64 + 1) * 0x9E37));
            let (ty, sc) = kinds[(s % kinds.len() as u64) as usize];
            let mut e = Event::new(ty, sc);
            let object = ((s >> 8) % 8) as u32;
            e.object = Some(ObjectId(object));
            // The first surface's material is its object's, as in a scene.
            e.material = Some(MaterialId(if d == 0 {
                object % 4
            } else {
                ((s >> 16) % 4) as u32
            }));
            p.push(e);
        }
        p.push(match (r >> 20) % 20 {
            0 => Event::background(),
            1 => {
                let mut e = Event::new(EventType::Emissive, Scatter::None);
                e.object = Some(ObjectId(1));
                e
            }
            n => Event::light(Some(LightId((n % 2) as u32))),
        });
        if seen.insert(format!("{p:?}")) {
            out.push(p);
        }
    }
    out
}

/// Writes the log; returns its path and entries.
fn write(dir: &Path, codec: BlockCodec) -> (PathBuf, u64) {
    let a = alphabet();
    let path = dir.join(format!("eval-bench-{codec:?}.plog"));
    let info = RenderInfo {
        width: W,
        height: H,
        spp: 1,
        sample_range: (0, 1),
        ..RenderInfo::default()
    };
    let opts = WriterOptions {
        codec,
        ..WriterOptions::default()
    };
    let w = LogWriter::create(&path, info, &a, opts).expect("create");
    // The pool grouped by the object of the first hit: a pixel sees one object first, as in
    // a render (8 regions of the image, one per object).
    let mut by_first: Vec<Vec<NodeId>> = vec![Vec::new(); 8];
    for p in path_pool() {
        let o = p
            .get(1)
            .and_then(|e| e.object)
            .map_or(0, |o| o.0 as usize % 8);
        let node = w.trie().path(&p);
        by_first[o].push(node);
    }
    let tiles: Vec<(u32, u32)> = (0..H.div_ceil(TILE))
        .flat_map(|ty| (0..W.div_ceil(TILE)).map(move |tx| (tx, ty)))
        .collect();
    tiles.par_iter().for_each(|&(tx, ty)| {
        let mut b = w.new_block();
        for y in ty * TILE..((ty + 1) * TILE).min(H) {
            for x in tx * TILE..((tx + 1) * TILE).min(W) {
                let p = PixelId::new(x, y, W);
                let seed = u64::from(p.0) << 8;
                let n = 10 + hash(seed) % 21;
                for i in 0..n {
                    let r = hash(seed | i);
                    // Skewed choice: short, common paths are picked more often.
                    let u = unit(r);
                    let pool = &by_first[((x / 240 + (y / 270) * 8) % 8) as usize];
                    let node = pool[((u * u) * pool.len() as f32) as usize % pool.len()];
                    let v = unit(r ^ 0x55) * 0.5;
                    b.add(p, node, 0, [v, v * 0.9, v * 0.7]);
                }
                b.add_samples(p, 1);
            }
        }
        w.submit(b).expect("submit");
    });
    let summary = w.finish().expect("finish");
    (path, summary.header.counts.entries)
}

/// `n` expressions: every preset (parameters filled with scene labels), then variations.
fn specs(n: usize) -> Vec<LpeSpec> {
    let mut out = Vec::new();
    let push = |out: &mut Vec<LpeSpec>, name: String, text: String| {
        let expr = pathlog::lpe::parse::parse(&text, Dialect::VRay)
            .expect("parses")
            .expr;
        out.push(LpeSpec {
            name,
            expr,
            lights: None,
        });
    };
    push(
        &mut out,
        "gi".into(),
        presets::resolve("gi").expect("gi").expr,
    );
    for p in presets::all() {
        if p.name == "gi" {
            continue;
        }
        let spec = if p.params.is_empty() {
            p.name.to_string()
        } else {
            let args: Vec<&str> = p
                .params
                .iter()
                .map(|q| match p.param_kind(q) {
                    presets::ParamKind::Material => "red",
                    _ => "floor",
                })
                .collect();
            format!("{}:{}", p.name, args.join(","))
        };
        let r = presets::resolve(&spec).expect("preset resolves");
        push(&mut out, p.name.to_string(), r.expr);
    }
    let mut i = 0;
    while out.len() < n {
        i += 1;
        let text = format!("C<RD>{{{}}}.*L", i % 4);
        push(&mut out, format!("x{i}"), text);
    }
    out.truncate(n);
    for (k, s) in out.iter_mut().enumerate() {
        s.name = format!("e{k}");
    }
    out
}

fn memory_scan(data: &[u8]) -> u64 {
    data.par_chunks(1 << 20)
        .map(|ch| {
            ch.chunks_exact(8)
                .map(|w| u64::from_le_bytes(w.try_into().expect("8")))
                .fold(0u64, u64::wrapping_add)
        })
        .reduce(|| 0, u64::wrapping_add)
}

/// The same measurements on an existing log (`PATHLOG_BENCH_LOG=frame.plog`, e.g. a render
/// of the Cornell box at 1920 × 1080): the floor, the flat pass and the pass from the log's
/// index (built at the default depth if the log has none) for 1, 8 and 32 expressions.
fn bench_log(c: &mut Criterion, path: &Path) {
    let r = LogReader::open(path).expect("open PATHLOG_BENCH_LOG");
    let entries = r.header().counts.entries;
    let ix_path = pathlog::log::index::sidecar_path(path);
    let ix = match pathlog::log::index::IndexReader::open(&ix_path, &r) {
        Ok(ix) => ix,
        Err(_) => {
            let depth = pathlog::log::index::DEFAULT_DEPTH;
            pathlog::log::index::build_index(&r, depth, &ix_path, &|_| {}).expect("index");
            pathlog::log::index::IndexReader::open(&ix_path, &r).expect("index opens")
        }
    };
    eprintln!(
        "{}: {entries} entries, {} bytes; index depth {}, {} records, {} bytes",
        path.display(),
        r.file_len(),
        ix.header().depth,
        ix.header().records,
        ix.file_len()
    );
    let file = std::fs::read(path).expect("read");
    let first = r.blocks().first().map_or(0, |b| b.offset as usize);
    let end = r.blocks().last().map_or(0, |b| (b.offset + b.len) as usize);
    let bytes = &file[first..end];
    let opts = EvalOptions {
        beauty_image: false,
        ..EvalOptions::default()
    };
    let mut g = c.benchmark_group("eval_log");
    g.sample_size(10);
    g.throughput(Throughput::Elements(entries));
    g.bench_function("memory_scan_floor", |b| {
        b.iter(|| black_box(memory_scan(bytes)))
    });
    for n in [1usize, 8, 32] {
        let set = LpeSet::compile(&specs(n), r.alphabet(), &CompileOptions::default())
            .expect("compiles")
            .set;
        let m = NodeMatches::build(&set, r.trie());
        g.bench_function(format!("flat_{n}_expressions"), |b| {
            b.iter(|| black_box(eval::evaluate_with(&r, &set, &m, &opts).expect("eval")))
        });
        let once = eval::evaluate_indexed(&r, &ix, &set, &m, &opts).expect("eval");
        let u = once.index.as_ref().expect("index use");
        eprintln!(
            "indexed, {n} expressions: {} of {} pixels from the index",
            u.pixels_from_index,
            u.pixels_from_index + u.pixels_from_log
        );
        g.bench_function(format!("indexed_{n}_expressions"), |b| {
            b.iter(|| black_box(eval::evaluate_indexed(&r, &ix, &set, &m, &opts).expect("eval")))
        });
        // As a batch of frames runs: the images of the previous evaluation reused.
        let pool = ImagePool::new();
        let pooled = EvalOptions {
            images: Some(pool.clone()),
            ..opts.clone()
        };
        g.bench_function(format!("indexed_{n}_expressions_reused_images"), |b| {
            b.iter(|| {
                let mut ev = eval::evaluate_indexed(&r, &ix, &set, &m, &pooled).expect("eval");
                pool.recycle(&mut ev);
                black_box(ev)
            })
        });
        g.bench_function(format!("flat_{n}_expressions_reused_images"), |b| {
            b.iter(|| {
                let mut ev = eval::evaluate_with(&r, &set, &m, &pooled).expect("eval");
                pool.recycle(&mut ev);
                black_box(ev)
            })
        });
        pool.clear();
        if n == 1 {
            g.bench_function("node_table_1", |b| {
                b.iter(|| black_box(NodeMatches::build(&set, r.trie())))
            });
        }
    }
    g.finish();
}

fn bench(c: &mut Criterion) {
    if let Some(p) = std::env::var_os("PATHLOG_BENCH_LOG") {
        bench_log(c, Path::new(&p));
        return;
    }
    let dir = std::env::temp_dir().join(format!("pathlog-eval-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut codecs = vec![BlockCodec::Raw];
    if std::env::var_os("PATHLOG_BENCH_RAW_ONLY").is_none() {
        codecs.push(BlockCodec::Zstd(1));
    }
    for codec in codecs {
        let t = std::time::Instant::now();
        let (path, entries) = write(&dir, codec);
        let r = LogReader::open(&path).expect("open");
        let c0 = &r.header().counts;
        let block_bytes: u64 = r.blocks().iter().map(|b| b.len).sum();
        eprintln!(
            "{codec:?}: {entries} entries ({:.1} per pixel), {} distinct paths, {} trie nodes, \
             {block_bytes} block bytes, written in {:.1} s",
            entries as f64 / f64::from(W * H),
            c0.distinct_paths,
            c0.trie_nodes,
            t.elapsed().as_secs_f64()
        );
        // The floor: the same block bytes, scanned in parallel from memory.
        let file = std::fs::read(&path).expect("read");
        let first = r.blocks().first().map_or(0, |b| b.offset as usize);
        let end = r.blocks().last().map_or(0, |b| (b.offset + b.len) as usize);
        let bytes = &file[first..end];

        let mut g = c.benchmark_group(format!("eval_{codec:?}"));
        g.sample_size(10);
        g.throughput(Throughput::Elements(entries));
        g.bench_function("memory_scan_floor", |b| {
            b.iter(|| black_box(memory_scan(bytes)))
        });
        // Decoding alone (block CRC, pixel varints, sort check; columns borrowed in place).
        g.bench_function("decode_only", |b| {
            b.iter(|| {
                let n: usize = r
                    .par_map_blocks(|_, v| v.len())
                    .into_iter()
                    .map(|x| x.expect("decodes"))
                    .sum();
                black_box(n)
            })
        });
        let opts = EvalOptions {
            beauty_image: false,
            ..EvalOptions::default()
        };
        for n in [1usize, 8, 32] {
            let set = LpeSet::compile(&specs(n), r.alphabet(), &CompileOptions::default())
                .expect("compiles")
                .set;
            let m = NodeMatches::build(&set, r.trie());
            g.bench_function(format!("eval_{n}_expressions"), |b| {
                b.iter(|| black_box(eval::evaluate_with(&r, &set, &m, &opts).expect("eval")))
            });
            if n == 1 {
                let mc = m.clone().with_loop(eval::InnerLoop::Direct);
                g.bench_function("eval_1_expression_direct_loop", |b| {
                    b.iter(|| black_box(eval::evaluate_with(&r, &set, &mc, &opts).expect("eval")))
                });
            }
            if n == 32 {
                g.bench_function("eval_32_with_node_table", |b| {
                    b.iter(|| black_box(eval::evaluate(&r, &set, &opts).expect("eval")))
                });
                g.bench_function("node_table_32", |b| {
                    b.iter(|| black_box(NodeMatches::build(&set, r.trie())))
                });
            }
        }
        // From the path-space index (raw blocks only: the index itself is always raw).
        if codec == BlockCodec::Raw {
            let ix_path = pathlog::log::index::sidecar_path(&path);
            let t = std::time::Instant::now();
            let depth = pathlog::log::index::DEFAULT_DEPTH;
            let s = pathlog::log::index::build_index(&r, depth, &ix_path, &|_| {})
                .expect("index builds");
            eprintln!(
                "index at depth {depth}: {} records ({:.2} per pixel), {} bytes ({:.1}% of the \
                 log), built in {:.2} s",
                s.header.records,
                s.header.records as f64 / f64::from(W * H),
                s.file_len,
                s.file_len as f64 * 100.0 / r.file_len() as f64,
                t.elapsed().as_secs_f64()
            );
            let ix = pathlog::log::index::IndexReader::open(&ix_path, &r).expect("index opens");
            for n in [1usize, 8, 32] {
                let set = LpeSet::compile(&specs(n), r.alphabet(), &CompileOptions::default())
                    .expect("compiles")
                    .set;
                let m = NodeMatches::build(&set, r.trie());
                let once = eval::evaluate_indexed(&r, &ix, &set, &m, &opts).expect("eval");
                let u = once.index.as_ref().expect("index use");
                eprintln!(
                    "indexed, {n} expressions: {} of {} pixels from the index, {} undecided keys",
                    u.pixels_from_index,
                    u.pixels_from_index + u.pixels_from_log,
                    u.undecided_keys
                );
                g.bench_function(format!("indexed_{n}_expressions"), |b| {
                    b.iter(|| {
                        black_box(eval::evaluate_indexed(&r, &ix, &set, &m, &opts).expect("eval"))
                    })
                });
            }
            let _ = std::fs::remove_file(&ix_path);
        }
        g.finish();
        drop(r);
        let _ = std::fs::remove_file(&path);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
