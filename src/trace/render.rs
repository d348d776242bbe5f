//! Rendering a [`World`] in parallel tiles: the beauty image, the in-render reference AOVs
//! and the path log, written through the public [`LogWriter`] API.
//!
//! Determinism: every random number is keyed by (seed, pixel, sample index)
//! ([`crate::trace::sampler`]), tiles are independent, and the log writer numbers the trie
//! and orders blocks canonically at finish, so the same seed gives the same image and the
//! same log bytes for any thread count and any tile order.
//!
//! In-render reference (`--reference-lpe`): as OSL's accumulator does, each path prefix
//! carries the DFA cursors of the compiled [`LpeSet`], stepped once per event as the path
//! grows; at each contribution the cursor is stepped over the terminator and the expressions
//! that accept add the contribution to their AOV. This shares nothing with the post-hoc
//! evaluator but the compiled expressions, so it is the oracle that checks it.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;

use crate::event::Event;
use crate::log::block::BlockBuilder;
use crate::log::{
    EventKey, LocalTrie, LogError, LogSummary, LogWriter, NodeId, PixelId, RenderInfo,
    WriterOptions,
};
use crate::lpe::set::Cursor;
use crate::lpe::{LpeSet, LpeSpec};
use crate::trace::integrator::{PathSink, TraceStats, pixel_seeds, trace_sample};
use crate::trace::sampler::PixelSeeds;
use crate::trace::world::World;

/// Edge length of a render tile, in pixels.
pub const TILE: u32 = 16;

/// What to render and where to write it.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// Samples per pixel of the full render.
    pub spp: u32,
    /// The sample indices to render, `[start, end)` (default `[0, spp)`).
    pub sample_range: (u32, u32),
    pub seed: u64,
    /// Worker threads (0 = rayon's default).
    pub threads: usize,
    /// Where to write the log, and how; `None` renders without a log.
    pub log: Option<(PathBuf, WriterOptions)>,
    /// The header's provenance fields (width, height, spp, sample range, max depth and seed
    /// are filled in by [`render`]).
    pub info: RenderInfo,
}

/// A finished render.
#[derive(Debug)]
pub struct RenderOutput {
    pub width: u32,
    pub height: u32,
    /// Mean radiance per pixel (row-major), over the rendered samples.
    pub beauty: Vec<[f32; 3]>,
    /// One AOV per reference expression, same layout as `beauty`.
    pub reference: Vec<Vec<[f32; 3]>>,
    pub log: Option<LogSummary>,
    pub stats: TraceStats,
    /// Samples traced (pixels × samples per pixel rendered).
    pub samples: u64,
    /// Wall time of the render loop, log finishing included.
    pub seconds: f64,
    /// The part of `seconds` spent finishing the log (0 without a log).
    pub log_finish_seconds: f64,
}

/// Why a render stopped.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("{0}")]
    Log(#[from] LogError),
    #[error("interrupted: nothing was written (the partial log was removed)")]
    Cancelled,
    #[error("cannot start {threads} worker threads: {message}")]
    Threads { threads: usize, message: String },
    #[error("bad render settings: {0}")]
    Settings(String),
}

/// The per-thread sink: trie nodes and DFA cursors per prefix, contributions into the tile's
/// block, beauty and reference sums into the pixel's accumulators.
struct TileSink<'a> {
    /// This thread's handle on the writer's trie (`None` without a log).
    trie: Option<LocalTrie<'a>>,
    /// [`World`] key → the trie's [`EventKey`] (`u32::MAX` until interned).
    event_keys: Vec<u32>,
    /// The `C` child of the root (`u32::MAX` until known).
    camera: u32,
    set: Option<&'a LpeSet>,
    block: Option<BlockBuilder>,
    pixel: PixelId,
    sample: u32,
    beauty: [f64; 3],
    reference: Vec<[f64; 3]>,
    accepted: Vec<bool>,
}

#[derive(Clone)]
struct Prefix {
    node: NodeId,
    cursor: Option<Cursor>,
}

/// Keeps each worker's sink on cache lines of its own (no false sharing between threads).
#[repr(align(128))]
struct Padded<T>(T);

/// World keys below this are mapped to the trie's event keys through a table.
const WORLD_KEYS: u64 = 1 << 16;

/// The trie's key of the event whose [`World`] key is `key` in `event_keys` (a sink's
/// table), if already interned.
#[inline(always)]
fn known_key(event_keys: &[u32], key: u64) -> Option<EventKey> {
    event_keys
        .get(key as usize)
        .filter(|&&k| k != u32::MAX)
        .map(|&k| EventKey(k))
}

impl TileSink<'_> {
    /// The child of `parent` by `e`, whose [`World`] key is `key`: inline when the key is
    /// interned and the node known to this thread's trie handle.
    #[inline(always)]
    fn child(&mut self, parent: NodeId, e: &Event, key: u64) -> NodeId {
        let Some(trie) = self.trie.as_mut() else {
            return parent;
        };
        if let Some(k) = known_key(&self.event_keys, key) {
            return trie.child_key(parent, k);
        }
        self.child_new_key(parent, e, key)
    }

    /// [`TileSink::child`] for a key not interned yet.
    #[inline(never)]
    fn child_new_key(&mut self, parent: NodeId, e: &Event, key: u64) -> NodeId {
        let Some(trie) = self.trie.as_mut() else {
            return parent;
        };
        // Keys are small (shape and lobe, or light); a huge one is interned every time.
        if key >= WORLD_KEYS {
            return trie.child(parent, *e);
        }
        let key = key as usize;
        if key >= self.event_keys.len() {
            self.event_keys.resize(key + 1, u32::MAX);
        }
        let event_key = trie.intern(*e);
        self.event_keys[key] = event_key.0;
        trie.child_key(parent, event_key)
    }

    /// The `C` child of the root.
    fn camera_node(&mut self) -> NodeId {
        let Some(trie) = self.trie.as_mut() else {
            return NodeId::ROOT;
        };
        if self.camera == u32::MAX {
            self.camera = trie.child(NodeId::ROOT, Event::camera()).0;
        }
        NodeId(self.camera)
    }
}

impl PathSink for TileSink<'_> {
    type Prefix = Prefix;

    fn camera(&mut self) -> Prefix {
        let cursor = self.set.map(|s| {
            let mut c = s.start();
            s.step(&mut c, &Event::camera());
            c
        });
        // The trie's root is an empty placeholder: every path starts with its `C` child.
        let node = self.camera_node();
        Prefix { node, cursor }
    }

    fn extend(&mut self, p: &Prefix, e: Event, key: u64) -> Prefix {
        let node = self.child(p.node, &e, key);
        let cursor = match (self.set, &p.cursor) {
            (Some(s), Some(c)) => {
                let mut c = c.clone();
                s.step(&mut c, &e);
                Some(c)
            }
            _ => None,
        };
        Prefix { node, cursor }
    }

    // Only the (prefix, lobe) entry: also prefetching the terminator's entry below it
    // before the shadow ray (a `get` of the child, then a prefetch) cost 1 % more
    // instructions, saved no cache misses and was no faster (measured 2026-12-14).
    #[inline(always)]
    fn prefetch(&mut self, p: &Prefix, key: u64) {
        let Some(trie) = self.trie.as_ref() else {
            return;
        };
        if let Some(e) = known_key(&self.event_keys, key) {
            trie.prefetch(p.node, e);
        }
    }

    fn contribute(&mut self, p: &Prefix, terminator: Event, key: u64, rgb: Vec3) {
        for (a, v) in self.beauty.iter_mut().zip(rgb.to_array()) {
            *a += f64::from(v);
        }
        if self.trie.is_some() {
            let node = self.child(p.node, &terminator, key);
            if let Some(block) = self.block.as_mut() {
                block.add(self.pixel, node, self.sample, rgb.to_array());
            }
        }
        if let (Some(s), Some(c)) = (self.set, &p.cursor) {
            let mut c = c.clone();
            s.step(&mut c, &terminator);
            s.accepted_into(&c, Some(&terminator), &mut self.accepted);
            for (acc, &yes) in self.reference.iter_mut().zip(&self.accepted) {
                if yes {
                    for (a, v) in acc.iter_mut().zip(rgb.to_array()) {
                        *a += f64::from(v);
                    }
                }
            }
        }
    }
}

/// Renders `world` with `options`; `reference` are the in-render reference expressions
/// (compiled against `world.alphabet`). `progress` is called from worker threads with the
/// number of samples finished so far; setting `cancel` stops the render at the next tile,
/// removes the partial log and returns [`RenderError::Cancelled`].
pub fn render(
    world: &World,
    options: &RenderOptions,
    reference: Option<&LpeSet>,
    progress: &(dyn Fn(u64) + Sync),
    cancel: &AtomicBool,
) -> Result<RenderOutput, RenderError> {
    let (width, height) = (world.camera.width, world.camera.height);
    let (s0, s1) = options.sample_range;
    if width == 0 || height == 0 {
        return Err(RenderError::Settings(format!(
            "image size {width}x{height}"
        )));
    }
    if s0 >= s1 || s1 > options.spp {
        return Err(RenderError::Settings(format!(
            "sample range [{s0}, {s1}) of {} samples per pixel",
            options.spp
        )));
    }
    let start = Instant::now();
    let writer = match &options.log {
        Some((path, wopts)) => {
            let mut info = options.info.clone();
            info.width = width;
            info.height = height;
            info.spp = options.spp;
            info.sample_range = options.sample_range;
            info.seed = options.seed;
            Some(LogWriter::create(path, info, &world.alphabet, *wopts)?)
        }
        None => None,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()
        .map_err(|e| RenderError::Threads {
            threads: options.threads,
            message: e.to_string(),
        })?;
    let tiles: Vec<(u32, u32)> = (0..height.div_ceil(TILE))
        .flat_map(|ty| (0..width.div_ceil(TILE)).map(move |tx| (tx * TILE, ty * TILE)))
        .collect();
    let n_ref = reference.map_or(0, |s| s.len());
    let npix = (width * height) as usize;
    let beauty = Mutex::new(vec![[0f32; 3]; npix]);
    let refs = Mutex::new(vec![vec![[0f32; 3]; npix]; n_ref]);
    let stats = Mutex::new(TraceStats::default());
    let done = AtomicU64::new(0);
    let failure: Mutex<Option<LogError>> = Mutex::new(None);
    let spp_here = s1 - s0;
    let inv = 1.0 / f64::from(spp_here);
    // One sink per worker thread for the whole render (rayon's `for_each_init` would make a
    // new one, with a cold trie cache, for every split of the tile list).
    let sinks: Vec<Padded<Mutex<TileSink>>> = (0..pool.current_num_threads())
        .map(|_| {
            Padded(Mutex::new(TileSink {
                trie: writer.as_ref().map(|w| w.trie().local()),
                event_keys: Vec::new(),
                camera: u32::MAX,
                set: reference,
                // One block per sink, emptied by each submission: its memory is reused.
                block: writer.as_ref().map(|w| w.new_block()),
                pixel: PixelId(0),
                sample: 0,
                beauty: [0.0; 3],
                reference: vec![[0.0; 3]; n_ref],
                accepted: Vec::with_capacity(n_ref),
            }))
        })
        .collect();
    pool.install(|| {
        tiles.par_iter().for_each(|&(x0, y0)| {
            if cancel.load(Ordering::Relaxed) {
                return;
            }
            let thread = rayon::current_thread_index().unwrap_or(0) % sinks.len();
            // Uncontended: only this worker thread locks its sink.
            let mut guard = sinks[thread].0.lock().unwrap_or_else(|e| e.into_inner());
            let sink = &mut *guard;
            let mut st = TraceStats::default();
            let mut seeds = PixelSeeds::default();
            let x1 = (x0 + TILE).min(width);
            let y1 = (y0 + TILE).min(height);
            let mut tile_beauty = Vec::with_capacity(((x1 - x0) * (y1 - y0)) as usize);
            let mut tile_ref = Vec::with_capacity(tile_beauty.capacity() * n_ref);
            for y in y0..y1 {
                for x in x0..x1 {
                    sink.pixel = PixelId::new(x, y, width);
                    sink.beauty = [0.0; 3];
                    sink.reference.iter_mut().for_each(|r| *r = [0.0; 3]);
                    pixel_seeds(world, options.seed, x, y, &mut seeds);
                    for s in s0..s1 {
                        sink.sample = s;
                        trace_sample(world, &seeds, x, y, s, sink, &mut st);
                    }
                    if let Some(b) = sink.block.as_mut() {
                        b.add_samples(sink.pixel, spp_here);
                    }
                    tile_beauty.push(sink.beauty.map(|v| (v * inv) as f32));
                    tile_ref.extend(sink.reference.iter().map(|r| r.map(|v| (v * inv) as f32)));
                }
            }
            if let (Some(w), Some(b)) = (writer.as_ref(), sink.block.as_mut())
                && let Err(e) = w.submit_and_clear(b)
            {
                cancel.store(true, Ordering::Relaxed);
                let mut f = failure.lock().unwrap_or_else(|e| e.into_inner());
                f.get_or_insert(e);
                return;
            }
            {
                let mut img = beauty.lock().unwrap_or_else(|e| e.into_inner());
                let mut k = 0;
                for y in y0..y1 {
                    for x in x0..x1 {
                        img[(y * width + x) as usize] = tile_beauty[k];
                        k += 1;
                    }
                }
            }
            if n_ref > 0 {
                let mut layers = refs.lock().unwrap_or_else(|e| e.into_inner());
                let mut k = 0;
                for y in y0..y1 {
                    for x in x0..x1 {
                        for layer in layers.iter_mut() {
                            layer[(y * width + x) as usize] = tile_ref[k];
                            k += 1;
                        }
                    }
                }
            }
            {
                let mut t = stats.lock().unwrap_or_else(|e| e.into_inner());
                t.rays += st.rays;
                t.shadow_rays += st.shadow_rays;
                t.contributions += st.contributions;
            }
            let n = u64::from((x1 - x0) * (y1 - y0)) * u64::from(spp_here);
            progress(done.fetch_add(n, Ordering::Relaxed) + n);
        });
    });
    drop(sinks);
    if let Some(e) = failure.into_inner().unwrap_or_else(|e| e.into_inner()) {
        if let Some(w) = writer {
            w.abort();
        }
        return Err(RenderError::Log(e));
    }
    if cancel.load(Ordering::Relaxed) {
        if let Some(w) = writer {
            w.abort();
        }
        return Err(RenderError::Cancelled);
    }
    let finish_start = Instant::now();
    let log = match writer {
        // In the render's pool: the writer encodes the final blocks in parallel.
        Some(w) => match pool.install(|| w.finish_or_cancel(cancel)) {
            Ok(s) => Some(s),
            Err(e) if e.kind == crate::log::LogErrorKind::Cancelled => {
                return Err(RenderError::Cancelled);
            }
            Err(e) => return Err(e.into()),
        },
        None => None,
    };
    let log_finish_seconds = if log.is_some() {
        finish_start.elapsed().as_secs_f64()
    } else {
        0.0
    };
    Ok(RenderOutput {
        width,
        height,
        beauty: beauty.into_inner().unwrap_or_else(|e| e.into_inner()),
        reference: refs.into_inner().unwrap_or_else(|e| e.into_inner()),
        log,
        stats: stats.into_inner().unwrap_or_else(|e| e.into_inner()),
        samples: u64::from(width) * u64::from(height) * u64::from(spp_here),
        seconds: start.elapsed().as_secs_f64(),
        log_finish_seconds,
    })
}

/// Compiles the reference expressions against the world's alphabet, with the warnings
/// `eval` would give for them (unknown labels, expressions that can match no path).
pub fn compile_reference(
    world: &World,
    specs: &[LpeSpec],
) -> Result<Option<crate::lpe::set::Compiled>, crate::lpe::CompileError> {
    if specs.is_empty() {
        return Ok(None);
    }
    LpeSet::compile(
        specs,
        &world.alphabet,
        &crate::lpe::CompileOptions::default(),
    )
    .map(Some)
}
