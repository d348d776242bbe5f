//! The log writer: round trips of random contributions in every mode and codec, byte-identical
//! output for any thread count and submission order, atomic finish (nothing under the final
//! name before `finish`, no temporary files after `abort`/drop, none under the final name
//! after a kill), bounded memory through the spill file, and usage errors.
//!
//! The files are parsed here with the format's primitives (footer → index → blocks), with
//! every layout rule of `docs/log-format.md` checked, independently of the reader.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use pathlog::event::{
    Alphabet, Event, EventType, LabelTable, LightId, MaterialId, ObjectId, Scatter,
};
use pathlog::log::block::{BlockView, PixelData};
use pathlog::log::format::{
    BLOCK_HEADER_LEN, BlockIndexEntry, FOOTER_LEN, FRAME_LEN, Footer, MAGIC, SECTION_HEADER,
    SECTION_INDEX, SECTION_TRIE, SectionFrame, VERSION, align_up, crc32,
};
use pathlog::log::{
    BlockCodec, ColourCodec, LogErrorKind, LogHeader, LogMode, LogReader, LogWriter, NodeId,
    PathTrie, PixelId, RenderInfo, ValuePolicy, WriterOptions,
};
use proptest::prelude::*;

// ---------------------------------------------------------------------------------------
// Helpers

/// A fresh folder, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static N: AtomicU64 = AtomicU64::new(0);
        let dir = std::env::temp_dir().join(format!(
            "pathlog-writer-{name}-{}-{}",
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

    /// File names in the folder, sorted.
    fn names(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    fn spill(&self) -> PathBuf {
        let names = self.names();
        let spills: Vec<_> = names.iter().filter(|n| n.contains(".spill-")).collect();
        assert_eq!(spills.len(), 1, "{names:?}");
        self.0.join(spills[0])
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn info(width: u32, height: u32) -> RenderInfo {
    RenderInfo {
        width,
        height,
        spp: 4,
        sample_range: (0, 4),
        scene_path: "test.xml".into(),
        software: "log_writer test".into(),
        ..RenderInfo::default()
    }
}

/// A log parsed with the format's primitives.
struct Parsed {
    header: LogHeader,
    trie: PathTrie,
    index: Vec<BlockIndexEntry>,
    /// Per block, its pixels (entries as stored: final node ids).
    blocks: Vec<Vec<PixelData>>,
    node_width: Option<u8>,
}

impl Parsed {
    fn pixels(&self) -> impl Iterator<Item = &PixelData> {
        self.blocks.iter().flatten()
    }
}

/// A section's decoded bytes and the offset where the next structure may start.
fn section(bytes: &[u8], at: u64, kind: [u8; 4]) -> (Vec<u8>, u64) {
    assert_eq!(at % 64, 0, "section at {at} is not 64-aligned");
    let f = SectionFrame::from_bytes(&bytes[at as usize..], kind, at).unwrap();
    let start = at as usize + FRAME_LEN;
    let stored = &bytes[start..start + f.stored_len as usize];
    assert_eq!(crc32(stored), f.crc, "section crc");
    let raw = match f.codec {
        0 => {
            assert_eq!(f.raw_len, f.stored_len);
            stored.to_vec()
        }
        1 => zstd::bulk::decompress(stored, f.raw_len as usize).unwrap(),
        c => panic!("unknown section codec {c}"),
    };
    assert_eq!(raw.len() as u64, f.raw_len);
    (raw, (start + stored.len()) as u64)
}

/// Asserts that `bytes[from..to]` is zero padding up to the next 64-byte boundary.
fn padding(bytes: &[u8], from: u64, to: u64) {
    assert_eq!(
        to,
        align_up(from),
        "next structure at {to}, expected {}",
        align_up(from)
    );
    assert!(bytes[from as usize..to as usize].iter().all(|&b| b == 0));
}

/// Parses and checks a finished log: preamble, footer, header, trie, index, every block,
/// alignment and zero padding between them, and the header's counts.
fn parse_log(path: &Path) -> Parsed {
    let bytes = std::fs::read(path).unwrap();
    let len = bytes.len() as u64;
    assert!(len >= 64 + FOOTER_LEN as u64);
    assert_eq!(bytes[0..8], MAGIC);
    assert_eq!(bytes[8..12], VERSION.to_le_bytes());
    assert!(bytes[12..64].iter().all(|&b| b == 0));
    let footer_at = len - FOOTER_LEN as u64;
    let footer = Footer::from_bytes(&bytes[footer_at as usize..], footer_at).unwrap();
    assert_eq!(footer.file_len, len);
    assert_eq!(footer.header_offset, 64);

    let (hbytes, hend) = section(&bytes, footer.header_offset, SECTION_HEADER);
    let header = LogHeader::decode(&hbytes, footer.header_offset + FRAME_LEN as u64).unwrap();
    padding(&bytes, hend, footer.trie_offset);
    let alphabet = Alphabet {
        objects: LabelTable::from_names(header.labels.objects.iter().cloned()),
        materials: LabelTable::from_names(header.labels.materials.iter().cloned()),
        lights: LabelTable::from_names(header.labels.lights.iter().cloned()),
    };
    let (tbytes, tend) = section(&bytes, footer.trie_offset, SECTION_TRIE);
    let trie = PathTrie::decode(&tbytes, &alphabet, footer.trie_offset).unwrap();

    let (ibytes, iend) = section(&bytes, footer.index_offset, SECTION_INDEX);
    let (index, used): (Vec<BlockIndexEntry>, usize) =
        bincode::serde::decode_from_slice(&ibytes, bincode::config::standard()).unwrap();
    assert_eq!(used, ibytes.len());
    padding(&bytes, iend, footer_at);
    assert_eq!(index.len() as u64, footer.n_blocks);
    assert_eq!(
        footer.first_block_offset,
        index.first().map_or(footer.index_offset, |b| b.offset)
    );

    let w = header.info.width;
    let n_pixels = w * header.info.height;
    let mut blocks = Vec::new();
    let mut prev_end = tend;
    let mut node_width = None;
    for (i, e) in index.iter().enumerate() {
        padding(&bytes, prev_end, e.offset);
        let v = BlockView::decode(
            &bytes[e.offset as usize..],
            e.offset,
            n_pixels,
            trie.len() as u32,
        )
        .unwrap();
        assert_eq!(v.header.index, i as u32);
        assert_eq!(e.len, BLOCK_HEADER_LEN as u64 + v.header.stored_len);
        assert_eq!(
            (e.first_pixel, e.last_pixel, e.n_pixels, e.n_entries),
            (
                v.header.first_pixel,
                v.header.last_pixel,
                v.header.n_pixels,
                v.header.n_entries
            )
        );
        assert_eq!(
            v.header.node_width,
            if trie.len() <= 1 << 16 { 2 } else { 4 }
        );
        node_width = Some(v.header.node_width);
        if i > 0 {
            assert!(
                index[i - 1].last_pixel < e.first_pixel,
                "block pixel ranges must be disjoint and increasing: {:?} then {e:?}",
                index[i - 1]
            );
        }
        if header.mode == LogMode::Aggregated {
            v.check_sorted().unwrap();
        }
        let px = v.to_pixels();
        for p in &px {
            for pair in p.entries.windows(2) {
                assert!(
                    (pair[0].node, pair[0].sample) <= (pair[1].node, pair[1].sample),
                    "pixel {}: entries not sorted by final node id",
                    p.pixel
                );
            }
        }
        blocks.push(px);
        prev_end = e.offset + e.len;
    }
    padding(&bytes, prev_end, footer.index_offset);

    // The header's counts agree with the blocks and the trie.
    let c = &header.counts;
    let all: Vec<&PixelData> = blocks.iter().flatten().collect();
    assert_eq!(c.pixels, all.len() as u64);
    assert_eq!(
        c.entries,
        all.iter().map(|p| p.entries.len() as u64).sum::<u64>()
    );
    assert_eq!(
        c.samples,
        all.iter().map(|p| u64::from(p.samples)).sum::<u64>()
    );
    assert_eq!(c.blocks, index.len() as u64);
    assert_eq!(c.trie_nodes, trie.len() as u64);
    assert_eq!(c.distinct_paths, trie.terminal_count() as u64);
    let distinct: HashSet<u32> = all.iter().map(|p| p.pixel).collect();
    assert_eq!(distinct.len(), all.len(), "a pixel in two blocks");
    Parsed {
        header,
        trie,
        index,
        blocks,
        node_width,
    }
}

/// Whether the f16 codec stores `v` exactly in its escape list.
fn needs_escape(v: f32) -> bool {
    !v.is_finite() || !(0.0..=65504.0).contains(&v) || (v != 0.0 && v < 6.103_515_6e-5)
}

/// Stored colour `got` against exact `want`: bit-exact for f32 and escaped f16 entries,
/// within f16's 2^-11 relative rounding otherwise.
fn colour_ok(colour: ColourCodec, got: [f32; 3], want: [f32; 3]) -> bool {
    let exact = got
        .iter()
        .zip(want)
        .all(|(g, w)| g.to_bits() == w.to_bits());
    match colour {
        ColourCodec::F32 => exact,
        ColourCodec::F16 if want.iter().any(|&v| needs_escape(v)) => exact,
        ColourCodec::F16 => got
            .iter()
            .zip(want)
            .all(|(g, w)| (g - w).abs() <= w.abs() * (2f32).powi(-11)),
    }
}

/// The final id of every node's whole event string.
fn ids_by_path(trie: &PathTrie) -> HashMap<Vec<Event>, u32> {
    (0..trie.len() as u32)
        .map(|i| (trie.event_string(NodeId(i)).0, i))
        .collect()
}

// ---------------------------------------------------------------------------------------
// Random logs

fn test_alphabet() -> Alphabet {
    let mut a = Alphabet::new();
    for o in ["floor", "wall", "mirror"] {
        a.objects.intern(o);
    }
    for m in ["white", "red", "coat"] {
        a.materials.intern(m);
    }
    for l in ["key", "fill"] {
        a.lights.intern(l);
    }
    a
}

fn scatter_event(k: usize) -> Event {
    let labelled = |ty, s, o: u32, m: Option<u32>, lobe: Option<u32>| Event {
        object: Some(ObjectId(o)),
        material: m.map(MaterialId),
        lobe: lobe.map(MaterialId),
        ..Event::new(ty, s)
    };
    match k {
        0 => labelled(EventType::Reflect, Scatter::Diffuse, 0, Some(0), None),
        1 => labelled(EventType::Reflect, Scatter::Glossy, 1, Some(1), None),
        2 => labelled(EventType::Reflect, Scatter::Glossy, 1, Some(1), Some(2)),
        3 => Event::new(EventType::Transmit, Scatter::Singular),
        4 => Event::new(EventType::Transmit, Scatter::Straight),
        5 => Event::new(EventType::Volume, Scatter::Diffuse),
        _ => labelled(EventType::Reflect, Scatter::Singular, 2, None, None),
    }
}

fn terminator(k: usize) -> Event {
    match k {
        0 => Event::light(Some(LightId(0))),
        1 => Event::light(Some(LightId(1))),
        2 => Event::light(None),
        3 => Event::background(),
        _ => Event {
            object: Some(ObjectId(0)),
            material: Some(MaterialId(0)),
            ..Event::new(EventType::Emissive, Scatter::None)
        },
    }
}

fn path_strategy() -> impl Strategy<Value = Vec<Event>> {
    (prop::collection::vec(0usize..7, 0..4), 0usize..5).prop_map(|(mid, t)| {
        let mut p = vec![Event::camera()];
        p.extend(mid.into_iter().map(scatter_event));
        p.push(terminator(t));
        p
    })
}

fn rgb_strategy() -> impl Strategy<Value = [f32; 3]> {
    let special = prop::sample::select(vec![
        0.0f32,
        -0.0,
        1.0,
        1e-7,
        3e-5,
        6.103_515_6e-5,
        65504.0,
        7e4,
        1e6,
        -1.0,
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
    ]);
    prop_oneof![
        4 => [0.0f32..10.0, 0.0f32..10.0, 0.0f32..10.0],
        1 => (special.clone(), 0.0f32..10.0, special).prop_map(|(r, g, b)| [r, g, b]),
    ]
}

#[derive(Debug, Clone)]
struct Case {
    width: u32,
    height: u32,
    tile: (u32, u32),
    paths: Vec<Vec<Event>>,
    /// (pixel, path index, sample, rgb), in the order they are added.
    contributions: Vec<(u32, usize, u32, [f32; 3])>,
    /// Per pixel: samples added (0 = no `add_samples` call).
    samples: Vec<u32>,
    opts: WriterOptions,
    threads: usize,
}

fn case_strategy() -> impl Strategy<Value = Case> {
    let opts = (
        prop::sample::select(vec![LogMode::Aggregated, LogMode::Samples]),
        prop::sample::select(vec![ColourCodec::F32, ColourCodec::F16]),
        prop::sample::select(vec![
            BlockCodec::Raw,
            BlockCodec::Zstd(1),
            BlockCodec::Zstd(3),
        ]),
        prop::sample::select(vec![ValuePolicy::Keep, ValuePolicy::DropAndCount]),
    )
        .prop_map(|(mode, colour, codec, policy)| WriterOptions {
            mode,
            colour,
            codec,
            policy,
        });
    (1u32..8, 1u32..6, opts, 1usize..4)
        .prop_flat_map(|(w, h, opts, threads)| {
            let n = w * h;
            (
                Just((w, h, opts, threads)),
                (1..=w, 1..=h),
                prop::collection::vec(path_strategy(), 1..6),
                prop::collection::vec((0..n, 0usize..64, 0u32..3, rgb_strategy()), 0..80),
                prop::collection::vec(prop_oneof![2 => Just(0u32), 1 => 1u32..5], n as usize),
            )
        })
        .prop_map(
            |((width, height, opts, threads), tile, paths, contributions, samples)| Case {
                width,
                height,
                tile,
                contributions: contributions
                    .into_iter()
                    .map(|(p, i, s, rgb)| (p, i % paths.len(), s, rgb))
                    .collect(),
                paths,
                samples,
                opts,
                threads,
            },
        )
}

/// The tiles of an image, as pixel lists.
fn tiles(width: u32, height: u32, (tw, th): (u32, u32)) -> Vec<Vec<u32>> {
    let mut out = Vec::new();
    for ty in (0..height).step_by(th as usize) {
        for tx in (0..width).step_by(tw as usize) {
            let mut t = Vec::new();
            for y in ty..(ty + th).min(height) {
                for x in tx..(tx + tw).min(width) {
                    t.push(y * width + x);
                }
            }
            out.push(t);
        }
    }
    out
}

/// Writes `case` with `case.threads` threads, tiles dealt round-robin.
fn write_case(case: &Case, path: &Path) -> pathlog::log::LogSummary {
    let writer = LogWriter::create(
        path,
        info(case.width, case.height),
        &test_alphabet(),
        case.opts,
    )
    .unwrap();
    let tiles = tiles(case.width, case.height, case.tile);
    std::thread::scope(|s| {
        for t in 0..case.threads {
            let (writer, tiles) = (&writer, &tiles);
            s.spawn(move || {
                for tile in tiles.iter().skip(t).step_by(case.threads) {
                    let inside: HashSet<u32> = tile.iter().copied().collect();
                    let mut block = writer.new_block();
                    for &(p, i, sample, rgb) in &case.contributions {
                        if inside.contains(&p) {
                            let node = writer.trie().path(&case.paths[i]);
                            block.add(PixelId(p), node, sample, rgb);
                        }
                    }
                    for &p in tile {
                        if case.samples[p as usize] > 0 {
                            block.add_samples(PixelId(p), case.samples[p as usize]);
                        }
                    }
                    writer.submit(block).unwrap();
                }
            });
        }
    });
    writer.finish().unwrap()
}

fn dropped(policy: ValuePolicy, rgb: [f32; 3]) -> bool {
    policy == ValuePolicy::DropAndCount && rgb.iter().any(|&v| !v.is_finite() || v < 0.0)
}

fn check_case(case: &Case) {
    let dir = TempDir::new("prop");
    let path = dir.path("log.plog");
    let summary = write_case(case, &path);
    assert_eq!(dir.names(), vec!["log.plog".to_string()]);
    let log = parse_log(&path);
    assert_eq!(summary.header, log.header);
    assert_eq!(summary.file_len, std::fs::metadata(&path).unwrap().len());
    let h = &log.header;
    assert_eq!(h.info, info(case.width, case.height));
    assert_eq!(h.labels.objects, ["floor", "wall", "mirror"]);
    assert_eq!(h.labels.lights, ["key", "fill"]);
    assert_eq!(
        (h.mode, h.colour, h.codec, h.policy),
        (
            case.opts.mode,
            case.opts.colour,
            case.opts.codec,
            case.opts.policy
        )
    );
    let sum_entries: u64 = log.index.iter().map(|b| b.n_entries).sum();
    assert_eq!(
        summary.sizes.raw[1],
        sum_entries * u64::from(log.node_width.unwrap_or(2))
    );

    // Counts of what was given.
    let c = &h.counts;
    let policy = case.opts.policy;
    let given = &case.contributions;
    assert_eq!(c.contributions, given.len() as u64);
    let nonfinite = given
        .iter()
        .filter(|x| x.3.iter().any(|v| !v.is_finite()))
        .count();
    let negative = given
        .iter()
        .filter(|x| x.3.iter().all(|v| v.is_finite()) && x.3.iter().any(|&v| v < 0.0))
        .count();
    assert_eq!(
        (c.nonfinite, c.negative),
        (nonfinite as u64, negative as u64)
    );
    let n_dropped = given.iter().filter(|x| dropped(policy, x.3)).count();
    assert_eq!(c.dropped, n_dropped as u64);
    // Every path given became one terminal node; every prefix one node.
    let used: HashSet<&Vec<Event>> = given.iter().map(|x| &case.paths[x.1]).collect();
    let prefixes: HashSet<&[Event]> = used
        .iter()
        .flat_map(|p| (1..=p.len()).map(move |k| &p[..k]))
        .collect();
    assert_eq!(c.distinct_paths, used.len() as u64);
    assert_eq!(c.trie_nodes, prefixes.len() as u64 + 1);

    // Per pixel, what was stored against what was given.
    let ids = ids_by_path(&log.trie);
    let stored: BTreeMap<u32, &PixelData> = log.pixels().map(|p| (p.pixel, p)).collect();
    let mut expected_pixels: Vec<u32> = given
        .iter()
        .filter(|x| !dropped(policy, x.3))
        .map(|x| x.0)
        .chain((0..case.width * case.height).filter(|&p| case.samples[p as usize] > 0))
        .collect();
    expected_pixels.sort_unstable();
    expected_pixels.dedup();
    assert_eq!(stored.keys().copied().collect::<Vec<_>>(), expected_pixels);
    for (&p, px) in &stored {
        assert_eq!(px.samples, case.samples[p as usize]);
        let kept: Vec<_> = given
            .iter()
            .filter(|x| x.0 == p && !dropped(policy, x.3))
            .collect();
        let mut want: Vec<(u32, u32, [f32; 3])> = match case.opts.mode {
            LogMode::Aggregated => {
                // f64 sums in the order of addition, rounded once.
                let mut sums: BTreeMap<u32, [f64; 3]> = BTreeMap::new();
                for x in &kept {
                    let s = sums.entry(ids[&case.paths[x.1]]).or_default();
                    for (acc, v) in s.iter_mut().zip(x.3) {
                        *acc += f64::from(v);
                    }
                }
                sums.into_iter()
                    .map(|(n, s)| (n, 0, s.map(|v| v as f32)))
                    .collect()
            }
            LogMode::Samples => kept
                .iter()
                .map(|x| (ids[&case.paths[x.1]], x.2, x.3))
                .collect(),
        };
        want.sort_by_key(|w| (w.0, w.1)); // stable: ties keep the order of addition
        assert_eq!(px.entries.len(), want.len(), "pixel {p}");
        for (e, w) in px.entries.iter().zip(&want) {
            assert_eq!((e.node, e.sample), (w.0, w.1), "pixel {p}");
            assert!(
                colour_ok(case.opts.colour, e.rgb, w.2),
                "pixel {p} node {}: stored {:?}, given {:?}",
                e.node,
                e.rgb,
                w.2
            );
            assert!(log.trie.is_terminal(NodeId(e.node)));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    /// Random paths and contributions, every mode × colour codec × block codec × policy,
    /// 1–3 threads: what is read back is what was given.
    #[test]
    fn random_contributions_round_trip(case in case_strategy()) {
        check_case(&case);
    }
}

/// Every combination of options at least once, on one fixed random case each.
#[test]
fn every_option_combination_round_trips() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    for mode in [LogMode::Aggregated, LogMode::Samples] {
        for colour in [ColourCodec::F32, ColourCodec::F16] {
            for codec in [BlockCodec::Raw, BlockCodec::Zstd(3)] {
                for policy in [ValuePolicy::Keep, ValuePolicy::DropAndCount] {
                    let mut case = case_strategy().new_tree(&mut runner).unwrap().current();
                    case.opts = WriterOptions {
                        mode,
                        colour,
                        codec,
                        policy,
                    };
                    check_case(&case);
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Determinism

fn hash(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

fn unit(key: u64) -> f32 {
    (hash(key) >> 40) as f32 / (1u64 << 24) as f32
}

/// A fake render of a 40 × 30 image in 8 × 8 tiles, the tiles in `order`, on `threads`
/// threads pulling from a shared queue; paths extend node by node through the shared trie.
fn render(path: &Path, opts: WriterOptions, threads: usize, order: &[usize]) -> Vec<u8> {
    render_finished(path, opts, threads, order, false, |w| {
        w.finish().unwrap();
    })
}

/// [`render`], finished by `finish`.
fn render_finished(
    path: &Path,
    opts: WriterOptions,
    threads: usize,
    order: &[usize],
    reuse_sample_major: bool,
    finish: impl FnOnce(LogWriter),
) -> Vec<u8> {
    let (w, h) = (40u32, 30u32);
    let writer = LogWriter::create(path, info(w, h), &test_alphabet(), opts).unwrap();
    let tiles = tiles(w, h, (8, 8));
    let next = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                // With `reuse_sample_major`, one block per thread for all its tiles, and
                // each tile filled sample by sample (every pixel revisited per sample).
                let mut kept = writer.new_block();
                while let Some(&t) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let mut block = writer.new_block();
                    let order: Vec<(u32, u32)> = if reuse_sample_major {
                        (0..3u32)
                            .flat_map(|s| tiles[t].iter().map(move |&p| (p, s)))
                            .collect()
                    } else {
                        tiles[t]
                            .iter()
                            .flat_map(|&p| (0..3u32).map(move |s| (p, s)))
                            .collect()
                    };
                    let block = if reuse_sample_major {
                        &mut kept
                    } else {
                        &mut block
                    };
                    for &(p, sample) in &order {
                        {
                            let key = ((u64::from(p) << 8) | u64::from(sample)) << 8;
                            let mut node = writer.trie().child(NodeId::ROOT, Event::camera());
                            for bounce in 0..4u64 {
                                let r = |k: u64| unit(key + bounce * 8 + k);
                                if r(0) < 0.2 {
                                    let bg = writer.trie().child(node, Event::background());
                                    block.add(PixelId(p), bg, sample, [r(1), r(2), -r(3)]);
                                    break;
                                }
                                let e = scatter_event((r(4) * 7.0) as usize);
                                node = writer.trie().child(node, e);
                                let l = terminator((r(5) * 3.0) as usize);
                                let lit = writer.trie().child(node, l);
                                let v = r(6) * 1e5 * r(7).powi(8);
                                block.add(PixelId(p), lit, sample, [v, v * 0.5, 1e-6 * v]);
                            }
                            block.add_samples(PixelId(p), 1);
                        }
                    }
                    writer.submit_and_clear(block).unwrap();
                    assert!(block.is_empty());
                }
            });
        }
    });
    finish(writer);
    std::fs::read(path).unwrap()
}

fn shuffled(n: usize, seed: u64) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        v.swap(i, (hash(seed ^ i as u64) % (i as u64 + 1)) as usize);
    }
    v
}

/// One thread in tile order, four and three threads in shuffled orders: byte-identical.
#[test]
fn identical_bytes_for_any_thread_count_and_order() {
    let dir = TempDir::new("determinism");
    let n_tiles = tiles(40, 30, (8, 8)).len();
    let in_order: Vec<usize> = (0..n_tiles).collect();
    for opts in [
        WriterOptions::default(),
        WriterOptions {
            mode: LogMode::Samples,
            colour: ColourCodec::F16,
            codec: BlockCodec::Zstd(3),
            policy: ValuePolicy::Keep,
        },
        WriterOptions {
            mode: LogMode::Aggregated,
            colour: ColourCodec::F16,
            codec: BlockCodec::Raw,
            policy: ValuePolicy::DropAndCount,
        },
    ] {
        let one = render(&dir.path("one.plog"), opts, 1, &in_order);
        let four = render(&dir.path("four.plog"), opts, 4, &shuffled(n_tiles, 1));
        let three = render(&dir.path("three.plog"), opts, 3, &shuffled(n_tiles, 2));
        let log = parse_log(&dir.path("one.plog"));
        // Each row of 5 tiles comes out as 5 disjoint row-range blocks.
        assert_eq!(log.header.counts.blocks, n_tiles as u64);
        assert!(
            log.header.counts.trie_nodes > 100,
            "{:?}",
            log.header.counts
        );
        assert!(one == four, "{opts:?}: 1 thread and 4 threads differ");
        assert!(one == three, "{opts:?}: 1 thread and 3 threads differ");
        // One block per thread reused for every tile (`submit_and_clear`), each tile filled
        // sample-major (every pixel reopened for each sample): the same bytes.
        let reused = render_finished(
            &dir.path("reused.plog"),
            opts,
            2,
            &shuffled(n_tiles, 3),
            true,
            |w| {
                w.finish().unwrap();
            },
        );
        assert!(
            one == reused,
            "{opts:?}: reused, sample-major blocks differ"
        );
    }
}

/// `finish` encodes blocks in parallel batches: one block per batch or all at once, on one
/// worker thread or four, gives the same bytes.
#[test]
fn identical_bytes_for_any_finish_batch_and_pool() {
    let dir = TempDir::new("finish-batch");
    let order: Vec<usize> = (0..tiles(40, 30, (8, 8)).len()).collect();
    let opts = WriterOptions::default();
    let reference = render(&dir.path("ref.plog"), opts, 2, &order);
    for (threads, batch) in [
        (1, Some(1)),
        (4, Some(1)),
        (4, Some(37)),
        (1, None),
        (4, None),
    ] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let bytes = render_finished(&dir.path("b.plog"), opts, 2, &order, false, |mut w| {
            if let Some(b) = batch {
                w.set_finish_batch(b);
            }
            pool.install(|| w.finish()).unwrap();
        });
        assert!(
            bytes == reference,
            "finish on {threads} threads with batch {batch:?} differs"
        );
    }
}

// ---------------------------------------------------------------------------------------
// Atomic finish, abort, drop, crash

fn one_block(
    writer: &LogWriter,
    pixels: std::ops::Range<u32>,
) -> pathlog::log::block::BlockBuilder {
    let node = writer.trie().path(&[Event::camera(), Event::background()]);
    let mut b = writer.new_block();
    for p in pixels {
        b.add(PixelId(p), node, 0, [p as f32, 1.0, 2.0]);
        b.add_samples(PixelId(p), 1);
    }
    b
}

#[test]
fn nothing_under_the_final_name_until_finish() {
    let dir = TempDir::new("atomic");
    let path = dir.path("frame.plog");
    let writer =
        LogWriter::create(&path, info(8, 2), &test_alphabet(), Default::default()).unwrap();
    assert!(!path.exists());
    writer.submit(one_block(&writer, 0..8)).unwrap();
    writer.submit(one_block(&writer, 8..16)).unwrap();
    assert!(!path.exists());
    let names = dir.names();
    assert_eq!(names.len(), 1, "{names:?}");
    assert!(names[0].starts_with("frame.plog.spill-"), "{names:?}");
    let started = std::time::Instant::now();
    let summary = writer.finish().unwrap();
    let took = started.elapsed().as_secs_f64();
    assert_eq!(summary.path, path);
    assert_eq!(dir.names(), ["frame.plog"], "no temporary file remains");
    // The finish's phases are measured, in order, inside the call.
    let t = summary.times;
    assert!(t.trie >= 0.0 && t.write > 0.0 && t.sync > 0.0, "{t:?}");
    assert!(t.trie + t.write + t.sync <= took, "{t:?} in {took} s");
    let log = parse_log(&path);
    assert_eq!(log.header.counts.pixels, 16);

    // An existing log is replaced only by a finished one.
    let writer =
        LogWriter::create(&path, info(8, 2), &test_alphabet(), Default::default()).unwrap();
    writer.submit(one_block(&writer, 0..3)).unwrap();
    assert_eq!(parse_log(&path).header.counts.pixels, 16);
    writer.finish().unwrap();
    assert_eq!(parse_log(&path).header.counts.pixels, 3);
    assert_eq!(dir.names(), ["frame.plog"]);
}

#[test]
fn abort_and_drop_remove_the_temporary_files() {
    let dir = TempDir::new("abort");
    let path = dir.path("frame.plog");
    let writer =
        LogWriter::create(&path, info(4, 4), &test_alphabet(), Default::default()).unwrap();
    writer.submit(one_block(&writer, 0..16)).unwrap();
    assert_eq!(dir.names().len(), 1);
    writer.abort();
    assert!(dir.names().is_empty(), "{:?}", dir.names());

    let writer =
        LogWriter::create(&path, info(4, 4), &test_alphabet(), Default::default()).unwrap();
    writer.submit(one_block(&writer, 0..4)).unwrap();
    drop(writer);
    assert!(dir.names().is_empty(), "{:?}", dir.names());

    // A writer dropped while a render thread panics cleans up too.
    let r = std::panic::catch_unwind(|| {
        let writer =
            LogWriter::create(&path, info(4, 4), &test_alphabet(), Default::default()).unwrap();
        writer.submit(one_block(&writer, 0..4)).unwrap();
        panic!("render failed");
    });
    assert!(r.is_err());
    assert!(dir.names().is_empty(), "{:?}", dir.names());
}

/// Builds the example (a no-op when it is fresh) and returns its executable.
fn example_binary() -> PathBuf {
    let out = Command::new(env!("CARGO"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["build", "--example", "write_log", "--message-format=json"])
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo build --example write_log failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|m| m["reason"] == "compiler-artifact" && m["target"]["name"] == "write_log")
        .find_map(|m| m["executable"].as_str().map(PathBuf::from))
        .expect("cargo reports the example's executable")
}

/// Kills the example writer after it has submitted some blocks: nothing appears under the
/// final name. Then runs it to completion: a valid log, and the leftovers of the killed
/// writer do not disturb it.
#[test]
fn a_killed_writer_leaves_no_file_under_the_final_name() {
    let exe = example_binary();
    let dir = TempDir::new("crash");
    let path = dir.path("x.plog");
    let mut child = Command::new(&exe)
        .arg(&path)
        .env("PATHLOG_EXAMPLE_PAUSE_AFTER_BLOCKS", "3")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let line = rx.recv_timeout(Duration::from_secs(120));
    child.kill().unwrap(); // SIGKILL on Unix: no destructor runs
    child.wait().unwrap();
    assert_eq!(line.as_deref(), Ok("paused"));
    assert!(!path.exists(), "a killed writer left {}", path.display());
    let names = dir.names();
    assert!(
        names
            .iter()
            .all(|n| n.starts_with("x.plog.spill-") || n.starts_with("x.plog.tmp-")),
        "{names:?}"
    );
    assert!(!names.is_empty(), "the spill file was being written");

    let out = Command::new(&exe).arg(&path).output().unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("wrote"));
    let log = parse_log(&path);
    assert_eq!(log.header.counts.pixels, 64 * 48);
    assert_eq!(log.header.counts.samples, 64 * 48 * 4);
    assert_eq!(log.header.counts.blocks, 12);
}

/// A finish asked to stop (a Ctrl-C during it) returns `Cancelled` and leaves no file at all.
#[test]
fn a_cancelled_finish_leaves_nothing() {
    let dir = TempDir::new("cancel");
    let path = dir.path("c.plog");
    let (w, h) = (16u32, 40u32);
    let writer =
        LogWriter::create(&path, info(w, h), &test_alphabet(), Default::default()).unwrap();
    for y in 0..h {
        writer
            .submit(one_block(&writer, y * w..(y + 1) * w))
            .unwrap();
    }
    let cancel = std::sync::atomic::AtomicBool::new(true);
    let err = writer.finish_or_cancel(&cancel).unwrap_err();
    assert_eq!(err.kind, LogErrorKind::Cancelled, "{err}");
    assert!(err.to_string().contains("c.plog"), "{err}");
    assert_eq!(dir.names(), Vec::<String>::new());
}

/// Temporaries left by a crashed run that had this process's pid (pid 1 in a container)
/// under the names the writer would pick first: `create` and `finish` take the next free
/// names, the log is complete, and the stale files are left as they were (they might be
/// another live process's, in another container sharing the folder).
#[test]
fn stale_temporaries_of_the_same_pid_do_not_stop_create_or_finish() {
    let dir = TempDir::new("stale");
    let path = dir.path("frame.plog");
    let pid = std::process::id();
    let stale_spill = dir.path(&format!("frame.plog.spill-{pid}-0"));
    let stale_tmp = dir.path(&format!("frame.plog.tmp-{pid}-0"));
    std::fs::write(&stale_spill, b"stale spill of a crashed run").unwrap();
    std::fs::write(&stale_tmp, b"stale log of a crashed run").unwrap();
    let writer =
        LogWriter::create(&path, info(8, 2), &test_alphabet(), Default::default()).unwrap();
    let spill = format!("frame.plog.spill-{pid}-1");
    assert!(dir.names().contains(&spill), "{:?}", dir.names());
    writer.submit(one_block(&writer, 0..8)).unwrap();
    writer.submit(one_block(&writer, 8..16)).unwrap();
    let summary = writer.finish().unwrap();
    assert_eq!(summary.path, path);
    assert_eq!(parse_log(&path).header.counts.pixels, 16);
    let mut want = vec![
        "frame.plog".to_string(),
        format!("frame.plog.spill-{pid}-0"),
        format!("frame.plog.tmp-{pid}-0"),
    ];
    want.sort();
    assert_eq!(
        dir.names(),
        want,
        "only the stale files remain beside the log"
    );
    assert_eq!(
        std::fs::read(&stale_spill).unwrap(),
        b"stale spill of a crashed run"
    );
    assert_eq!(
        std::fs::read(&stale_tmp).unwrap(),
        b"stale log of a crashed run"
    );
    // A writer dropped unfinished removes its own files only.
    let writer =
        LogWriter::create(&path, info(8, 2), &test_alphabet(), Default::default()).unwrap();
    writer.submit(one_block(&writer, 0..8)).unwrap();
    drop(writer);
    assert_eq!(dir.names(), want);
}

/// A log name of 250 bytes is valid, though `<name>.spill-<pid>-<n>` and
/// `<name>.tmp-<pid>-<n>` would pass the 255-byte limit: the temporaries get shorter names
/// in the same folder, and the log is written under its own name.
#[test]
fn a_250_byte_log_name_gets_temporaries_that_fit() {
    let dir = TempDir::new("long-name");
    let name = format!("{}.plog", "l".repeat(245));
    assert_eq!(name.len(), 250);
    let path = dir.path(&name);
    let writer =
        LogWriter::create(&path, info(8, 2), &test_alphabet(), Default::default()).unwrap();
    let names = dir.names();
    assert_eq!(names.len(), 1, "{names:?}");
    let spill = &names[0];
    assert!(spill.len() <= 255, "{spill}");
    assert!(
        spill.starts_with(&"l".repeat(200)) && spill.contains("~.spill-"),
        "{spill}"
    );
    writer.submit(one_block(&writer, 0..16)).unwrap();
    let summary = writer.finish().unwrap();
    assert_eq!(summary.path, path);
    assert_eq!(dir.names(), [name], "no temporary file remains");
    assert_eq!(parse_log(&path).header.counts.pixels, 16);
}

/// 200 blocks: each submit appends to the spill file (the writer keeps only a few numbers
/// per block), and the final file holds all 200.
#[test]
fn every_submit_goes_to_the_spill_file() {
    let dir = TempDir::new("spill");
    let path = dir.path("big.plog");
    let (w, h) = (16u32, 200u32);
    let writer =
        LogWriter::create(&path, info(w, h), &test_alphabet(), Default::default()).unwrap();
    let spill = dir.spill();
    let mut last = std::fs::metadata(&spill).unwrap().len();
    assert_eq!(last, 0);
    for y in 0..h {
        writer
            .submit(one_block(&writer, y * w..(y + 1) * w))
            .unwrap();
        let len = std::fs::metadata(&spill).unwrap().len();
        assert!(
            len > last,
            "block {y}: the spill did not grow ({last} → {len})"
        );
        last = len;
    }
    writer.finish().unwrap();
    assert!(!spill.exists());
    let log = parse_log(&path);
    assert_eq!(log.index.len(), 200);
    assert_eq!(log.header.counts.pixels, u64::from(w * h));
    for (y, b) in log.blocks.iter().enumerate() {
        assert_eq!(b[0].pixel, y as u32 * w);
        assert_eq!(b[0].entries[0].rgb, [(y as u32 * w) as f32, 1.0, 2.0]);
    }
}

// ---------------------------------------------------------------------------------------
// Edge cases and usage errors

#[test]
fn writer_is_send_and_sync() {
    fn shared<T: Send + Sync>() {}
    shared::<LogWriter>();
}

#[test]
fn a_log_without_blocks() {
    let dir = TempDir::new("empty");
    let path = dir.path("empty.plog");
    let opts = WriterOptions {
        policy: ValuePolicy::DropAndCount,
        ..Default::default()
    };
    let writer = LogWriter::create(&path, info(3, 3), &test_alphabet(), opts).unwrap();
    let node = writer.trie().path(&[Event::camera(), Event::background()]);
    let mut b = writer.new_block();
    b.add(PixelId(0), node, 0, [f32::NAN, 0.0, 0.0]);
    b.add(PixelId(1), node, 0, [-1.0, 0.0, 0.0]);
    assert!(b.is_empty());
    writer.submit(b).unwrap();
    writer.submit(writer.new_block()).unwrap();
    let summary = writer.finish().unwrap();
    let log = parse_log(&path);
    let c = &log.header.counts;
    assert_eq!((c.blocks, c.pixels, c.entries), (0, 0, 0));
    assert_eq!(
        (c.contributions, c.nonfinite, c.negative, c.dropped),
        (2, 1, 1, 2)
    );
    assert_eq!((c.trie_nodes, c.distinct_paths), (3, 1));
    assert_eq!(summary.sizes, Default::default());
}

/// More than 65,536 trie nodes: 4-byte node ids, still exact; the trie section raw with raw
/// blocks, and with zstd blocks several zstd frames.
#[test]
fn wide_node_ids() {
    wide_node_ids_with(BlockCodec::Raw);
    wide_node_ids_with(BlockCodec::Zstd(1));
}

fn wide_node_ids_with(codec: BlockCodec) {
    let dir = TempDir::new("wide");
    let path = dir.path("wide.plog");
    let mut alphabet = test_alphabet();
    for i in 0..300 {
        alphabet.objects.intern(&format!("o{i}"));
    }
    let opts = WriterOptions {
        codec,
        ..Default::default()
    };
    let writer = LogWriter::create(&path, info(4, 4), &alphabet, opts).unwrap();
    let t = writer.trie();
    let cam = t.child(NodeId::ROOT, Event::camera());
    let ev = |o: u32| Event {
        object: Some(ObjectId(o)),
        ..Event::new(EventType::Reflect, Scatter::Diffuse)
    };
    let mut b = writer.new_block();
    for o1 in (0..300).rev() {
        let n1 = t.child(cam, ev(o1));
        for o2 in 0..300 {
            let n2 = t.child(n1, ev(o2));
            if (o1 * 300 + o2) % 977 == 0 {
                let lit = t.child(n2, Event::light(Some(LightId(0))));
                b.add(PixelId(o2 % 16), lit, 0, [o1 as f32, o2 as f32, 0.5]);
            }
        }
    }
    writer.submit(b).unwrap();
    writer.finish().unwrap();
    let log = parse_log(&path);
    assert!(log.trie.len() > 1 << 16);
    assert_eq!(log.node_width, Some(4));
    let mut n = 0;
    for p in log.pixels() {
        for e in &p.entries {
            let s = log.trie.event_string(NodeId(e.node));
            let (o1, o2) = (s.0[1].object.unwrap().0, s.0[2].object.unwrap().0);
            assert_eq!(e.rgb, [o1 as f32, o2 as f32, 0.5]);
            assert_eq!(o2 % 16, p.pixel);
            n += 1;
        }
    }
    assert_eq!(n, (0..90_000).filter(|k| k % 977 == 0).count());
    // Its trie (> 1 MiB raw) is stored raw, or as several concatenated zstd frames, which the
    // reader decodes as one stream.
    let bytes = std::fs::read(&path).unwrap();
    let footer = Footer::from_bytes(&bytes[bytes.len() - FOOTER_LEN..], 0).unwrap();
    let at = footer.trie_offset as usize;
    let f = SectionFrame::from_bytes(&bytes[at..], SECTION_TRIE, 0).unwrap();
    let mut stored = &bytes[at + FRAME_LEN..at + FRAME_LEN + f.stored_len as usize];
    if codec == BlockCodec::Raw {
        assert_eq!((f.codec, f.stored_len), (0, f.raw_len));
    } else {
        let mut frames = 0;
        while !stored.is_empty() {
            let len = zstd::zstd_safe::find_frame_compressed_size(stored).unwrap();
            stored = &stored[len..];
            frames += 1;
        }
        assert!(frames >= 2, "{frames} frame(s) for {} raw bytes", f.raw_len);
    }
    let reader = LogReader::open(&path).unwrap();
    assert!(*reader.trie() == log.trie);
}

#[test]
fn create_rejects_bad_settings() {
    let dir = TempDir::new("create");
    let a = test_alphabet();
    let bad = |i: RenderInfo, opts: WriterOptions| {
        let e = LogWriter::create(dir.path("x.plog"), i, &a, opts).unwrap_err();
        assert!(matches!(e.kind, LogErrorKind::Usage(_)), "{e}");
        e.to_string()
    };
    let d = WriterOptions::default();
    assert!(bad(info(0, 4), d).contains("at least one pixel"));
    assert!(bad(info(4, 0), d).contains("at least one pixel"));
    assert!(bad(info(1 << 16, 1 << 16), d).contains("too large"));
    assert!(
        bad(
            RenderInfo {
                sample_range: (5, 4),
                ..info(4, 4)
            },
            d
        )
        .contains("sample range")
    );
    for crop in [(0, 0, 5, 4), (0, 0, 4, 5), (2, 0, 2, 4), (3, 3, 1, 1)] {
        let msg = bad(
            RenderInfo {
                crop: Some(crop),
                ..info(4, 4)
            },
            d,
        );
        assert!(msg.contains("crop"), "{msg}");
    }
    let z = WriterOptions {
        codec: BlockCodec::Zstd(99),
        ..d
    };
    assert!(bad(info(4, 4), z).contains("zstd level"));
    assert!(dir.names().is_empty());

    let missing = dir.path("no-such-folder").join("x.plog");
    let e = LogWriter::create(&missing, info(4, 4), &a, d).unwrap_err();
    assert!(matches!(e.kind, LogErrorKind::Usage(_)));
    assert!(e.to_string().contains("no-such-folder"), "{e}");

    // A crop inside the image is fine.
    let ok = RenderInfo {
        crop: Some((1, 1, 4, 4)),
        ..info(4, 4)
    };
    LogWriter::create(dir.path("x.plog"), ok, &a, d)
        .unwrap()
        .abort();
    assert!(dir.names().is_empty());
}

#[test]
fn submit_rejects_bad_blocks_and_keeps_going() {
    let dir = TempDir::new("submit");
    let path = dir.path("x.plog");
    let writer =
        LogWriter::create(&path, info(4, 4), &test_alphabet(), Default::default()).unwrap();
    let usage = |r: Result<(), pathlog::log::LogError>| match r {
        Err(e) if matches!(e.kind, LogErrorKind::Usage(_)) => e.to_string(),
        other => panic!("expected a usage error, got {other:?}"),
    };
    // Outside the image.
    assert!(usage(writer.submit(one_block(&writer, 15..17))).contains("outside"));
    // A node the trie never made.
    let mut b = writer.new_block();
    b.add(PixelId(0), NodeId(12345), 0, [1.0; 3]);
    assert!(usage(writer.submit(b)).contains("node id 12345"));
    // An entry on the root, the empty path (`verify` calls such a log damaged).
    let mut b = writer.new_block();
    b.add(PixelId(1), NodeId::ROOT, 0, [1.0; 3]);
    assert!(usage(writer.submit(b)).contains("pixel id 1: an entry on the trie's root"));
    // (An id inside a chunk of ids handed out but never made passes `submit`: `finish`
    // refuses it, see `finish_rejects_entries_of_ids_the_trie_never_made`.)
    // A block of the other mode.
    let b = pathlog::log::block::BlockBuilder::new(LogMode::Samples, ValuePolicy::Keep);
    assert!(usage(writer.submit(b)).contains("mode"));
    // A kept block is emptied by a failed submission too.
    let mut kept = one_block(&writer, 15..17);
    assert!(usage(writer.submit_and_clear(&mut kept)).contains("outside"));
    assert!(kept.is_empty());
    assert_eq!(kept.counts().contributions, 0);
    // A pixel in two blocks; the rejected block leaves its other pixels free.
    writer.submit(one_block(&writer, 0..4)).unwrap();
    let mut b = one_block(&writer, 4..6);
    b.add_samples(PixelId(3), 1);
    assert!(usage(writer.submit(b)).contains("(3, 0)"));
    writer.submit(one_block(&writer, 4..8)).unwrap();
    writer.finish().unwrap();
    // Outside the crop window.
    let cropped = RenderInfo {
        crop: Some((1, 0, 4, 4)),
        ..info(4, 4)
    };
    let w2 = LogWriter::create(
        dir.path("c.plog"),
        cropped,
        &test_alphabet(),
        Default::default(),
    )
    .unwrap();
    assert!(usage(w2.submit(one_block(&w2, 4..6))).contains("crop window"));
    w2.submit(one_block(&w2, 5..8)).unwrap();
    w2.abort();
    let log = parse_log(&path);
    assert_eq!(log.header.counts.pixels, 8);
    assert_eq!(dir.names(), ["x.plog"]);
}

#[test]
fn finish_rejects_events_outside_the_alphabet() {
    let dir = TempDir::new("events");
    let path = dir.path("x.plog");
    let cases: [(Event, &str); 3] = [
        (
            Event {
                object: Some(ObjectId(7)),
                ..Event::new(EventType::Reflect, Scatter::Diffuse)
            },
            "object label id 7",
        ),
        (Event::light(Some(LightId(2))), "light id 2"),
        (
            Event {
                light: Some(LightId(0)),
                ..Event::new(EventType::Reflect, Scatter::Diffuse)
            },
            "only L events",
        ),
    ];
    for (bad, why) in cases {
        let writer =
            LogWriter::create(&path, info(2, 2), &test_alphabet(), Default::default()).unwrap();
        let good = writer.trie().path(&[Event::camera(), Event::background()]);
        let node = writer.trie().path(&[Event::camera(), bad]);
        finish_refused(writer, [good, node], &dir, &[why, "trie node", "C<"]);
    }
}

/// A child made of a node id the trie never made (a gap among the sparse builder ids, an id
/// beyond them) cannot be placed in the trie: finish refuses the log instead of panicking or
/// writing a node id that means nothing.
#[test]
fn finish_rejects_children_of_ids_the_trie_never_made() {
    let dir = TempDir::new("orphans");
    let path = dir.path("x.plog");
    for bogus in [None, Some(1u32 << 30)] {
        let writer =
            LogWriter::create(&path, info(2, 2), &test_alphabet(), Default::default()).unwrap();
        let t = writer.trie();
        let good = t.path(&[Event::camera(), Event::background()]);
        // A gap: inside the chunks of ids handed out, but never made.
        let parent = bogus.unwrap_or_else(|| unmade_id(t));
        let orphan = t.child(NodeId(parent), Event::background());
        finish_refused(
            writer,
            [good, orphan],
            &dir,
            &["not reachable from the root"],
        );
    }
}

/// An id the trie handed out a chunk for but never made.
fn unmade_id(t: &pathlog::log::TrieBuilder) -> u32 {
    for k in 0..20 {
        t.path(&[Event::camera(), scatter_event(k % 7), terminator(k % 3)]);
    }
    // The last id of the last chunk: a shard that made a few nodes did not fill it.
    let id = t.ids().bound() - 1;
    assert!(t.ids().contains(id) && t.len() < id as usize);
    id
}

/// An entry whose node id is inside the ids handed out but was never made: finish refuses
/// the log, naming the pixel and the id.
#[test]
fn finish_rejects_entries_of_ids_the_trie_never_made() {
    let dir = TempDir::new("unmade");
    let path = dir.path("x.plog");
    let writer =
        LogWriter::create(&path, info(2, 2), &test_alphabet(), Default::default()).unwrap();
    let good = writer.trie().path(&[Event::camera(), Event::background()]);
    let gap = unmade_id(writer.trie());
    let why = format!("node id {gap} was not made");
    finish_refused(writer, [good, NodeId(gap)], &dir, &[&why, "pixel (1, 0)"]);
}

/// Per-thread trie handles: pixels whose paths come from different handles (each pixel from
/// one) give the same bytes as the shared trie; one pixel holding one path under two
/// handles' ids is refused.
#[test]
fn local_trie_handles_give_the_shared_trie_s_log() {
    let dir = TempDir::new("handles");
    let (w, h) = (8u32, 4u32);
    let paths: Vec<Vec<Event>> = (0..30)
        .map(|k| {
            vec![
                Event::camera(),
                scatter_event(k % 7),
                scatter_event(k % 5),
                terminator(k % 3),
            ]
        })
        .collect();
    let write = |name: &str, handles: usize, mode: LogMode| {
        let path = dir.path(name);
        let opts = WriterOptions {
            mode,
            ..Default::default()
        };
        let writer = LogWriter::create(&path, info(w, h), &test_alphabet(), opts).unwrap();
        {
            let mut locals: Vec<_> = (0..handles).map(|_| writer.trie().local()).collect();
            let mut b = writer.new_block();
            for p in 0..w * h {
                for s in 0..3u32 {
                    let events = &paths[((p * 7 + s * 3) % 30) as usize];
                    let node = match locals.len() {
                        0 => writer.trie().path(events),
                        n => {
                            let l = &mut locals[(p as usize / 3) % n];
                            events.iter().fold(NodeId::ROOT, |n, e| l.child(n, *e))
                        }
                    };
                    b.add(PixelId(p), node, s, [p as f32, s as f32, 0.5]);
                }
                b.add_samples(PixelId(p), 3);
            }
            writer.submit(b).unwrap();
        }
        writer.finish().unwrap();
        std::fs::read(&path).unwrap()
    };
    for mode in [LogMode::Aggregated, LogMode::Samples] {
        let shared = write("shared.plog", 0, mode);
        assert_eq!(write("one.plog", 1, mode), shared, "{mode:?}");
        assert_eq!(write("three.plog", 3, mode), shared, "{mode:?}");
    }
    let path = dir.path("twice.plog");
    let writer =
        LogWriter::create(&path, info(w, h), &test_alphabet(), Default::default()).unwrap();
    // (A complete path: an entry on the bare `C` would be refused for that first.)
    let cb = |l: &mut pathlog::log::LocalTrie<'_>| {
        let c = l.child(NodeId::ROOT, Event::camera());
        l.child(c, Event::background())
    };
    let a = cb(&mut writer.trie().local());
    let b = cb(&mut writer.trie().local());
    let mut block = writer.new_block();
    block.add(PixelId(5), a, 0, [1.0; 3]);
    block.add(PixelId(5), b, 1, [1.0; 3]);
    writer.submit(block).unwrap();
    let e = writer.finish().unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e.kind, LogErrorKind::Usage(_)), "{msg}");
    assert!(
        msg.contains("pixel (5, 0)") && msg.contains("two trie handles"),
        "{msg}"
    );
    assert!(!path.exists());
}

/// Submits one contribution of `nodes[i]` to pixel `i`, then asserts that finish fails with
/// a usage error whose message holds every one of `want`, leaving nothing in `dir`.
fn finish_refused(writer: LogWriter, nodes: [NodeId; 2], dir: &TempDir, want: &[&str]) {
    let mut b = writer.new_block();
    for (i, node) in nodes.into_iter().enumerate() {
        b.add(PixelId(i as u32), node, 0, [1.0; 3]);
    }
    writer.submit(b).unwrap();
    let e = writer.finish().unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e.kind, LogErrorKind::Usage(_)), "{msg}");
    assert!(want.iter().all(|w| msg.contains(w)), "{msg}");
    assert!(dir.names().is_empty(), "{:?}", dir.names());
}

/// Tiles overlap in pixel-id range; the format wants disjoint, increasing ranges. Each row of
/// tiles is merged in pixel order and cut into as many row-range blocks as it had tiles.
#[test]
fn tiles_become_disjoint_row_range_blocks() {
    let dir = TempDir::new("regroup");
    let path = dir.path("tiles.plog");
    let (w, h) = (12u32, 8u32);
    let writer =
        LogWriter::create(&path, info(w, h), &test_alphabet(), Default::default()).unwrap();
    let node = writer.trie().path(&[Event::camera(), Event::background()]);
    // 4 × 4 tiles, submitted last to first.
    for tile in tiles(w, h, (4, 4)).iter().rev() {
        let mut b = writer.new_block();
        for &p in tile {
            b.add(PixelId(p), node, 0, [p as f32; 3]);
        }
        writer.submit(b).unwrap();
    }
    writer.finish().unwrap();
    let log = parse_log(&path);
    let ranges: Vec<(u32, u32)> = log
        .index
        .iter()
        .map(|b| (b.first_pixel, b.last_pixel))
        .collect();
    // 3 tiles of 16 pixels per tile row → 3 blocks of 16 consecutive pixels.
    let want: Vec<(u32, u32)> = (0..6).map(|k| (16 * k, 16 * k + 15)).collect();
    assert_eq!(ranges, want);
    for p in log.pixels() {
        assert_eq!(p.entries[0].rgb, [p.pixel as f32; 3]);
    }

    // Interleaved blocks that are not tiles: {0, 10} and {5}; and a separate {20, 21}.
    let path = dir.path("odd.plog");
    let writer =
        LogWriter::create(&path, info(w, h), &test_alphabet(), Default::default()).unwrap();
    let node = writer.trie().path(&[Event::camera(), Event::background()]);
    for set in [&[20u32, 21][..], &[5], &[0, 10]] {
        let mut b = writer.new_block();
        for &p in set {
            b.add(PixelId(p), node, 0, [1.0; 3]);
            b.add_samples(PixelId(p), 2);
        }
        writer.submit(b).unwrap();
    }
    writer.finish().unwrap();
    let log = parse_log(&path);
    let blocks: Vec<Vec<u32>> = log
        .blocks
        .iter()
        .map(|b| b.iter().map(|p| p.pixel).collect())
        .collect();
    assert_eq!(blocks, [vec![0, 5], vec![10], vec![20, 21]]);
}

fn same_pixels(a: &[PixelData], b: &[PixelData]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            (x.pixel, x.samples, x.entries.len()) == (y.pixel, y.samples, y.entries.len())
                && x.entries.iter().zip(&y.entries).all(|(e, f)| {
                    (e.node, e.sample) == (f.node, f.sample)
                        && e.rgb
                            .iter()
                            .zip(f.rgb)
                            .all(|(u, v)| u.to_bits() == v.to_bits())
                })
        })
}

/// The reader (`LogReader::open`) accepts what the writer writes, tiles and all, and reads
/// back the same header, index and blocks as the format-level parser here.
#[test]
fn the_reader_opens_what_the_writer_writes() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let dir = TempDir::new("reader");
    let mut runner = TestRunner::deterministic();
    for k in 0..12 {
        let mut case = case_strategy().new_tree(&mut runner).unwrap().current();
        case.width = 9;
        case.height = 7;
        case.tile = (4, 3);
        case.samples = vec![1; 63];
        case.contributions.iter_mut().for_each(|c| c.0 %= 63);
        case.opts.mode = [LogMode::Aggregated, LogMode::Samples][k % 2];
        let path = dir.path(&format!("{k}.plog"));
        write_case(&case, &path);
        let log = parse_log(&path);
        let r = LogReader::open(&path).unwrap_or_else(|e| panic!("{:?}: {e}", case.opts));
        assert_eq!(r.header(), &log.header);
        assert_eq!(r.trie(), &log.trie);
        assert_eq!(r.blocks(), &log.index[..]);
        for (i, px) in log.blocks.iter().enumerate() {
            let v = r.block(i).unwrap();
            assert!(same_pixels(&v.to_pixels(), px), "block {i}");
        }
    }
    // And the example's kind of log: many tiles on many threads.
    let path = dir.path("tiles.plog");
    let order: Vec<usize> = (0..tiles(40, 30, (8, 8)).len()).collect();
    render(&path, WriterOptions::default(), 4, &order);
    let r = LogReader::open(&path).unwrap();
    assert_eq!(r.blocks().len(), parse_log(&path).index.len());
}

/// A usage error's text (and that it is one).
fn usage_text(r: Result<(), pathlog::log::LogError>) -> String {
    match r {
        Err(e) if matches!(e.kind, LogErrorKind::Usage(_)) => e.to_string(),
        other => panic!("expected a usage error, got {other:?}"),
    }
}

#[test]
fn usage_errors_carry_no_byte_position_and_name_unhanded_ids() {
    let dir = TempDir::new("usage-text");
    let writer = LogWriter::create(
        dir.path("x.plog"),
        info(2, 1),
        &test_alphabet(),
        Default::default(),
    )
    .unwrap();
    // No node made yet: the trie has handed out no ids.
    let mut b = writer.new_block();
    b.add(PixelId(0), NodeId(9336), 0, [1.0; 3]);
    let msg = usage_text(writer.submit(b));
    assert!(!msg.contains("at byte"), "{msg}");
    assert!(
        msg.contains("node id 9336") && msg.contains("no ids yet"),
        "{msg}"
    );
    let e = LogWriter::create(
        dir.path("y.plog"),
        info(0, 1),
        &test_alphabet(),
        Default::default(),
    )
    .unwrap_err();
    assert!(!e.to_string().contains("at byte"), "{e}");
    assert!(e.to_string().contains("y.plog"), "{e}");
}

#[test]
fn a_sample_count_overflow_is_refused_naming_the_pixel() {
    let dir = TempDir::new("samples-overflow");
    let writer = LogWriter::create(
        dir.path("x.plog"),
        info(4, 1),
        &test_alphabet(),
        Default::default(),
    )
    .unwrap();
    let mut b = writer.new_block();
    b.add_samples(PixelId(2), u32::MAX);
    b.add_samples(PixelId(2), 2);
    assert_eq!(b.samples_overflow(), Some(PixelId(2)));
    let msg = usage_text(writer.submit(b));
    assert!(
        msg.contains("pixel (2, 0)") && msg.contains("2^32"),
        "{msg}"
    );
    // A total that fits u32 but exceeds the sample range's 4 samples.
    let mut b = writer.new_block();
    b.add_samples(PixelId(1), 3);
    b.add_samples(PixelId(1), 2);
    let msg = usage_text(writer.submit(b));
    assert!(
        msg.contains("pixel (1, 0)") && msg.contains("5 samples"),
        "{msg}"
    );
    // Exactly the range is fine, and the refused pixels are free again.
    let mut b = one_block(&writer, 0..4);
    b.add_samples(PixelId(1), 3);
    writer.submit(b).unwrap();
    let s = writer.finish().unwrap();
    assert_eq!(s.header.counts.samples, 4 + 3);
}

#[test]
fn samples_outside_the_declared_range_are_refused() {
    let dir = TempDir::new("sample-range");
    let ranged = RenderInfo {
        spp: 8,
        sample_range: (4, 8),
        ..info(4, 1)
    };
    let opts = WriterOptions {
        mode: LogMode::Samples,
        ..Default::default()
    };
    let writer = LogWriter::create(dir.path("x.plog"), ranged, &test_alphabet(), opts).unwrap();
    let node = writer.trie().path(&[Event::camera(), Event::background()]);
    for bad in [0u32, 3, 8, 100, u32::MAX] {
        let mut b = writer.new_block();
        b.add(PixelId(1), node, 5, [1.0; 3]);
        b.add(PixelId(1), node, bad, [1.0; 3]);
        let msg = usage_text(writer.submit(b));
        assert!(
            msg.contains("pixel (1, 0)") && msg.contains(&format!("sample index {bad}")),
            "{msg}"
        );
    }
    let mut b = writer.new_block();
    for s in 4..8 {
        b.add(PixelId(1), node, s, [1.0; 3]);
    }
    b.add_samples(PixelId(1), 4);
    writer.submit(b).unwrap();
    let s = writer.finish().unwrap();
    assert_eq!(s.header.counts.entries, 4);
    // A sample range beyond the samples per pixel.
    let beyond = RenderInfo {
        spp: 4,
        sample_range: (0, 10),
        ..info(4, 1)
    };
    let e = LogWriter::create(dir.path("y.plog"), beyond, &test_alphabet(), opts).unwrap_err();
    assert!(matches!(e.kind, LogErrorKind::Usage(_)));
    assert!(
        e.to_string().contains("[0, 10)") && e.to_string().contains("4 samples"),
        "{e}"
    );
}

#[test]
fn a_block_of_another_value_policy_is_refused() {
    let dir = TempDir::new("policy");
    let writer = LogWriter::create(
        dir.path("x.plog"),
        info(2, 1),
        &test_alphabet(),
        Default::default(),
    )
    .unwrap();
    let node = writer.trie().path(&[Event::camera(), Event::background()]);
    let mut b =
        pathlog::log::block::BlockBuilder::new(LogMode::Aggregated, ValuePolicy::DropAndCount);
    b.add(PixelId(0), node, 0, [f32::NAN, 1.0, 1.0]);
    b.add_samples(PixelId(0), 1);
    let msg = usage_text(writer.submit(b));
    assert!(
        msg.contains("DropAndCount") && msg.contains("new_block"),
        "{msg}"
    );
    writer.submit(one_block(&writer, 0..2)).unwrap();
    let path = dir.path("x.plog");
    writer.finish().unwrap();
    assert!(LogReader::open(&path).unwrap().verify().ok);
}

/// Four contributions of 1e38 to one (pixel, path) overflow f32 when summed.
fn overflowing_sum(policy: ValuePolicy) -> (pathlog::log::LogSummary, Vec<PixelData>) {
    let dir = TempDir::new("overflow-sum");
    let path = dir.path("x.plog");
    let opts = WriterOptions {
        policy,
        ..Default::default()
    };
    let writer = LogWriter::create(&path, info(2, 1), &test_alphabet(), opts).unwrap();
    let node = writer.trie().path(&[Event::camera(), Event::background()]);
    let other = writer
        .trie()
        .path(&[Event::camera(), Event::light(Some(LightId(0)))]);
    let mut b = writer.new_block();
    for s in 0..4 {
        b.add(PixelId(0), node, s, [1e38, 0.5, 0.25]);
    }
    b.add(PixelId(0), other, 0, [1.0; 3]);
    b.add(PixelId(1), node, 0, [2.0; 3]);
    b.add_samples(PixelId(0), 4);
    b.add_samples(PixelId(1), 4);
    writer.submit(b).unwrap();
    let s = writer.finish().unwrap();
    let r = LogReader::open(&path).unwrap();
    let v = r.verify();
    assert!(v.ok, "{:?}", v.problems);
    let pixels = r.block(0).unwrap().to_pixels();
    (s, pixels)
}

#[test]
fn an_aggregated_sum_that_overflows_f32_is_counted_and_dropped_by_drop_and_count() {
    let (keep, pixels) = overflowing_sum(ValuePolicy::Keep);
    let c = keep.header.counts;
    assert_eq!((c.contributions, c.nonfinite, c.dropped), (6, 1, 0));
    assert_eq!(c.entries, 3);
    assert_eq!(pixels[0].entries.len(), 2);
    assert!(pixels[0].entries.iter().any(|e| e.rgb[0] == f32::INFINITY));

    let (drop, pixels) = overflowing_sum(ValuePolicy::DropAndCount);
    let c = drop.header.counts;
    assert_eq!((c.contributions, c.nonfinite, c.dropped), (6, 1, 1));
    assert_eq!(c.entries, 2);
    // Pixel 0 keeps its finite path, pixel 1 is untouched.
    assert_eq!(pixels[0].entries.len(), 1);
    assert_eq!(pixels[0].entries[0].rgb, [1.0; 3]);
    assert_eq!(pixels[0].samples, 4);
    assert_eq!(pixels[1].entries[0].rgb, [2.0; 3]);
}

/// Finishes a writer whose pixel 0 has an entry on `bad` (and pixel 1 a good one); the
/// finish's usage error text.
fn finish_with_entry_on(events: &[Event], name: &str) -> String {
    let dir = TempDir::new(name);
    let path = dir.path("x.plog");
    let writer =
        LogWriter::create(&path, info(2, 1), &test_alphabet(), Default::default()).unwrap();
    let good = writer.trie().path(&[Event::camera(), Event::background()]);
    let bad = writer.trie().path(events);
    let mut b = writer.new_block();
    b.add(PixelId(0), bad, 0, [1.0; 3]);
    b.add(PixelId(1), good, 0, [1.0; 3]);
    writer.submit(b).unwrap();
    let e = writer.finish().unwrap_err();
    assert!(matches!(e.kind, LogErrorKind::Usage(_)), "{e}");
    assert!(!path.exists());
    assert!(dir.names().is_empty(), "{:?}", dir.names());
    e.to_string()
}

#[test]
fn finish_refuses_entries_and_nodes_that_are_not_complete_paths() {
    let floor = Event {
        object: Some(ObjectId(0)),
        ..Event::new(EventType::Reflect, Scatter::Diffuse)
    };
    let key = Event::light(Some(LightId(0)));
    let fill = Event::light(Some(LightId(1)));
    // The bare camera node, and a path without its terminator: nodes fine, entries not.
    let msg = finish_with_entry_on(&[Event::camera()], "bare-c");
    assert!(
        msg.contains("pixel (0, 0)") && msg.contains("not a complete path"),
        "{msg}"
    );
    assert!(msg.contains("of C,"), "{msg}");
    let msg = finish_with_entry_on(&[Event::camera(), floor], "no-terminator");
    assert!(
        msg.contains("pixel (0, 0)") && msg.contains("C<RD'floor'>"),
        "{msg}"
    );
    // Nodes that are no prefix of a complete path, named with their event string.
    let msg = finish_with_entry_on(&[floor, key], "no-camera");
    assert!(
        msg.contains("<RD'floor'>") && msg.contains("begins with the camera"),
        "{msg}"
    );
    let msg = finish_with_entry_on(&[Event::camera(), key, floor, fill], "after-terminator");
    assert!(
        msg.contains("C<L'key'><RD'floor'>") && msg.contains("nothing may follow"),
        "{msg}"
    );
    let msg = finish_with_entry_on(&[Event::camera(), Event::camera(), key], "c-twice");
    assert!(
        msg.contains("CC") && msg.contains("only begins a path"),
        "{msg}"
    );
}

#[test]
fn finish_refuses_a_node_after_a_terminator_even_without_entries() {
    let dir = TempDir::new("dangling");
    let path = dir.path("x.plog");
    let writer =
        LogWriter::create(&path, info(1, 1), &test_alphabet(), Default::default()).unwrap();
    let good = writer.trie().path(&[Event::camera(), Event::background()]);
    writer.trie().child(good, Event::background());
    let mut b = writer.new_block();
    b.add(PixelId(0), good, 0, [1.0; 3]);
    writer.submit(b).unwrap();
    let e = writer.finish().unwrap_err();
    assert!(
        e.to_string().contains("CBB") && e.to_string().contains("nothing may follow"),
        "{e}"
    );
}

#[test]
fn labels_lpe_syntax_cannot_name_are_refused_at_create() {
    let dir = TempDir::new("labels");
    for (table, name) in [("object", "it's"), ("material", ""), ("light", "'")] {
        let mut a = test_alphabet();
        match table {
            "object" => a.objects.intern(name),
            "material" => a.materials.intern(name),
            _ => a.lights.intern(name),
        };
        let e =
            LogWriter::create(dir.path("x.plog"), info(1, 1), &a, Default::default()).unwrap_err();
        assert!(matches!(e.kind, LogErrorKind::Usage(_)), "{e}");
        let msg = e.to_string();
        assert!(msg.contains(table), "{msg}");
        if name.is_empty() {
            assert!(msg.contains("empty"), "{msg}");
        } else {
            assert!(msg.contains(&format!("{name:?}")), "{msg}");
        }
    }
    assert!(dir.names().is_empty());
}

#[test]
fn pixel_ids_checked() {
    assert_eq!(PixelId::new(3, 2, 4), PixelId(11));
    assert_eq!(PixelId::checked(3, 2, 4), Some(PixelId(11)));
    assert_eq!(PixelId::checked(4, 2, 4), None);
    assert_eq!(PixelId::checked(0, u32::MAX, 2), None);
}

#[cfg(debug_assertions)]
#[test]
#[should_panic(expected = "outside an image 4 pixels wide")]
fn pixel_id_new_asserts_x_inside_the_width_in_debug_builds() {
    let _ = PixelId::new(4, 0, 4);
}

#[cfg(unix)]
#[test]
fn only_a_regular_file_at_the_path_is_replaced() {
    use std::os::unix::fs::FileTypeExt;
    use std::os::unix::net::UnixListener;
    let dir = TempDir::new("targets");
    let a = test_alphabet();
    let create = |p: &Path| LogWriter::create(p, info(2, 1), &a, Default::default());
    // A regular file is replaced.
    let file = dir.path("old.plog");
    std::fs::write(&file, b"old render").unwrap();
    let w = create(&file).unwrap();
    w.submit(one_block(&w, 0..2)).unwrap();
    w.finish().unwrap();
    assert!(LogReader::open(&file).unwrap().verify().ok);
    // A FIFO, a socket, a symbolic link (even to a regular file), a folder: refused.
    let fifo = dir.path("fifo");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let sock = dir.path("sock");
    let _listener = UnixListener::bind(&sock).unwrap();
    let link = dir.path("link");
    std::os::unix::fs::symlink(&file, &link).unwrap();
    let folder = dir.path("folder");
    std::fs::create_dir(&folder).unwrap();
    for (p, what) in [
        (&fifo, "a FIFO"),
        (&sock, "a socket"),
        (&link, "a symbolic link"),
        (&folder, "a folder"),
    ] {
        let e = create(p).unwrap_err();
        assert!(matches!(e.kind, LogErrorKind::Usage(_)), "{e}");
        assert!(e.to_string().contains(what), "{e}");
    }
    assert!(
        std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo()
    );
    // Something appearing under the name after `create` is not replaced either.
    let late = dir.path("late.plog");
    let w = create(&late).unwrap();
    w.submit(one_block(&w, 0..2)).unwrap();
    assert!(
        Command::new("mkfifo")
            .arg(&late)
            .status()
            .unwrap()
            .success()
    );
    let e = w.finish().unwrap_err();
    assert!(e.to_string().contains("a FIFO"), "{e}");
    assert!(
        std::fs::symlink_metadata(&late)
            .unwrap()
            .file_type()
            .is_fifo()
    );
    // Nothing but what the test made is left.
    let mut names = dir.names();
    names.retain(|n| {
        !["fifo", "sock", "link", "folder", "late.plog", "old.plog"].contains(&n.as_str())
    });
    assert!(names.is_empty(), "{names:?}");
}

#[test]
fn of_two_writers_on_one_path_the_last_finish_wins() {
    let dir = TempDir::new("two-writers");
    let path = dir.path("x.plog");
    let a = test_alphabet();
    let first = LogWriter::create(&path, info(2, 1), &a, Default::default()).unwrap();
    let second = LogWriter::create(&path, info(3, 1), &a, Default::default()).unwrap();
    second.submit(one_block(&second, 0..3)).unwrap();
    first.submit(one_block(&first, 0..2)).unwrap();
    second.finish().unwrap();
    first.finish().unwrap();
    assert_eq!(LogReader::open(&path).unwrap().header().info.width, 2);
    assert_eq!(dir.names(), ["x.plog"]);
}
