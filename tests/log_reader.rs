//! The log reader: round trips through the writer (every mode × colour codec × block codec,
//! bit-exact read-back, random access by pixel, pixel-range lookup), corruption (a flipped
//! byte anywhere is an error naming the structure, or a problem `verify` reports), truncation
//! (strict open refuses, salvage returns exactly the blocks before the cut), forged lengths
//! (bounded allocation, measured), property tests over arbitrary bytes and mutated logs, and
//! the `pathlog info` / `pathlog verify` commands.
// The counting allocator below needs `unsafe impl GlobalAlloc`; nothing else here is unsafe.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::LazyLock;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use half::f16;
use pathlog::event::{Alphabet, EventString};
use pathlog::log::block::PixelData;
use pathlog::log::format::{
    ALIGN, BLOCK_HEADER_LEN, BlockHeader, BlockIndexEntry, FOOTER_LEN, FRAME_LEN, Footer,
    LogCounts, MAGIC, SECTION_HEADER, SECTION_INDEX, SECTION_TRIE, SectionFrame, VERSION, align_up,
    crc32,
};
use pathlog::log::{
    BlockCodec, ColourCodec, LogError, LogErrorKind, LogHeader, LogMode, LogReader, LogWriter,
    NodeId, PixelId, RenderInfo, ValuePolicy, WriterOptions,
};
use proptest::prelude::*;

// ---------------------------------------------------------------------------------------
// A counting allocator: the largest single allocation made on the measuring thread.

struct Counting;

thread_local! {
    static TRACK: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = TRACK.try_with(|t| {
        if t.get() {
            let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Runs `f` and returns its result and the largest single allocation it made on this thread.
fn largest_allocation<R>(f: impl FnOnce() -> R) -> (R, usize) {
    LARGEST.with(|l| l.set(0));
    TRACK.with(|t| t.set(true));
    let r = f();
    TRACK.with(|t| t.set(false));
    (r, LARGEST.with(|l| l.get()))
}

// ---------------------------------------------------------------------------------------
// Helpers

/// A fresh folder, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static N: AtomicU64 = AtomicU64::new(0);
        let dir = std::env::temp_dir().join(format!(
            "pathlog-reader-{name}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// SplitMix64: deterministic test data.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

const PATHS: [&str; 9] = [
    "C<L'key'>",
    "CB",
    "C<RD'floor''mwhite'><L'key'>",
    "C<RD'floor''mwhite'><L'fill'>",
    "C<RD'floor''mwhite'><RG'wall''mred'>B",
    "C<RG'wall''mred'><L'key'>",
    "C<TS'glass''mglass'><TS'glass''mglass'><L'key'>",
    "C<RD'floor''mwhite'><RD'wall''mred'><RD'floor''mwhite'><L'fill'>",
    "C<RD'wall''mred''mcoat'><L'key'>",
];

fn scene() -> (Alphabet, Vec<EventString>) {
    let mut a = Alphabet::new();
    let paths = PATHS
        .iter()
        .map(|p| EventString::parse(p, &mut a).unwrap())
        .collect();
    (a, paths)
}

/// What a log is made of.
#[derive(Debug, Clone)]
struct Spec {
    width: u32,
    height: u32,
    tile: (u32, u32),
    /// Percentage of pixels rendered.
    density: u64,
    /// Most contributions (aggregated: paths) per pixel.
    per_pixel: u64,
    crop: Option<(u32, u32, u32, u32)>,
    mode: LogMode,
    colour: ColourCodec,
    codec: BlockCodec,
    policy: ValuePolicy,
    seed: u64,
}

impl Spec {
    fn small(mode: LogMode, colour: ColourCodec, codec: BlockCodec) -> Spec {
        Spec {
            width: 12,
            height: 6,
            tile: (4, 3),
            density: 80,
            per_pixel: 4,
            crop: None,
            mode,
            colour,
            codec,
            policy: ValuePolicy::Keep,
            seed: 1,
        }
    }
}

/// One expected entry: path index, sample, colour.
type Want = (usize, u32, [f32; 3]);

/// A written log and what it must read back as.
struct Written {
    path: PathBuf,
    /// Per pixel: sample count and entries (colours as the colour codec stores them).
    pixels: BTreeMap<u32, (u32, Vec<Want>)>,
    counts: LogCounts,
    path_names: Vec<String>,
}

fn special(rng: &mut Rng) -> f32 {
    match rng.below(9) {
        0 => f32::NAN,
        1 => f32::INFINITY,
        2 => f32::NEG_INFINITY,
        3 => -0.75,
        4 => 1.0e6,
        5 => 3.0e-7,
        6 => 7.0e4,
        7 => -0.0,
        _ => f32::from_bits(rng.next() as u32),
    }
}

/// A colour whose f64 sums are exact in any order (so aggregation is order-independent).
fn dyadic(rng: &mut Rng) -> [f32; 3] {
    [0, 1, 2].map(|_| rng.below(4096) as f32 / 64.0)
}

fn needs_escape(v: f32) -> bool {
    !v.is_finite() || !(0.0..=65_504.0).contains(&v) || (v != 0.0 && v < 6.103_515_6e-5)
}

/// The colour as the log stores it.
fn stored(colour: ColourCodec, rgb: [f32; 3]) -> [f32; 3] {
    match colour {
        ColourCodec::F32 => rgb,
        ColourCodec::F16 if rgb.iter().any(|&v| needs_escape(v)) => rgb,
        ColourCodec::F16 => rgb.map(|v| f16::from_f32(v).to_f32()),
    }
}

fn is_dropped(policy: ValuePolicy, rgb: [f32; 3]) -> (bool, bool, bool) {
    let nonfinite = rgb.iter().any(|v| !v.is_finite());
    let negative = !nonfinite && rgb.iter().any(|&v| v < 0.0);
    let dropped = policy == ValuePolicy::DropAndCount && (nonfinite || negative);
    (nonfinite, negative, dropped)
}

/// The header of a one-sample `width` × `height` render, otherwise default.
fn one_sample_info(width: u32, height: u32) -> RenderInfo {
    RenderInfo {
        width,
        height,
        spp: 1,
        sample_range: (0, 1),
        ..RenderInfo::default()
    }
}

fn write_log(spec: &Spec, path: &Path) -> Written {
    let (alphabet, paths) = scene();
    let info = RenderInfo {
        width: spec.width,
        height: spec.height,
        spp: 4,
        sample_range: (0, 4),
        scene_path: "scenes/cbox.xml".into(),
        scene_hash: "abc123".into(),
        max_depth: 5,
        seed: spec.seed,
        filter: "box".into(),
        crop: spec.crop,
        software: "pathlog tests".into(),
        ..RenderInfo::default()
    };
    let opts = WriterOptions {
        mode: spec.mode,
        colour: spec.colour,
        codec: spec.codec,
        policy: spec.policy,
    };
    let writer = LogWriter::create(path, info, &alphabet, opts).unwrap();
    let nodes: Vec<NodeId> = paths
        .iter()
        .map(|p| writer.trie().path(p.events()))
        .collect();
    let (x0, y0, x1, y1) = spec.crop.unwrap_or((0, 0, spec.width, spec.height));
    let mut rng = Rng(spec.seed);
    let mut counts = LogCounts::default();
    let mut pixels: BTreeMap<u32, (u32, Vec<Want>)> = BTreeMap::new();
    // Per pixel: the contributions given, in order.
    let mut given: BTreeMap<u32, (u32, Vec<Want>)> = BTreeMap::new();
    for y in y0..y1 {
        for x in x0..x1 {
            if rng.below(100) >= spec.density {
                continue;
            }
            let p = y * spec.width + x;
            let samples = 1 + rng.below(3) as u32;
            let mut list = Vec::new();
            match spec.mode {
                LogMode::Aggregated => {
                    for _ in 0..rng.below(spec.per_pixel + 1) {
                        let k = rng.below(paths.len() as u64) as usize;
                        if list.iter().any(|w: &Want| w.0 == k) {
                            continue;
                        }
                        if rng.below(5) == 0 {
                            list.push((k, 0, [special(&mut rng), 0.5, special(&mut rng)]));
                        } else {
                            for _ in 0..1 + rng.below(3) {
                                list.push((k, 0, dyadic(&mut rng)));
                            }
                        }
                    }
                }
                LogMode::Samples => {
                    for _ in 0..rng.below(spec.per_pixel + 1) {
                        let k = rng.below(paths.len() as u64) as usize;
                        let s = rng.below(4) as u32;
                        let rgb = if rng.below(4) == 0 {
                            [special(&mut rng), 1.0, special(&mut rng)]
                        } else {
                            [0, 1, 2].map(|_| f32::from_bits(rng.next() as u32 & 0x3fff_ffff))
                        };
                        list.push((k, s, rgb));
                        if rng.below(8) == 0 {
                            // The same path twice in one sample (two light samples).
                            list.push((k, s, dyadic(&mut rng)));
                        }
                    }
                }
            }
            given.insert(p, (samples, list));
        }
    }
    for (&p, (samples, list)) in &given {
        let mut kept: Vec<Want> = Vec::new();
        for &(k, s, rgb) in list {
            counts.contributions += 1;
            let (nf, neg, drop) = is_dropped(spec.policy, rgb);
            counts.nonfinite += u64::from(nf);
            counts.negative += u64::from(neg);
            counts.dropped += u64::from(drop);
            if !drop {
                kept.push((k, s, rgb));
            }
        }
        let entries: Vec<Want> = match spec.mode {
            LogMode::Aggregated => {
                let mut sums: BTreeMap<usize, [f64; 3]> = BTreeMap::new();
                for (k, _, rgb) in kept {
                    let s = sums.entry(k).or_insert([0.0; 3]);
                    for c in 0..3 {
                        s[c] += f64::from(rgb[c]);
                    }
                }
                sums.into_iter()
                    .map(|(k, s)| (k, 0, s.map(|v| v as f32)))
                    .collect()
            }
            LogMode::Samples => kept,
        };
        let entries = entries
            .into_iter()
            .map(|(k, s, rgb)| (k, s, stored(spec.colour, rgb)))
            .collect();
        pixels.insert(p, (*samples, entries));
    }
    // Tiles, submitted from two threads in a shuffled order.
    let mut tiles = Vec::new();
    for ty in (0..spec.height).step_by(spec.tile.1 as usize) {
        for tx in (0..spec.width).step_by(spec.tile.0 as usize) {
            tiles.push((tx, ty));
        }
    }
    for i in (1..tiles.len()).rev() {
        tiles.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let next = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                loop {
                    let t = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(tx, ty)) = tiles.get(t) else { break };
                    let mut block = writer.new_block();
                    for y in ty..(ty + spec.tile.1).min(spec.height) {
                        for x in tx..(tx + spec.tile.0).min(spec.width) {
                            let p = y * spec.width + x;
                            if let Some((samples, list)) = given.get(&p) {
                                for &(k, s, rgb) in list {
                                    block.add(PixelId(p), nodes[k], s, rgb);
                                }
                                block.add_samples(PixelId(p), *samples);
                            }
                        }
                    }
                    writer.submit(block).unwrap();
                }
            });
        }
    });
    let summary = writer.finish().unwrap();
    counts.pixels = pixels.len() as u64;
    counts.entries = pixels.values().map(|(_, e)| e.len() as u64).sum();
    counts.samples = pixels.values().map(|(s, _)| u64::from(*s)).sum();
    let c = &summary.header.counts;
    counts.trie_nodes = c.trie_nodes;
    counts.distinct_paths = c.distinct_paths;
    counts.blocks = c.blocks;
    Written {
        path: path.to_path_buf(),
        pixels,
        counts,
        path_names: paths
            .iter()
            .map(|p| p.display(&alphabet).to_string())
            .collect(),
    }
}

/// Canonical form of an entry for comparison: path text, sample, colour bits (any NaN alike).
fn canon(path: &str, sample: u32, rgb: [f32; 3]) -> (String, u32, [u32; 3]) {
    let bits = rgb.map(|v| if v.is_nan() { 0x7fc0_0000 } else { v.to_bits() });
    (path.to_string(), sample, bits)
}

fn node_names(r: &LogReader) -> Vec<String> {
    (0..r.trie().len() as u32)
        .map(|n| {
            r.trie()
                .event_string(NodeId(n))
                .display(r.alphabet())
                .to_string()
        })
        .collect()
}

fn pixel_matches(w: &Written, names: &[String], got: &PixelData) -> bool {
    let Some((samples, want)) = w.pixels.get(&got.pixel) else {
        return false;
    };
    let mut a: Vec<_> = want
        .iter()
        .map(|&(k, s, rgb)| canon(&w.path_names[k], s, rgb))
        .collect();
    let mut b: Vec<_> = got
        .entries
        .iter()
        .map(|e| canon(&names[e.node as usize], e.sample, e.rgb))
        .collect();
    a.sort();
    b.sort();
    *samples == got.samples && a == b
}

/// Everything the reader must give back for a written log.
fn check_round_trip(w: &Written, spec: &Spec) {
    let r = LogReader::open(&w.path).unwrap();
    let c = &r.header().counts;
    assert_eq!(*c, w.counts, "{spec:?}");
    assert_eq!(r.header().mode, spec.mode);
    assert_eq!(r.header().colour, spec.colour);
    let names = node_names(&r);
    // Every block, decoded in parallel: entries sorted by node id within each pixel.
    let decoded = r.par_map_blocks(|i, v| (i, v.to_pixels()));
    let mut seen = 0;
    for (k, d) in decoded.into_iter().enumerate() {
        let (i, pixels) = d.unwrap();
        assert_eq!(i, k);
        let e = &r.blocks()[i];
        assert_eq!(e.n_pixels as usize, pixels.len());
        for p in &pixels {
            assert!(pixel_matches(w, &names, p), "pixel {} {spec:?}", p.pixel);
            assert!(p.entries.windows(2).all(|x| x[0].node <= x[1].node));
            assert!((e.first_pixel..=e.last_pixel).contains(&p.pixel));
            seen += 1;
        }
    }
    assert_eq!(seen, w.pixels.len());
    // Random access, every pixel.
    for y in 0..spec.height {
        for x in 0..spec.width {
            let id = y * spec.width + x;
            match r.pixel(x, y).unwrap() {
                Some(p) => {
                    assert_eq!(p.pixel, id);
                    assert!(pixel_matches(w, &names, &p), "pixel ({x}, {y}) {spec:?}");
                }
                None => assert!(!w.pixels.contains_key(&id), "pixel ({x}, {y}) lost"),
            }
        }
    }
    assert!(r.pixel(spec.width, 0).is_err());
    assert!(r.pixel(0, spec.height).is_err());
    // blocks_for_pixels against a brute-force search.
    let n = spec.width * spec.height;
    let mut rng = Rng(spec.seed ^ 0x55);
    for _ in 0..40 {
        let a = rng.below(u64::from(n) + 2) as u32;
        let b = a + rng.below(u64::from(n) / 2 + 2) as u32;
        let got = r.blocks_for_pixels(a..b);
        let want: Vec<usize> = (0..r.blocks().len())
            .filter(|&i| {
                let e = &r.blocks()[i];
                a < b && e.first_pixel < b && e.last_pixel >= a
            })
            .collect();
        assert_eq!(got.clone().collect::<Vec<_>>(), want, "{a}..{b}");
    }
    let v = r.verify();
    assert!(v.ok, "{:?}", v.problems);
    assert_eq!(v.blocks_checked, r.blocks().len());
    assert_eq!(v.entries, c.entries);
    assert_eq!(v.sizes, r.segment_sizes());
    let (s, report) = LogReader::open_salvage(&w.path).unwrap();
    assert_eq!(s.blocks(), r.blocks());
    assert!(report.damaged.is_empty() && report.footer_ok && report.missing_pixels == 0);
}

/// The layout of a finished log, from the format's primitives (independent of the reader).
struct Regions {
    header: (u64, u64),
    trie: (u64, u64),
    /// (offset, header end, payload end) per block.
    blocks: Vec<(u64, u64, u64)>,
    index: (u64, u64),
    footer: u64,
}

fn regions(bytes: &[u8]) -> Regions {
    let section = |at: u64, kind| {
        let f = SectionFrame::from_bytes(&bytes[at as usize..], kind, at).unwrap();
        (at, at + FRAME_LEN as u64 + f.stored_len)
    };
    let footer = bytes.len() as u64 - FOOTER_LEN as u64;
    let f = Footer::from_bytes(&bytes[footer as usize..], footer).unwrap();
    let header = section(f.header_offset, SECTION_HEADER);
    let trie = section(f.trie_offset, SECTION_TRIE);
    let index = section(f.index_offset, SECTION_INDEX);
    let mut blocks = Vec::new();
    let mut at = f.first_block_offset;
    while at < f.index_offset {
        let h = BlockHeader::from_bytes(&bytes[at as usize..], at).unwrap();
        let end = at + BLOCK_HEADER_LEN as u64 + h.stored_len;
        blocks.push((at, at + BLOCK_HEADER_LEN as u64, end));
        at = align_up(end);
    }
    Regions {
        header,
        trie,
        blocks,
        index,
        footer,
    }
}

fn block_pixels(r: &LogReader) -> BTreeMap<u64, Vec<PixelData>> {
    (0..r.blocks().len())
        .map(|i| (r.blocks()[i].offset, r.block(i).unwrap().to_pixels()))
        .collect()
}

fn same_pixels(a: &[PixelData], b: &[PixelData]) -> bool {
    let bits = |p: &[PixelData]| -> Vec<_> {
        p.iter()
            .map(|p| {
                let e: Vec<_> = p
                    .entries
                    .iter()
                    .map(|e| (e.node, e.sample, e.rgb.map(f32::to_bits)))
                    .collect();
                (p.pixel, p.samples, e)
            })
            .collect()
    };
    bits(a) == bits(b)
}

fn is_kind(e: &LogError, f: impl Fn(&LogErrorKind) -> bool) -> bool {
    f(&e.kind)
}

// ---------------------------------------------------------------------------------------
// Round trips

#[test]
fn every_mode_colour_and_codec_round_trips() {
    let dir = TempDir::new("rt");
    for mode in [LogMode::Aggregated, LogMode::Samples] {
        for colour in [ColourCodec::F32, ColourCodec::F16] {
            for codec in [BlockCodec::Raw, BlockCodec::Zstd(1)] {
                for policy in [ValuePolicy::Keep, ValuePolicy::DropAndCount] {
                    let spec = Spec {
                        width: 24,
                        height: 16,
                        tile: (8, 8),
                        density: 85,
                        per_pixel: 6,
                        policy,
                        seed: 7,
                        ..Spec::small(mode, colour, codec)
                    };
                    let name = format!("{mode:?}-{colour:?}-{codec:?}-{policy:?}.plog");
                    let w = write_log(&spec, &dir.path(&name));
                    check_round_trip(&w, &spec);
                }
            }
        }
    }
}

#[test]
fn crop_windows_and_row_blocks_round_trip() {
    let dir = TempDir::new("crop");
    let spec = Spec {
        width: 40,
        height: 9,
        tile: (40, 1),
        crop: Some((5, 2, 31, 8)),
        density: 100,
        ..Spec::small(LogMode::Aggregated, ColourCodec::F32, BlockCodec::Zstd(3))
    };
    let w = write_log(&spec, &dir.path("crop.plog"));
    check_round_trip(&w, &spec);
    let r = LogReader::open(&w.path).unwrap();
    assert_eq!(r.blocks().len(), 6);
    assert_eq!(r.blocks_for_pixels(0..80), 0..0);
    assert_eq!(r.pixel(4, 2).unwrap(), None);
}

#[test]
fn raw_blocks_are_read_in_place() {
    let dir = TempDir::new("zerocopy");
    let spec = Spec::small(LogMode::Samples, ColourCodec::F32, BlockCodec::Raw);
    let w = write_log(&spec, &dir.path("raw.plog"));
    let r = LogReader::open(&w.path).unwrap();
    use pathlog::log::block::{ColourColumn, NodeColumn};
    use std::borrow::Cow;
    for i in 0..r.blocks().len() {
        let v = r.block(i).unwrap();
        assert!(matches!(v.nodes, NodeColumn::U16(Cow::Borrowed(_))));
        assert!(matches!(v.colours, ColourColumn::F32(Cow::Borrowed(_))));
        assert!(matches!(v.samples, Some(Cow::Borrowed(_))));
    }
}

#[test]
fn a_log_without_blocks_opens_and_verifies() {
    let dir = TempDir::new("empty");
    let spec = Spec {
        density: 0,
        ..Spec::small(LogMode::Aggregated, ColourCodec::F32, BlockCodec::Zstd(1))
    };
    let w = write_log(&spec, &dir.path("empty.plog"));
    let r = LogReader::open(&w.path).unwrap();
    assert!(r.blocks().is_empty());
    assert_eq!(r.blocks_for_pixels(0..100), 0..0);
    assert_eq!(r.pixel(1, 1).unwrap(), None);
    let v = r.verify();
    assert!(v.ok, "{:?}", v.problems);
    let (s, rep) = LogReader::open_salvage(&w.path).unwrap();
    assert!(s.blocks().is_empty() && rep.damaged.is_empty() && rep.footer_ok);
}

fn spec_strategy() -> impl Strategy<Value = Spec> {
    (
        (1u32..14, 1u32..10, 1u32..8, 1u32..8),
        (0u64..=100, 0u64..6),
        prop_oneof![Just(LogMode::Aggregated), Just(LogMode::Samples)],
        prop_oneof![Just(ColourCodec::F32), Just(ColourCodec::F16)],
        prop_oneof![Just(BlockCodec::Raw), Just(BlockCodec::Zstd(1))],
        prop_oneof![Just(ValuePolicy::Keep), Just(ValuePolicy::DropAndCount)],
        any::<u64>(),
    )
        .prop_map(
            |((width, height, tw, th), (density, per_pixel), mode, colour, codec, policy, seed)| {
                Spec {
                    width,
                    height,
                    tile: (tw, th),
                    density,
                    per_pixel,
                    crop: None,
                    mode,
                    colour,
                    codec,
                    policy,
                    seed,
                }
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn random_logs_round_trip(spec in spec_strategy()) {
        let dir = TempDir::new("prop-rt");
        let w = write_log(&spec, &dir.path("p.plog"));
        check_round_trip(&w, &spec);
    }
}

// ---------------------------------------------------------------------------------------
// Corruption

/// Flips one bit at every byte of a small log and checks the outcome region by region.
fn flip_every_byte(spec: &Spec) {
    let dir = TempDir::new("flip");
    let w = write_log(spec, &dir.path("good.plog"));
    let good = std::fs::read(&w.path).unwrap();
    let orig = LogReader::open(&w.path).unwrap();
    let orig_pixels = block_pixels(&orig);
    let g = regions(&good);
    assert!(g.blocks.len() >= 3, "{}", g.blocks.len());
    let p = dir.path("bad.plog");
    for i in 0..good.len() {
        let at = i as u64;
        let mut b = good.clone();
        b[i] ^= 1 << (i % 8);
        std::fs::write(&p, &b).unwrap();
        let opened = LogReader::open(&p);
        let block_of = g.blocks.iter().position(|&(s, _, e)| (s..e).contains(&at));
        let ctx = format!("flip at byte {i} ({spec:?})");
        match &opened {
            Err(e) => {
                assert_eq!(e.path.as_deref(), Some(p.to_str().unwrap()), "{ctx}");
                assert!(e.offset < good.len() as u64, "{ctx}: {e}");
                if i < 8 {
                    assert!(e.kind.is_wrong_file(), "{ctx}: {e}");
                } else if i < 12 {
                    assert!(
                        is_kind(e, |k| matches!(k, LogErrorKind::UnknownVersion(_))),
                        "{ctx}: {e}"
                    );
                } else if (g.header.0..g.header.1).contains(&at) {
                    assert_eq!(e.offset, g.header.0, "{ctx}: {e}");
                    assert!(is_kind(e, |k| matches!(k, LogErrorKind::BadCrc { .. })));
                } else if (g.trie.0..g.trie.1).contains(&at) {
                    assert_eq!(e.offset, g.trie.0, "{ctx}: {e}");
                    assert!(is_kind(e, |k| matches!(k, LogErrorKind::BadCrc { .. })));
                } else if (g.index.0..g.index.1).contains(&at) {
                    assert_eq!(e.offset, g.index.0, "{ctx}: {e}");
                    assert!(is_kind(e, |k| matches!(k, LogErrorKind::BadCrc { .. })));
                } else if at >= g.footer {
                    assert_eq!(e.offset, g.footer, "{ctx}: {e}");
                } else if let Some(k) = block_of {
                    // Only a block header flip fails the strict open.
                    assert!(at < g.blocks[k].1, "{ctx}: {e}");
                    assert_eq!(e.offset, g.blocks[k].0, "{ctx}: {e}");
                    assert_eq!(e.block, Some(k as u32), "{ctx}: {e}");
                    if at < g.blocks[k].0 + 4 {
                        // The block magic.
                        assert!(is_kind(e, |k| matches!(k, LogErrorKind::Inconsistent(_))));
                    } else {
                        assert!(is_kind(e, |k| matches!(k, LogErrorKind::BadCrc { .. })));
                    }
                } else {
                    panic!("{ctx}: padding flip failed the open: {e}");
                }
            }
            Ok(r) => {
                let v = r.verify();
                if (12..16).contains(&i) {
                    // Reserved: ignored by v1 readers; the data is unchanged.
                    assert!(v.ok, "{ctx}: {:?}", v.problems);
                    for (off, px) in block_pixels(r) {
                        assert!(same_pixels(&px, &orig_pixels[&off]), "{ctx}");
                    }
                    continue;
                }
                assert!(!v.ok, "{ctx}: verify found nothing");
                let problem = &v.problems[0];
                match block_of {
                    Some(k) => {
                        assert!(at >= g.blocks[k].1, "{ctx}");
                        assert_eq!(problem.block, Some(k as u32), "{ctx}: {problem}");
                        assert_eq!(problem.offset, g.blocks[k].0, "{ctx}: {problem}");
                        assert!(
                            is_kind(problem, |k| matches!(k, LogErrorKind::BadCrc { .. })),
                            "{ctx}: {problem}"
                        );
                        assert!(r.block(k).is_err());
                        for j in (0..r.blocks().len()).filter(|&j| j != k) {
                            assert!(same_pixels(
                                &r.block(j).unwrap().to_pixels(),
                                &orig_pixels[&r.blocks()[j].offset]
                            ));
                        }
                    }
                    None => {
                        // Padding: named by its offset.
                        assert_eq!(problem.offset, at, "{ctx}: {problem}");
                    }
                }
            }
        }
        // Salvage never panics and keeps only blocks whose bytes are intact.
        if let Ok((s, rep)) = LogReader::open_salvage(&p) {
            assert_eq!(rep.intact_blocks, s.blocks().len());
            for (j, e) in s.blocks().iter().enumerate() {
                assert!(!(e.offset..e.offset + e.len).contains(&at), "{ctx}");
                assert!(same_pixels(
                    &s.block(j).unwrap().to_pixels(),
                    &orig_pixels[&e.offset]
                ));
            }
        }
    }
}

#[test]
fn a_flipped_byte_anywhere_is_caught_zstd_f16() {
    // Smaller than the raw case: every zstd segment decode creates a fresh zstd context
    // (about 20 µs), and each flip decodes every block twice.
    flip_every_byte(&Spec {
        width: 8,
        height: 4,
        tile: (4, 2),
        per_pixel: 3,
        ..Spec::small(LogMode::Aggregated, ColourCodec::F16, BlockCodec::Zstd(1))
    });
}

#[test]
fn a_flipped_byte_anywhere_is_caught_raw_samples() {
    flip_every_byte(&Spec {
        per_pixel: 2,
        ..Spec::small(LogMode::Samples, ColourCodec::F32, BlockCodec::Raw)
    });
}

#[test]
fn truncation_at_every_offset() {
    let dir = TempDir::new("cut");
    let spec = Spec {
        per_pixel: 2,
        ..Spec::small(LogMode::Aggregated, ColourCodec::F32, BlockCodec::Raw)
    };
    let w = write_log(&spec, &dir.path("good.plog"));
    let good = std::fs::read(&w.path).unwrap();
    let orig = LogReader::open(&w.path).unwrap();
    let orig_pixels = block_pixels(&orig);
    let g = regions(&good);
    let total = orig.header().counts.pixels;
    let p = dir.path("cut.plog");
    for cut in 0..good.len() {
        std::fs::write(&p, &good[..cut]).unwrap();
        let e = LogReader::open(&p).unwrap_err();
        // Cut to nothing, the file is no log at all; any other cut is a truncated log.
        assert!(
            matches!(
                e.kind,
                LogErrorKind::Truncated { .. } | LogErrorKind::Inconsistent(_)
            ) || (cut == 0 && e.kind.is_wrong_file()),
            "cut at {cut}: {e}"
        );
        let cut = cut as u64;
        match LogReader::open_salvage(&p) {
            Err(e) => {
                assert!(cut < g.blocks[0].0, "cut at {cut}: {e}");
                assert!(
                    matches!(e.kind, LogErrorKind::Truncated { .. })
                        || (cut == 0 && e.kind.is_wrong_file()),
                    "cut at {cut}: {e}"
                );
            }
            Ok((s, rep)) => {
                assert!(cut >= g.trie.1, "cut at {cut}");
                let want: Vec<&BlockIndexEntry> = orig
                    .blocks()
                    .iter()
                    .filter(|b| b.offset + b.len <= cut)
                    .collect();
                assert_eq!(s.blocks().iter().collect::<Vec<_>>(), want, "cut at {cut}");
                for (j, b) in s.blocks().iter().enumerate() {
                    assert!(same_pixels(
                        &s.block(j).unwrap().to_pixels(),
                        &orig_pixels[&b.offset]
                    ));
                }
                assert!(!rep.footer_ok);
                let kept: u64 = want.iter().map(|b| u64::from(b.n_pixels)).sum();
                assert_eq!(rep.missing_pixels, total - kept, "cut at {cut}");
                let resume = want
                    .last()
                    .map_or(align_up(g.trie.1), |b| align_up(b.offset + b.len));
                if cut > resume && cut < g.index.0 {
                    assert_eq!(rep.damaged.len(), 1, "cut at {cut}: {:?}", rep.damaged);
                    assert_eq!(rep.damaged[0].0, resume, "cut at {cut}");
                } else {
                    assert!(rep.damaged.len() <= 1, "cut at {cut}: {:?}", rep.damaged);
                }
                let v = s.verify();
                if kept < total {
                    assert!(!v.ok, "a salvaged log missing pixels verified ok");
                }
            }
        }
    }
}

#[test]
fn truncation_at_random_offsets_of_a_larger_log() {
    let dir = TempDir::new("cut-big");
    let spec = Spec {
        width: 64,
        height: 32,
        tile: (16, 8),
        ..Spec::small(LogMode::Samples, ColourCodec::F16, BlockCodec::Zstd(1))
    };
    let w = write_log(&spec, &dir.path("good.plog"));
    let good = std::fs::read(&w.path).unwrap();
    let orig = LogReader::open(&w.path).unwrap();
    let orig_pixels = block_pixels(&orig);
    let mut cuts: Vec<u64> = orig
        .blocks()
        .iter()
        .flat_map(|b| {
            [
                b.offset,
                b.offset + 1,
                b.offset + 64,
                b.offset + b.len,
                align_up(b.offset + b.len),
            ]
        })
        .collect();
    let mut rng = Rng(3);
    let first = orig.blocks()[0].offset;
    cuts.extend((0..60).map(|_| first + rng.below(good.len() as u64 - first)));
    let p = dir.path("cut.plog");
    for cut in cuts {
        std::fs::write(&p, &good[..cut as usize]).unwrap();
        assert!(LogReader::open(&p).is_err());
        let (s, rep) = LogReader::open_salvage(&p).unwrap();
        let want: Vec<&BlockIndexEntry> = orig
            .blocks()
            .iter()
            .filter(|b| b.offset + b.len <= cut)
            .collect();
        assert_eq!(s.blocks().iter().collect::<Vec<_>>(), want, "cut at {cut}");
        assert_eq!(rep.intact_blocks, want.len());
        for (j, b) in s.blocks().iter().enumerate() {
            assert!(same_pixels(
                &s.block(j).unwrap().to_pixels(),
                &orig_pixels[&b.offset]
            ));
        }
    }
}

#[test]
fn salvage_skips_damaged_blocks_and_reports_them() {
    let dir = TempDir::new("salvage");
    let spec = Spec::small(LogMode::Aggregated, ColourCodec::F32, BlockCodec::Zstd(1));
    let w = write_log(&spec, &dir.path("good.plog"));
    let good = std::fs::read(&w.path).unwrap();
    let orig = LogReader::open(&w.path).unwrap();
    let orig_pixels = block_pixels(&orig);
    let g = regions(&good);
    let n = g.blocks.len();
    assert!(n >= 5);
    // A payload byte of block 1 and a header byte of block 3.
    let mut b = good.clone();
    b[(g.blocks[1].1 + 70) as usize] ^= 0x40;
    b[(g.blocks[3].0 + 20) as usize] ^= 0x01;
    let p = dir.write("bad.plog", &b);
    let e = LogReader::open(&p).unwrap_err();
    assert_eq!((e.block, e.offset), (Some(3), g.blocks[3].0), "{e}");
    let (s, rep) = LogReader::open_salvage(&p).unwrap();
    let kept: Vec<u64> = s.blocks().iter().map(|b| b.offset).collect();
    let want: Vec<u64> = (0..n)
        .filter(|&k| k != 1 && k != 3)
        .map(|k| g.blocks[k].0)
        .collect();
    assert_eq!(kept, want);
    assert_eq!(rep.intact_blocks, n - 2);
    assert!(rep.footer_ok);
    let offsets: Vec<u64> = rep.damaged.iter().map(|d| d.0).collect();
    assert_eq!(
        offsets,
        vec![g.blocks[1].0, g.blocks[3].0],
        "{:?}",
        rep.damaged
    );
    assert!(rep.damaged[0].1.contains("block 1"), "{:?}", rep.damaged);
    assert!(rep.damaged[0].1.contains("checksum"), "{:?}", rep.damaged);
    let lost = u64::from(orig.blocks()[1].n_pixels + orig.blocks()[3].n_pixels);
    assert_eq!(rep.missing_pixels, lost);
    for (j, e) in s.blocks().iter().enumerate() {
        assert!(same_pixels(
            &s.block(j).unwrap().to_pixels(),
            &orig_pixels[&e.offset]
        ));
    }
    // The salvaged reader's pixel access: lost pixels are None, others intact.
    let lost_block = &orig.blocks()[1];
    let (x, y) = PixelId(lost_block.first_pixel).xy(spec.width);
    assert_eq!(s.pixel(x, y).unwrap(), None);
    assert!(!s.verify().ok);

    // Only the footer destroyed: every block, no damage.
    let mut b = good.clone();
    let f = g.footer as usize;
    b[f..].fill(0);
    let p = dir.write("nofooter.plog", &b);
    let e = LogReader::open(&p).unwrap_err();
    assert_eq!(e.offset, g.footer);
    let (s, rep) = LogReader::open_salvage(&p).unwrap();
    assert_eq!(s.blocks(), orig.blocks());
    assert!(!rep.footer_ok && rep.damaged.is_empty() && rep.missing_pixels == 0);

    // The index damaged: every block, and the footer counts as damaged.
    let mut b = good.clone();
    b[(g.index.0 + FRAME_LEN as u64) as usize] ^= 0x08;
    let p = dir.write("noindex.plog", &b);
    let (s, rep) = LogReader::open_salvage(&p).unwrap();
    assert_eq!(s.blocks(), orig.blocks());
    assert!(!rep.footer_ok && rep.missing_pixels == 0);

    // The header damaged: nothing can be salvaged; the error names the header section.
    let mut b = good.clone();
    b[(g.header.0 + 40) as usize] ^= 0x02;
    let p = dir.write("noheader.plog", &b);
    let e = LogReader::open_salvage(&p).unwrap_err();
    assert_eq!(e.offset, g.header.0);
    assert!(matches!(e.kind, LogErrorKind::BadCrc { .. }));
}

#[test]
fn samples_mode_keeps_repeated_paths_within_a_sample() {
    let dir = TempDir::new("dup");
    let (alphabet, paths) = scene();
    let path = dir.path("dup.plog");
    let opts = WriterOptions {
        mode: LogMode::Samples,
        codec: BlockCodec::Raw,
        ..WriterOptions::default()
    };
    let info = one_sample_info(2, 1);
    let writer = LogWriter::create(&path, info, &alphabet, opts).unwrap();
    let node = writer.trie().path(paths[2].events());
    let mut b = writer.new_block();
    b.add(PixelId(0), node, 0, [1.0; 3]);
    b.add(PixelId(0), node, 0, [2.0; 3]);
    b.add_samples(PixelId(0), 1);
    writer.submit(b).unwrap();
    writer.finish().unwrap();
    let r = LogReader::open(&path).unwrap();
    let v = r.verify();
    assert!(v.ok, "{:?}", v.problems);
    let p = r.pixel(0, 0).unwrap().unwrap();
    assert_eq!(p.entries.len(), 2);
    assert_eq!(p.entries[0].rgb, [1.0; 3]);
    assert_eq!(p.entries[1].rgb, [2.0; 3]);
}

// ---------------------------------------------------------------------------------------
// Forged structures: assembled by hand from the format's primitives

/// The pieces of a log, to reassemble with changes.
#[derive(Clone)]
struct Pieces {
    header: Vec<u8>,
    trie: Vec<u8>,
    /// Whether the trie section is zstd (as the writer does for zstd blocks) or raw.
    trie_zstd: bool,
    /// Each block's header + payload.
    blocks: Vec<Vec<u8>>,
    /// `None`: built from the block headers.
    index: Option<Vec<u8>>,
}

fn section(out: &mut Vec<u8>, kind: [u8; 4], codec: u8, stored: &[u8], raw_len: u64) -> u64 {
    let at = out.len() as u64;
    let f = SectionFrame {
        kind,
        codec,
        stored_len: stored.len() as u64,
        raw_len,
        crc: crc32(stored),
    };
    out.extend_from_slice(&f.to_bytes());
    out.extend_from_slice(stored);
    out.resize(align_up(out.len() as u64) as usize, 0);
    at
}

fn assemble(p: &Pieces) -> Vec<u8> {
    let mut out = vec![0u8; ALIGN as usize];
    out[..8].copy_from_slice(&MAGIC);
    out[8..12].copy_from_slice(&VERSION.to_le_bytes());
    let header_offset = section(
        &mut out,
        SECTION_HEADER,
        0,
        &p.header,
        p.header.len() as u64,
    );
    // As the writer: with zstd blocks, zstd level 1, one frame per MiB of raw bytes,
    // concatenated; with raw blocks, raw.
    let trie_offset = if p.trie_zstd {
        let tz: Vec<u8> = p
            .trie
            .chunks(1 << 20)
            .flat_map(|c| zstd::bulk::compress(c, 1).unwrap())
            .collect();
        section(&mut out, SECTION_TRIE, 1, &tz, p.trie.len() as u64)
    } else {
        section(&mut out, SECTION_TRIE, 0, &p.trie, p.trie.len() as u64)
    };
    let first_block_offset = out.len() as u64;
    let mut index = Vec::new();
    for b in &p.blocks {
        let at = out.len() as u64;
        let h = BlockHeader::from_bytes(b, at).unwrap();
        index.push(BlockIndexEntry {
            offset: at,
            len: b.len() as u64,
            first_pixel: h.first_pixel,
            last_pixel: h.last_pixel,
            n_pixels: h.n_pixels,
            n_entries: h.n_entries,
        });
        out.extend_from_slice(b);
        out.resize(align_up(out.len() as u64) as usize, 0);
    }
    let ib = p.index.clone().unwrap_or_else(|| {
        bincode::serde::encode_to_vec(&index, bincode::config::standard()).unwrap()
    });
    let index_offset = section(&mut out, SECTION_INDEX, 0, &ib, ib.len() as u64);
    let footer = Footer {
        header_offset,
        trie_offset,
        first_block_offset,
        index_offset,
        n_blocks: p.blocks.len() as u64,
        file_len: out.len() as u64 + FOOTER_LEN as u64,
    };
    out.extend_from_slice(&footer.to_bytes());
    out
}

fn pieces_of(r: &LogReader, bytes: &[u8]) -> Pieces {
    Pieces {
        header: r.header().encode(),
        trie: r.trie().encode(),
        trie_zstd: matches!(r.header().codec, BlockCodec::Zstd(_)),
        blocks: r
            .blocks()
            .iter()
            .map(|b| bytes[b.offset as usize..(b.offset + b.len) as usize].to_vec())
            .collect(),
        index: None,
    }
}

fn reheader(block: &mut [u8], f: impl FnOnce(&mut BlockHeader)) {
    let mut h = BlockHeader::from_bytes(block, 0).unwrap();
    f(&mut h);
    block[..BLOCK_HEADER_LEN].copy_from_slice(&h.to_bytes());
}

static BASE: LazyLock<(Vec<u8>, Pieces, LogHeader)> = LazyLock::new(|| {
    let dir = TempDir::new("base");
    let spec = Spec::small(LogMode::Aggregated, ColourCodec::F32, BlockCodec::Raw);
    let w = write_log(&spec, &dir.path("base.plog"));
    let bytes = std::fs::read(&w.path).unwrap();
    let r = LogReader::open(&w.path).unwrap();
    let pieces = pieces_of(&r, &bytes);
    (bytes, pieces, r.header().clone())
});

#[test]
fn reassembling_a_log_reproduces_the_writers_bytes() {
    let (bytes, pieces, _) = &*BASE;
    assert!(!pieces.trie_zstd);
    assert_eq!(&assemble(pieces), bytes);
    // With zstd blocks the trie section is zstd too.
    let dir = TempDir::new("reassemble-zstd");
    let spec = Spec::small(LogMode::Aggregated, ColourCodec::F32, BlockCodec::Zstd(1));
    let w = write_log(&spec, &dir.path("z.plog"));
    let bytes = std::fs::read(&w.path).unwrap();
    let pieces = pieces_of(&LogReader::open(&w.path).unwrap(), &bytes);
    assert!(pieces.trie_zstd);
    assert_eq!(assemble(&pieces), bytes);
}

#[test]
fn forged_lengths_and_counts_are_errors_with_bounded_allocation() {
    let (_, base, header) = &*BASE;
    let dir = TempDir::new("forged");
    let huge = 1u64 << 40;
    // (what, pieces, whether the forgery is inside a block).
    let mut cases: Vec<(&str, Pieces, bool)> = Vec::new();
    // A string claiming a terabyte.
    let mut h = bincode::serde::encode_to_vec(
        (header.info.width, header.info.height, 4u32, (0u32, 4u32)),
        bincode::config::standard(),
    )
    .unwrap();
    h.push(253);
    h.extend_from_slice(&huge.to_le_bytes());
    h.extend_from_slice(&[b'a'; 200]);
    cases.push((
        "scene path length",
        Pieces {
            header: h,
            ..base.clone()
        },
        false,
    ));
    // A label table claiming 2^40 names.
    let mut h = bincode::serde::encode_to_vec(&header.info, bincode::config::standard()).unwrap();
    h.push(253);
    h.extend_from_slice(&huge.to_le_bytes());
    h.extend_from_slice(&[1u8; 200]);
    cases.push((
        "label count",
        Pieces {
            header: h,
            ..base.clone()
        },
        false,
    ));
    // An index claiming 2^40 blocks.
    let mut ix = vec![253];
    ix.extend_from_slice(&huge.to_le_bytes());
    ix.extend_from_slice(&[0u8; 60]);
    cases.push((
        "index count",
        Pieces {
            index: Some(ix),
            ..base.clone()
        },
        false,
    ));
    // Block 0 claiming 2^40 entries (its CRC and the header's counts made to agree).
    let mut p = base.clone();
    let old = BlockHeader::from_bytes(&p.blocks[0], 0).unwrap().n_entries;
    reheader(&mut p.blocks[0], |h| h.n_entries = huge);
    let mut hd = header.clone();
    hd.counts.entries = hd.counts.entries - old + huge;
    p.header = hd.encode();
    cases.push(("block entries", p, true));
    // Block 0 claiming a 4 GiB pixel column and 2^32 - 1 escapes.
    let mut p = base.clone();
    reheader(&mut p.blocks[0], |h| {
        h.pixel_col_len = u32::MAX;
        h.n_escapes = 0;
    });
    cases.push(("pixel column length", p, true));
    // Block 1 claiming u32::MAX pixels.
    let mut p = base.clone();
    reheader(&mut p.blocks[1], |h| h.n_pixels = u32::MAX);
    cases.push(("block pixels", p, true));
    // A trie of 2^32 - 1 nodes in the header.
    let mut p = base.clone();
    let mut hd = header.clone();
    hd.counts.trie_nodes = u64::from(u32::MAX);
    p.header = hd.encode();
    cases.push(("trie nodes", p, false));

    for (what, p, in_block) in &cases {
        let bytes = assemble(p);
        let path = dir.write("forged.plog", &bytes);
        let bound = 8 * bytes.len() + (64 << 10);
        let (strict, big) = largest_allocation(|| LogReader::open(&path));
        assert!(big <= bound, "{what}: open allocated {big} bytes at once");
        let (salvage, big) = largest_allocation(|| LogReader::open_salvage(&path));
        assert!(
            big <= bound,
            "{what}: salvage allocated {big} bytes at once"
        );
        match strict {
            Err(e) => assert!(e.path.is_some(), "{what}: {e}"),
            Ok(r) => {
                // The forgery is inside a block: decoding it is the error.
                let (errs, big) = largest_allocation(|| {
                    (0..r.blocks().len())
                        .filter(|&i| r.block(i).is_err())
                        .count()
                });
                assert!(
                    big <= bound,
                    "{what}: decoding allocated {big} bytes at once"
                );
                assert!(errs > 0, "{what}: every block decoded");
                assert!(!r.verify().ok, "{what}");
            }
        }
        match salvage {
            Ok((s, _)) if *in_block => {
                assert!(
                    s.blocks().len() < base.blocks.len(),
                    "{what}: salvage kept every block"
                )
            }
            Ok((s, _)) => assert_eq!(s.blocks().len(), base.blocks.len(), "{what}"),
            Err(e) => assert!(!in_block, "{what}: {e}"),
        }
    }
}

#[test]
fn unknown_versions_and_foreign_files() {
    let (bytes, pieces, _) = &*BASE;
    let dir = TempDir::new("foreign");
    let mut b = bytes.clone();
    b[8..12].copy_from_slice(&2u32.to_le_bytes());
    let e = LogReader::open(dir.write("v2.plog", &b)).unwrap_err();
    assert_eq!(e.kind, LogErrorKind::UnknownVersion(2));
    // A version-2 footer (with a valid CRC).
    let mut b = assemble(pieces);
    let f = b.len() - FOOTER_LEN;
    b[f + 56..f + 60].copy_from_slice(&2u32.to_le_bytes());
    let c = crc32(&b[f..f + 60]);
    b[f + 60..].copy_from_slice(&c.to_le_bytes());
    let e = LogReader::open(dir.write("fv2.plog", &b)).unwrap_err();
    assert_eq!(
        (e.kind, e.offset),
        (LogErrorKind::UnknownVersion(2), f as u64)
    );
    let e =
        LogReader::open(dir.write("png.plog", b"\x89PNG\r\n\x1a\n0000000000000000")).unwrap_err();
    assert!(e.kind.is_wrong_file(), "{e}");
    assert!(
        e.to_string().ends_with(
            "png.plog: not a pathlog log (file starts with 89 50 4e 47 0d 0a 1a 0a: a PNG image)"
        ),
        "{e}"
    );
    let e = LogReader::open(dir.write("empty.plog", b"")).unwrap_err();
    assert!(e.kind.is_wrong_file(), "{e}");
    let e = LogReader::open(dir.write("short.plog", &bytes[..100])).unwrap_err();
    assert!(matches!(e.kind, LogErrorKind::Truncated { .. }), "{e}");
    // Bytes appended after the footer: no footer at the end.
    let mut b = bytes.clone();
    b.extend_from_slice(&[0u8; 64]);
    assert!(LogReader::open(dir.write("long.plog", &b)).is_err());
    let (s, _) = LogReader::open_salvage(dir.path("long.plog")).unwrap();
    assert_eq!(s.blocks().len(), pieces.blocks.len());
    let e = LogReader::open(dir.path("missing.plog")).unwrap_err();
    assert!(matches!(e.kind, LogErrorKind::Io(_)));
}

#[test]
fn inconsistent_structures_are_named() {
    let (_, base, header) = &*BASE;
    let dir = TempDir::new("inconsistent");
    let check = |p: &Pieces, what: &str, want: fn(&LogError) -> bool| {
        let path = dir.write("x.plog", &assemble(p));
        let e = LogReader::open(&path).unwrap_err();
        assert!(want(&e), "{what}: {e}");
    };
    // Blocks out of pixel order.
    let mut p = base.clone();
    p.blocks.swap(0, 1);
    check(&p, "swapped blocks", |e| {
        matches!(e.kind, LogErrorKind::Inconsistent(_)) && e.block.is_some()
    });
    // A block's index field differs from its position.
    let mut p = base.clone();
    reheader(&mut p.blocks[2], |h| h.index = 7);
    check(&p, "block index", |e| e.block == Some(2));
    // The header counts differ from the blocks'.
    let mut p = base.clone();
    let mut hd = header.clone();
    hd.counts.pixels += 1;
    p.header = hd.encode();
    check(&p, "pixel count", |e| {
        matches!(&e.kind, LogErrorKind::Inconsistent(m) if m.contains("pixels")) && e.offset == 64
    });
    // A block in the other mode.
    let mut p = base.clone();
    reheader(&mut p.blocks[1], |h| h.mode = 1);
    check(&p, "mode", |e| e.block == Some(1));
    // An index entry that does not match its block.
    let mut p = base.clone();
    let dummy = assemble(&p);
    let r_path = dir.write("y.plog", &dummy);
    let r = LogReader::open(&r_path).unwrap();
    let mut ix = r.blocks().to_vec();
    ix[1].n_entries += 1;
    p.index = Some(bincode::serde::encode_to_vec(&ix, bincode::config::standard()).unwrap());
    check(&p, "index entry", |e| e.block == Some(1));
    // Node ids beyond the trie: the trie shrunk to its root and first child.
    let mut p = base.clone();
    let full = LogReader::open(&r_path).unwrap();
    let n = full.trie().len();
    let mut hd = header.clone();
    // Keep the header consistent with a trie of 2 nodes; the blocks still name deeper nodes.
    hd.counts.trie_nodes = 2;
    p.header = hd.encode();
    let cols = full.trie().encode();
    let mut small = Vec::new();
    for c in 0..6 {
        let w = if c == 1 { 1 } else { 4 };
        let start = [0, 4, 5, 9, 13, 17][c] * n;
        small.extend_from_slice(&cols[start..start + 2 * w]);
    }
    p.trie = small;
    let path = dir.write("z.plog", &assemble(&p));
    let r = LogReader::open(&path).unwrap();
    let errs: Vec<LogError> = (0..r.blocks().len())
        .filter_map(|i| r.block(i).err())
        .collect();
    assert!(!errs.is_empty());
    assert!(errs.iter().all(
        |e| matches!(e.kind, LogErrorKind::NodeOutOfRange { nodes: 2, .. }) && e.block.is_some()
    ));
}

// ---------------------------------------------------------------------------------------
// Property tests: arbitrary bytes and mutated logs never panic

fn exercise(path: &Path) {
    if let Ok(r) = LogReader::open(path) {
        let v = r.verify();
        let _ = r.pixel(0, 0);
        let _ = r.blocks_for_pixels(0..u32::MAX);
        let _ = v.ok;
    }
    if let Ok((s, _)) = LogReader::open_salvage(path) {
        let _ = s.verify();
        for i in 0..s.blocks().len() {
            let _ = s.block(i).map(|v| v.to_pixels());
        }
    }
}

fn arbitrary_log_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..600),
        proptest::collection::vec(any::<u8>(), 0..600).prop_map(|mut v| {
            let mut pre = MAGIC.to_vec();
            pre.extend_from_slice(&VERSION.to_le_bytes());
            pre.resize(64, 0);
            pre.append(&mut v);
            pre
        }),
    ]
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Set(usize, u8),
    Truncate(usize),
    Append(Vec<u8>),
    /// Copies a 64-byte run over another (structures in the wrong place).
    Move(usize, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        any::<usize>().prop_map(Mutation::Truncate),
        proptest::collection::vec(any::<u8>(), 1..100).prop_map(Mutation::Append),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::Move(a, b)),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match m {
        Mutation::Flip(i, b) => {
            if !bytes.is_empty() {
                bytes[i % n] ^= b;
            }
        }
        Mutation::Set(i, b) => {
            if !bytes.is_empty() {
                bytes[i % n] = *b;
            }
        }
        Mutation::Truncate(i) => bytes.truncate(i % n),
        Mutation::Append(v) => bytes.extend_from_slice(v),
        Mutation::Move(a, b) => {
            let blocks = bytes.len() / 64;
            if blocks >= 2 {
                let (a, b) = ((a % blocks) * 64, (b % blocks) * 64);
                let run = bytes[a..a + 64].to_vec();
                bytes[b..b + 64].copy_from_slice(&run);
            }
        }
    }
}

static BASE_PIXELS: LazyLock<BTreeMap<u64, Vec<PixelData>>> = LazyLock::new(|| {
    let dir = TempDir::new("base-pixels");
    let path = dir.write("b.plog", &BASE.0);
    block_pixels(&LogReader::open(&path).unwrap())
});

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in arbitrary_log_bytes()) {
        let dir = TempDir::new("prop-bytes");
        let path = dir.write("a.plog", &bytes);
        exercise(&path);
    }

    #[test]
    fn mutated_logs_never_panic_nor_pass_with_wrong_data(
        muts in proptest::collection::vec(mutation(), 1..6)
    ) {
        let mut bytes = BASE.0.clone();
        for m in &muts {
            apply(&mut bytes, m);
        }
        let dir = TempDir::new("prop-mut");
        let path = dir.write("m.plog", &bytes);
        exercise(&path);
        if let Ok(r) = LogReader::open(&path) {
            if r.verify().ok {
                // Anything that verifies holds exactly the original data.
                prop_assert_eq!(block_pixels(&r).len(), BASE_PIXELS.len());
                for (off, px) in block_pixels(&r) {
                    prop_assert!(same_pixels(&px, &BASE_PIXELS[&off]));
                }
            }
        }
        if let Ok((s, _)) = LogReader::open_salvage(&path) {
            for (j, e) in s.blocks().iter().enumerate() {
                let px = s.block(j).unwrap().to_pixels();
                let orig = BASE_PIXELS.get(&e.offset);
                prop_assert!(orig.is_some_and(|o| same_pixels(&px, o)), "salvage kept a changed block");
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The CLI

fn pathlog(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pathlog"))
        .args(args)
        .output()
        .expect("the pathlog binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn info_shows_header_counts_sizes_labels_and_warnings() {
    let dir = TempDir::new("cli-info");
    let spec = Spec::small(LogMode::Aggregated, ColourCodec::F16, BlockCodec::Zstd(1));
    let w = write_log(&spec, &dir.path("a.plog"));
    let log = w.path.to_str().unwrap();
    let o = pathlog(&["info", log]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = stdout(&o);
    for needle in [
        "image:      12 × 6",
        "scene:      scenes/cbox.xml (hash abc123)",
        "max depth 5",
        "filter box",
        "aggregated mode, f16 colours",
        "zstd level 1 blocks",
        "value policy keep",
        &format!("{:<15} {:>14}", "entries", w.counts.entries),
        &format!("{:<15} {:>14}", "blocks", w.counts.blocks),
        "distinct paths",
        "trie nodes",
        "  colours ",
        "  escapes ",
        "bytes per entry:",
        "objects (",
        "lights (2): key, fill",
    ] {
        assert!(text.contains(needle), "{needle:?} missing from\n{text}");
    }
    assert!(w.counts.nonfinite > 0);
    assert!(
        text.contains(&format!(
            "warning: {} contribution{} NaN/inf",
            w.counts.nonfinite,
            if w.counts.nonfinite == 1 {
                " was"
            } else {
                "s were"
            }
        )),
        "{text}"
    );

    let o = pathlog(&["info", "--json", log]);
    assert_eq!(o.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("one JSON object");
    assert_eq!(v["counts"]["entries"], w.counts.entries);
    assert_eq!(v["counts"]["pixels"], w.counts.pixels);
    assert_eq!(v["counts"]["nonfinite"], w.counts.nonfinite);
    assert_eq!(v["render"]["width"], 12);
    assert_eq!(v["render"]["scene_hash"], "abc123");
    assert_eq!(v["mode"], "aggregated");
    assert_eq!(v["colour"], "f16");
    assert_eq!(v["codec"]["name"], "zstd");
    assert_eq!(v["codec"]["level"], 1);
    assert_eq!(v["file_size"], std::fs::metadata(&w.path).unwrap().len());
    assert_eq!(v["segments"].as_array().unwrap().len(), 5);
    assert_eq!(v["segments"][2]["name"], "colours");
    assert_eq!(v["labels"]["lights"]["names"][1], "fill");
    assert!(v["bytes_per_entry"]["stored"].as_f64().unwrap() > 0.0);
    assert!(!v["warnings"].as_array().unwrap().is_empty());
}

#[test]
fn info_truncates_long_label_tables_unless_asked() {
    let dir = TempDir::new("cli-labels");
    let mut alphabet = Alphabet::new();
    // Enough names for a header of ~20 KB (bincode's limit counts decoded sizes).
    for i in 0..2000 {
        alphabet.objects.intern(&format!("obj{i}"));
    }
    let path = dir.path("l.plog");
    let info = one_sample_info(1, 1);
    let w = LogWriter::create(&path, info, &alphabet, WriterOptions::default()).unwrap();
    w.finish().unwrap();
    let log = path.to_str().unwrap();
    let text = stdout(&pathlog(&["info", log]));
    assert!(text.contains("objects (2000): obj0, obj1,"), "{text}");
    assert!(
        text.contains("obj19, … (1980 more; --labels lists all)"),
        "{text}"
    );
    assert!(!text.contains("obj20"), "{text}");
    assert!(!text.contains("warning"), "{text}");
    let text = stdout(&pathlog(&["info", "--labels", log]));
    assert!(text.contains("obj1998, obj1999\n"), "{text}");
    let v: serde_json::Value =
        serde_json::from_str(&stdout(&pathlog(&["info", "--json", log]))).unwrap();
    assert_eq!(v["labels"]["objects"]["count"], 2000);
    assert_eq!(v["labels"]["objects"]["names"][1999], "obj1999");
}

#[test]
fn verify_exit_codes_and_reports() {
    let dir = TempDir::new("cli-verify");
    let spec = Spec::small(LogMode::Aggregated, ColourCodec::F32, BlockCodec::Raw);
    let w = write_log(&spec, &dir.path("good.plog"));
    let log = w.path.to_str().unwrap();
    let o = pathlog(&["verify", log]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(
        stdout(&o),
        format!(
            "ok: {} blocks, {} entries\n",
            w.counts.blocks, w.counts.entries
        )
    );
    let o = pathlog(&["verify", "--json", log]);
    assert_eq!(o.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["ok"], true);
    assert_eq!(v["entries"], w.counts.entries);

    // A payload byte of block 2: the log opens, verify names block 2 and its offset.
    let good = std::fs::read(&w.path).unwrap();
    let g = regions(&good);
    let mut b = good.clone();
    b[(g.blocks[2].1 + 3) as usize] ^= 0x20;
    let bad = dir.write("bad.plog", &b);
    let o = pathlog(&["verify", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let text = stdout(&o);
    assert!(text.starts_with("FAILED"), "{text}");
    assert!(
        text.contains(&format!(
            "block 2 at byte {}: checksum mismatch",
            g.blocks[2].0
        )),
        "{text}"
    );
    let o = pathlog(&["verify", "--json", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["ok"], false);
    assert_eq!(v["problems"][0]["block"], 2);
    assert_eq!(v["problems"][0]["kind"], "bad_crc");
    assert_eq!(v["problems"][0]["offset"], g.blocks[2].0);

    // Truncated inside block 3: salvage lists blocks 0–2 and the missing pixels.
    let cut = dir.write("cut.plog", &good[..(g.blocks[3].1 + 10) as usize]);
    let o = pathlog(&["verify", cut.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let text = stdout(&o);
    assert!(text.contains("salvage: 3 intact blocks"), "{text}");
    assert!(text.contains("intact: block 2 at byte"), "{text}");
    assert!(!text.contains("intact: block 3"), "{text}");
    assert!(
        text.contains(&format!("damaged: at byte {}", g.blocks[3].0)),
        "{text}"
    );
    let r = LogReader::open(&w.path).unwrap();
    let kept: u64 = r.blocks()[..3].iter().map(|b| u64::from(b.n_pixels)).sum();
    assert!(
        text.contains(&format!(
            "missing pixels: {} of {}",
            w.counts.pixels - kept,
            w.counts.pixels
        )),
        "{text}"
    );
    let o = pathlog(&["verify", "--json", cut.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["salvage"]["intact_blocks"], 3);
    assert_eq!(v["salvage"]["footer_ok"], false);
    assert_eq!(v["salvage"]["missing_pixels"], w.counts.pixels - kept);

    // Not a log at all: exit 1 and the reason; salvage impossible.
    let junk = dir.write("junk.plog", b"hello, world");
    let o = pathlog(&["verify", junk.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stdout(&o).contains("not a pathlog log (file starts with \"hello, w\")"),
        "{}",
        stdout(&o)
    );
    assert!(!stdout(&o).contains("salvage"), "{}", stdout(&o));
    // A missing file: exit 1. A malformed command line: exit 2.
    let o = pathlog(&["verify", dir.path("nope.plog").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("No such file"), "{}", stderr(&o));
    assert_eq!(pathlog(&["verify"]).status.code(), Some(2));
    assert_eq!(pathlog(&["info", "--bogus", log]).status.code(), Some(2));
    assert_eq!(pathlog(&["info", "a", "b"]).status.code(), Some(2));
}

#[test]
fn info_and_verify_help_explain_with_examples() {
    for cmd in ["info", "verify"] {
        let o = pathlog(&[cmd, "--help"]);
        assert_eq!(o.status.code(), Some(0));
        let text = stdout(&o);
        assert!(text.contains("Examples:"), "{text}");
        assert!(
            text.contains(&format!("pathlog {cmd} frame.plog")),
            "{text}"
        );
        assert!(text.contains("--json"), "{text}");
    }
    let o = pathlog(&["info", "/nonexistent/x.plog"]);
    assert_eq!(o.status.code(), Some(1));
}

#[test]
fn an_entry_on_the_root_node_fails_verify() {
    let dir = TempDir::new("root-entry");
    let (alphabet, paths) = scene();
    let path = dir.path("root.plog");
    let info = one_sample_info(2, 1);
    let writer = LogWriter::create(&path, info, &alphabet, WriterOptions::default()).unwrap();
    let node = writer.trie().path(paths[2].events());
    let mut b = writer.new_block();
    b.add(PixelId(0), node, 0, [1.0; 3]);
    b.add(PixelId(1), node, 0, [2.0; 3]);
    b.add_samples(PixelId(0), 1);
    b.add_samples(PixelId(1), 1);
    writer.submit(b).unwrap();
    writer.finish().unwrap();
    // The writer refuses entries on the root (log_writer.rs), so forge one: pixel 1's entry
    // moved to node 0, the block re-encoded with its checksums.
    let r = LogReader::open(&path).unwrap();
    let mut pieces = pieces_of(&r, &std::fs::read(&path).unwrap());
    let mut pixels = r.block(0).unwrap().to_pixels();
    pixels[1].entries[0].node = NodeId::ROOT.0;
    let h = r.header();
    let (block, _) = pathlog::log::block::encode_block(
        0,
        &pixels,
        h.mode,
        h.colour,
        h.codec,
        r.trie().len() as u32,
    );
    pieces.blocks[0] = block;
    drop(r);
    std::fs::write(&path, assemble(&pieces)).unwrap();
    let v = LogReader::open(&path).unwrap().verify();
    assert!(!v.ok);
    assert!(
        v.problems.iter().any(|p| p
            .to_string()
            .contains("pixel (1, 0) has an entry on node 0")),
        "{:?}",
        v.problems
    );
}

/// Writes a 2 × 1 log (pixel 0 on `paths[0]`, pixel 1 on `paths[2]`), then lets `forge`
/// change its header and pixels (and the trie's raw bytes) and re-encodes it; the problems
/// `verify` reports for the forged log.
fn forged_verify(
    name: &str,
    info: RenderInfo,
    mode: LogMode,
    forge: impl FnOnce(&mut LogHeader, &mut Vec<PixelData>, &mut Vec<u8>),
) -> Vec<String> {
    let dir = TempDir::new(name);
    let (alphabet, paths) = scene();
    let path = dir.path("forged.plog");
    let (s0, _) = info.sample_range;
    let opts = WriterOptions {
        mode,
        ..WriterOptions::default()
    };
    let writer = LogWriter::create(&path, info, &alphabet, opts).unwrap();
    let (a, b) = (
        writer.trie().path(paths[0].events()),
        writer.trie().path(paths[2].events()),
    );
    let mut block = writer.new_block();
    block.add(PixelId(0), a, s0, [1.0; 3]);
    block.add(PixelId(1), b, s0, [2.0; 3]);
    block.add_samples(PixelId(0), 1);
    block.add_samples(PixelId(1), 1);
    writer.submit(block).unwrap();
    writer.finish().unwrap();
    let r = LogReader::open(&path).unwrap();
    assert!(r.verify().ok);
    let mut pieces = pieces_of(&r, &std::fs::read(&path).unwrap());
    let mut pixels = r.block(0).unwrap().to_pixels();
    let mut header = r.header().clone();
    forge(&mut header, &mut pixels, &mut pieces.trie);
    let (block, _) = pathlog::log::block::encode_block(
        0,
        &pixels,
        header.mode,
        header.colour,
        header.codec,
        header.counts.trie_nodes as u32,
    );
    pieces.blocks[0] = block;
    pieces.header = header.encode();
    drop(r);
    std::fs::write(&path, assemble(&pieces)).unwrap();
    let v = LogReader::open(&path).unwrap().verify();
    assert!(!v.ok);
    v.problems.iter().map(|p| p.to_string()).collect()
}

fn any_contains(problems: &[String], want: &str) -> bool {
    problems.iter().any(|p| p.contains(want))
}

#[test]
fn an_entry_on_a_node_that_is_not_a_complete_path_fails_verify() {
    // Pixel 1's entry moved to node 1, the bare `C`.
    let problems = forged_verify(
        "bare-c",
        one_sample_info(2, 1),
        LogMode::Aggregated,
        |_, p, _| {
            p[1].entries[0].node = 1;
        },
    );
    assert!(
        any_contains(
            &problems,
            "pixel (1, 0) has an entry on node 1 (C), which is not a complete path"
        ),
        "{problems:?}"
    );
}

/// The raw trie section with one node appended: kind `kind`, child of the last node.
fn append_node(trie: &mut Vec<u8>, kind: u8) -> u32 {
    let n = trie.len() / 21;
    let mut out = Vec::new();
    out.extend_from_slice(&trie[..4 * n]);
    out.extend_from_slice(&(n as u32 - 1).to_le_bytes());
    out.extend_from_slice(&trie[4 * n..5 * n]);
    out.push(kind);
    for slot in 0..4 {
        let start = 5 * n + 4 * n * slot;
        out.extend_from_slice(&trie[start..start + 4 * n]);
        out.extend_from_slice(&0u32.to_le_bytes());
    }
    *trie = out;
    n as u32
}

#[test]
fn a_node_after_a_terminator_fails_verify() {
    // A `B` after the last node (in preorder a leaf: a terminator), with pixel 1's entry.
    let problems = forged_verify(
        "after-terminator",
        one_sample_info(2, 1),
        LogMode::Aggregated,
        |h, p, t| {
            let node = append_node(t, 6 << 3);
            h.counts.trie_nodes += 1;
            h.counts.distinct_paths += 1;
            p[1].entries[0].node = node;
        },
    );
    assert!(
        any_contains(&problems, "nothing may follow it"),
        "{problems:?}"
    );
    assert!(
        any_contains(&problems, "pixel (1, 0) has an entry on node"),
        "{problems:?}"
    );
}

#[test]
fn samples_outside_the_sample_range_fail_verify() {
    let info = RenderInfo {
        spp: 8,
        sample_range: (4, 8),
        ..one_sample_info(2, 1)
    };
    let problems = forged_verify("sample-range", info, LogMode::Samples, |h, p, _| {
        p[0].entries[0].sample = 100;
        p[1].samples = 5;
        h.counts.samples += 4;
    });
    assert!(
        any_contains(
            &problems,
            "pixel (0, 0) has an entry of sample index 100, outside the sample range 4..8"
        ),
        "{problems:?}"
    );
    assert!(
        any_contains(&problems, "pixel (1, 0) has 5 samples, more than the 4"),
        "{problems:?}"
    );
    // A range beyond the samples per pixel.
    let problems = forged_verify(
        "spp",
        one_sample_info(2, 1),
        LogMode::Aggregated,
        |h, _, _| {
            h.info.spp = 0;
        },
    );
    assert!(
        any_contains(&problems, "ends beyond the 0 samples per pixel"),
        "{problems:?}"
    );
}
