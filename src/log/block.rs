//! One block of pixels: accumulation while rendering, encoding, and decoding (zero-copy for
//! raw blocks read from a memory map).
//!
//! A block's payload is a 64-byte directory (the stored length of each of five segments,
//! `u64` little-endian, then padding) followed by the segments, each starting at a multiple
//! of 64 bytes from the payload start:
//!
//! | # | segment | raw content |
//! |---|---|---|
//! | 0 | pixels | per pixel, LEB128 varints: pixel id − previous pixel id (the first: − `first_pixel`), sample count, entry count |
//! | 1 | nodes | `n_entries` node ids, `u16` or `u32` (`node_width`) |
//! | 2 | colours | `n_entries` × RGB, `f32` × 3 (12 bytes) or `f16` × 3 (6 bytes) |
//! | 3 | samples | samples mode: `n_entries` sample indices, `u32`; else empty |
//! | 4 | escapes | f16: `n_escapes` × (`u32` entry index, `f32` × 3), indices increasing; else empty |
//!
//! Raw blocks store segments as they are; zstd blocks compress each segment separately, the
//! fixed-width ones (1–3) after byte-plane shuffling (all first bytes, then all second
//! bytes, …), which lets zstd see the slowly varying exponent bytes together.

use std::borrow::Cow;

use half::f16;

use crate::log::PixelId;
use crate::log::error::{LogError, LogErrorKind};
use crate::log::format::{
    BLOCK_HEADER_LEN, BlockCodec, BlockHeader, ColourCodec, LogMode, ValuePolicy, align_up, crc32,
    get_varint, put_varint, u64_at,
};
use crate::log::trie::NodeId;

/// Number of payload segments.
pub const SEGMENTS: usize = 5;
/// Bytes of the segment directory at the start of a payload.
pub const DIRECTORY_LEN: usize = 64;
/// Largest accepted ratio of decoded to stored bytes for a zstd segment: bounds the memory a
/// forged block can make the reader allocate, relative to the file's size.
pub const MAX_ZSTD_RATIO: u64 = 16_384;

/// The smallest positive normal f16; smaller non-zero values are escaped as exact f32.
const F16_MIN_NORMAL: f32 = 6.103_515_6e-5;
const F16_MAX: f32 = 65_504.0;

/// One stored entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Entry {
    pub node: u32,
    /// Sample index (samples mode); 0 in aggregated mode.
    pub sample: u32,
    pub rgb: [f32; 3],
}

/// One pixel's data, entries sorted by (node, sample).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PixelData {
    pub pixel: u32,
    pub samples: u32,
    pub entries: Vec<Entry>,
}

impl PixelData {
    /// Equality with colours compared bit for bit (so NaN equals the same NaN, and -0 is
    /// not 0): what "read back exactly" means for a log.
    pub fn bit_eq(&self, other: &PixelData) -> bool {
        self.pixel == other.pixel
            && self.samples == other.samples
            && self.entries.len() == other.entries.len()
            && self.entries.iter().zip(&other.entries).all(|(e, f)| {
                e.node == f.node
                    && e.sample == f.sample
                    && e.rgb
                        .iter()
                        .zip(f.rgb)
                        .all(|(u, v)| u.to_bits() == v.to_bits())
            })
    }
}

/// [`PixelData::bit_eq`] over two lists.
pub fn pixels_bit_eq(a: &[PixelData], b: &[PixelData]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.bit_eq(y))
}

/// Counts of what a builder was given: the log header's value counts are their sums over
/// the submitted blocks (see `docs/log-format.md` §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ValueCounts {
    /// Every [`BlockBuilder::add`] call, dropped ones included.
    pub contributions: u64,
    /// Contributions with a NaN or infinite component, plus aggregated sums of finite
    /// values that overflow f32 (one each).
    pub nonfinite: u64,
    /// Finite contributions with a negative component.
    pub negative: u64,
    /// Contributions (and overflowing sums) left out under [`ValuePolicy::DropAndCount`].
    pub dropped: u64,
}

impl ValueCounts {
    /// Adds `o`'s counts to these.
    pub fn add(&mut self, o: &ValueCounts) {
        self.contributions += o.contributions;
        self.nonfinite += o.nonfinite;
        self.negative += o.negative;
        self.dropped += o.dropped;
    }
}

/// A closed pixel of a [`BlockBuilder`]: its entries are `start..start + len` of the
/// builder's closed columns.
#[derive(Debug, Clone, Copy)]
struct Run {
    pixel: u32,
    samples: u32,
    start: usize,
    len: u32,
    /// Reopened since (its entries moved back to the open pixel): skipped.
    dead: bool,
}

/// One slot of [`SlotTable`]: free unless `stamp` is the table's current stamp.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    stamp: u32,
    node: u32,
    index: u32,
}

/// Node → position in the open pixel's sums: open addressing with linear probing, emptied in
/// O(1) by moving to a new stamp.
#[derive(Debug)]
struct SlotTable {
    slots: Vec<Slot>,
    /// log2 of `slots.len()`.
    bits: u32,
    stamp: u32,
    len: usize,
}

impl SlotTable {
    const INITIAL_BITS: u32 = 6;

    fn new() -> SlotTable {
        SlotTable {
            slots: Vec::new(),
            bits: 0,
            stamp: 1,
            len: 0,
        }
    }

    #[inline(always)]
    fn home(&self, node: u32) -> usize {
        (node.wrapping_mul(0x9E37_79B1) >> (32 - self.bits)) as usize
    }

    /// Empties the table.
    fn clear(&mut self) {
        self.len = 0;
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            self.slots.fill(Slot::default());
            self.stamp = 1;
        }
    }

    /// The position stored for `node`; if there is none, stores `index` for it and returns
    /// `None`.
    #[inline]
    fn get_or_insert(&mut self, node: u32, index: u32) -> Option<u32> {
        if 2 * (self.len + 1) > self.slots.len() {
            self.grow();
        }
        let mask = self.slots.len() - 1;
        let mut i = self.home(node);
        loop {
            let s = &mut self.slots[i];
            if s.stamp != self.stamp {
                *s = Slot {
                    stamp: self.stamp,
                    node,
                    index,
                };
                self.len += 1;
                return None;
            }
            if s.node == node {
                return Some(s.index);
            }
            i = (i + 1) & mask;
        }
    }

    #[cold]
    fn grow(&mut self) {
        let old = std::mem::take(&mut self.slots);
        let stamp = self.stamp;
        self.bits = if self.bits == 0 {
            Self::INITIAL_BITS
        } else {
            self.bits + 1
        };
        self.slots = vec![Slot::default(); 1 << self.bits];
        self.stamp = 1;
        self.len = 0;
        for s in old.into_iter().filter(|s| s.stamp == stamp) {
            self.get_or_insert(s.node, s.index);
        }
    }
}

/// Accumulates the contributions of one block of pixels (a tile or a row range), owned by
/// one thread. Sums are kept in f64 and stored as f32.
///
/// Renderers usually add a pixel's contributions together; the builder keeps that pixel
/// open (its sums found through a small hash table) and closes it into flat columns when
/// another pixel comes. Going back to a closed pixel reopens it, which costs a copy of its
/// entries.
#[derive(Debug)]
pub struct BlockBuilder {
    mode: LogMode,
    policy: ValuePolicy,
    counts: ValueCounts,
    /// Closed pixels, in the order they were closed.
    runs: Vec<Run>,
    /// Closed pixel id → its run.
    closed: rustc_hash::FxHashMap<u32, u32>,
    /// Entries of dead runs still in the closed columns.
    garbage: usize,
    /// Closed columns. Aggregated: `nodes` and `sums`, one entry per node, in order of first
    /// contribution; samples mode: `list`, in the order added.
    nodes: Vec<u32>,
    sums: Vec<[f64; 3]>,
    list: Vec<Entry>,
    /// The open pixel and its sample count and entries (same layout as the closed columns).
    open: Option<u32>,
    open_samples: u32,
    /// The first pixel whose sample count overflowed `u32`.
    samples_overflow: Option<u32>,
    open_nodes: Vec<u32>,
    open_sums: Vec<[f64; 3]>,
    open_list: Vec<Entry>,
    /// Aggregated: node → position in `open_nodes`.
    table: SlotTable,
    /// The writer's buffers for this block's columns, kept with it for the next one.
    pub(crate) scratch: ColumnScratch,
}

/// A builder's pixels as columns in pixel order (see [`BlockBuilder::columns`]).
#[derive(Debug, Default)]
pub(crate) struct ColumnScratch {
    pub pixels: Vec<(u32, u32, u32)>,
    pub nodes: Vec<u32>,
    pub rgb: Vec<[f32; 3]>,
    pub samples: Vec<u32>,
}

impl BlockBuilder {
    /// An empty block for `mode` and `policy`. A block for a [`LogWriter`] must have the
    /// writer's mode and policy (its `submit` refuses another): make it with
    /// [`LogWriter::new_block`].
    ///
    /// [`LogWriter`]: crate::log::LogWriter
    /// [`LogWriter::new_block`]: crate::log::LogWriter::new_block
    pub fn new(mode: LogMode, policy: ValuePolicy) -> BlockBuilder {
        BlockBuilder {
            mode,
            policy,
            counts: ValueCounts::default(),
            runs: Vec::new(),
            closed: Default::default(),
            garbage: 0,
            nodes: Vec::new(),
            sums: Vec::new(),
            list: Vec::new(),
            open: None,
            open_samples: 0,
            samples_overflow: None,
            open_nodes: Vec::new(),
            open_sums: Vec::new(),
            open_list: Vec::new(),
            table: SlotTable::new(),
            scratch: ColumnScratch::default(),
        }
    }

    /// Adds one contribution: `rgb` reaching `pixel` along the path of trie node `node`, in
    /// sample `sample`. Non-finite and negative values are counted, and dropped if the
    /// policy says so.
    #[inline]
    pub fn add(&mut self, pixel: PixelId, node: NodeId, sample: u32, rgb: [f32; 3]) {
        self.counts.contributions += 1;
        // One test for the common case: the bits of a finite value with a clear sign bit
        // are below +infinity's, so the largest of the three is. The rest (-0.0 among
        // them, which is not negative) takes the exact tests.
        let largest = rgb[0].to_bits().max(rgb[1].to_bits()).max(rgb[2].to_bits());
        if largest >= f32::INFINITY.to_bits() && self.unusual(&rgb) {
            return;
        }
        if self.open != Some(pixel.0) {
            self.select(pixel.0);
        }
        match self.mode {
            LogMode::Aggregated => {
                let rgb = rgb.map(f64::from);
                let next = self.open_nodes.len() as u32;
                match self.table.get_or_insert(node.0, next) {
                    Some(i) => {
                        let s = &mut self.open_sums[i as usize];
                        for c in 0..3 {
                            s[c] += rgb[c];
                        }
                    }
                    None => {
                        self.open_nodes.push(node.0);
                        // 0 + x, as the first addition to a zeroed sum did (-0 becomes +0).
                        self.open_sums.push(rgb.map(|v| 0.0 + v));
                    }
                }
            }
            LogMode::Samples => self.open_list.push(Entry {
                node: node.0,
                sample,
                rgb,
            }),
        }
    }

    /// Counts a value that is not finite and non-negative; whether to drop it.
    #[cold]
    fn unusual(&mut self, rgb: &[f32; 3]) -> bool {
        if rgb.iter().any(|v| !v.is_finite()) {
            self.counts.nonfinite += 1;
        } else if rgb.iter().any(|&v| v < 0.0) {
            self.counts.negative += 1;
        } else {
            return false;
        }
        if self.policy == ValuePolicy::DropAndCount {
            self.counts.dropped += 1;
            return true;
        }
        false
    }

    /// Adds `n` to the pixel's sample count (call once per sample, or once per pixel with
    /// the total; a pixel with samples but no contribution is stored too).
    ///
    /// A count that would pass `u32::MAX` stays at `u32::MAX` and the block remembers the
    /// pixel: [`LogWriter::submit`](crate::log::LogWriter::submit) refuses the block, naming
    /// it (as it refuses a count above the log's declared sample range).
    pub fn add_samples(&mut self, pixel: PixelId, n: u32) {
        if self.open != Some(pixel.0) {
            self.select(pixel.0);
        }
        self.open_samples = match self.open_samples.checked_add(n) {
            Some(total) => total,
            None => {
                self.samples_overflow.get_or_insert(pixel.0);
                u32::MAX
            }
        };
    }

    /// The first pixel whose sample count passed `u32::MAX` in
    /// [`add_samples`](BlockBuilder::add_samples), if any (since the last
    /// [`clear`](BlockBuilder::clear)).
    pub fn samples_overflow(&self) -> Option<PixelId> {
        self.samples_overflow.map(PixelId)
    }

    /// Makes `pixel` the open one: closes the open pixel, reopens `pixel` if it was closed.
    #[cold]
    fn select(&mut self, pixel: u32) {
        self.close();
        self.open = Some(pixel);
        self.open_samples = 0;
        let Some(r) = self.closed.remove(&pixel) else {
            return;
        };
        let run = &mut self.runs[r as usize];
        run.dead = true;
        self.open_samples = run.samples;
        let range = run.start..run.start + run.len as usize;
        self.garbage += run.len as usize;
        match self.mode {
            LogMode::Aggregated => {
                self.open_nodes
                    .extend_from_slice(&self.nodes[range.clone()]);
                self.open_sums.extend_from_slice(&self.sums[range]);
                for (i, &node) in self.open_nodes.iter().enumerate() {
                    self.table.get_or_insert(node, i as u32);
                }
            }
            LogMode::Samples => self.open_list.extend_from_slice(&self.list[range]),
        }
    }

    /// Moves the open pixel (if any) into the closed columns.
    fn close(&mut self) {
        let Some(pixel) = self.open.take() else {
            return;
        };
        if self.garbage > 0 && self.garbage >= self.nodes.len().max(self.list.len()) / 2 {
            self.compact();
        }
        let (start, len) = match self.mode {
            LogMode::Aggregated => {
                let start = self.nodes.len();
                self.nodes.append(&mut self.open_nodes);
                self.sums.append(&mut self.open_sums);
                self.table.clear();
                (start, self.nodes.len() - start)
            }
            LogMode::Samples => {
                let start = self.list.len();
                self.list.append(&mut self.open_list);
                (start, self.list.len() - start)
            }
        };
        self.closed.insert(pixel, self.runs.len() as u32);
        self.runs.push(Run {
            pixel,
            samples: self.open_samples,
            start,
            len: u32::try_from(len).expect("fewer than 2^32 entries in one pixel"),
            dead: false,
        });
    }

    /// Drops the entries of dead runs (so reopening pixels over and over keeps memory bounded).
    fn compact(&mut self) {
        let mut at = 0;
        let mut k = 0;
        for i in 0..self.runs.len() {
            let run = self.runs[i];
            if run.dead {
                continue;
            }
            let range = run.start..run.start + run.len as usize;
            match self.mode {
                LogMode::Aggregated => {
                    self.nodes.copy_within(range.clone(), at);
                    self.sums.copy_within(range, at);
                }
                LogMode::Samples => self.list.copy_within(range, at),
            }
            self.runs[k] = Run { start: at, ..run };
            self.closed.insert(run.pixel, k as u32);
            at += run.len as usize;
            k += 1;
        }
        self.runs.truncate(k);
        // The other mode's columns are empty: truncating them does nothing.
        self.nodes.truncate(at);
        self.sums.truncate(at);
        self.list.truncate(at);
        self.garbage = 0;
    }

    pub fn is_empty(&self) -> bool {
        self.open.is_none() && self.runs.is_empty()
    }

    /// The value counts of the contributions added so far (aggregated sums that overflow
    /// f32 are counted when the block's columns are taken, by
    /// [`LogWriter::submit`](crate::log::LogWriter::submit) or
    /// [`into_pixels`](BlockBuilder::into_pixels)).
    pub fn counts(&self) -> ValueCounts {
        self.counts
    }

    /// The log mode the block was made for.
    pub fn mode(&self) -> LogMode {
        self.mode
    }

    /// The value policy the block was made for.
    pub fn policy(&self) -> ValuePolicy {
        self.policy
    }

    /// Empties the builder, keeping its memory for the next block.
    pub fn clear(&mut self) {
        self.open = None;
        self.open_samples = 0;
        self.samples_overflow = None;
        self.open_nodes.clear();
        self.open_sums.clear();
        self.open_list.clear();
        self.table.clear();
        self.runs.clear();
        self.closed.clear();
        self.garbage = 0;
        self.nodes.clear();
        self.sums.clear();
        self.list.clear();
        self.counts = ValueCounts::default();
    }

    /// The live runs in pixel order.
    fn sorted_runs(&mut self) -> Vec<Run> {
        self.close();
        let mut runs: Vec<Run> = self.runs.iter().filter(|r| !r.dead).copied().collect();
        if !runs.is_sorted_by_key(|r| r.pixel) {
            runs.sort_unstable_by_key(|r| r.pixel);
        }
        runs
    }

    /// The pixels as columns in pixel order, into `out` (cleared first), each pixel's entries
    /// in the order they were first added — not sorted by node: for the writer's spill,
    /// which sorts them once the final node ids are known. Sums are rounded to f32.
    pub(crate) fn columns(&mut self, out: &mut ColumnScratch) {
        let runs = self.sorted_runs();
        out.pixels.clear();
        out.nodes.clear();
        out.rgb.clear();
        out.samples.clear();
        for r in &runs {
            let range = r.start..r.start + r.len as usize;
            match self.mode {
                LogMode::Aggregated => {
                    let before = out.nodes.len();
                    for (&node, sum) in self.nodes[range.clone()].iter().zip(&self.sums[range]) {
                        if let Some(rgb) = round_sum(&mut self.counts, self.policy, sum) {
                            out.nodes.push(node);
                            out.rgb.push(rgb);
                        }
                    }
                    let len = (out.nodes.len() - before) as u32;
                    out.pixels.push((r.pixel, r.samples, len));
                }
                LogMode::Samples => {
                    out.pixels.push((r.pixel, r.samples, r.len));
                    for e in &self.list[range] {
                        out.nodes.push(e.node);
                        out.rgb.push(e.rgb);
                        out.samples.push(e.sample);
                    }
                }
            }
        }
    }

    /// The pixels in id order, entries sorted by (node, sample), sums rounded to f32.
    pub fn into_pixels(mut self) -> (Vec<PixelData>, ValueCounts) {
        let runs = self.sorted_runs();
        let out = runs
            .iter()
            .map(|r| {
                let range = r.start..r.start + r.len as usize;
                let entries = match self.mode {
                    LogMode::Aggregated => {
                        let (counts, policy) = (&mut self.counts, self.policy);
                        let mut e: Vec<Entry> = self.nodes[range.clone()]
                            .iter()
                            .zip(&self.sums[range])
                            .filter_map(|(&node, s)| {
                                Some(Entry {
                                    node,
                                    sample: 0,
                                    rgb: round_sum(counts, policy, s)?,
                                })
                            })
                            .collect();
                        // One entry per node: the order among equal keys cannot matter.
                        e.sort_unstable_by_key(|e| e.node);
                        e
                    }
                    LogMode::Samples => {
                        let mut e = self.list[range].to_vec();
                        // Stable: entries equal in (node, sample) keep the order added.
                        e.sort_by_key(|e| (e.node, e.sample));
                        e
                    }
                };
                PixelData {
                    pixel: r.pixel,
                    samples: r.samples,
                    entries,
                }
            })
            .collect();
        (out, self.counts)
    }
}

/// An aggregated sum rounded to the f32 it is stored as. A sum of finite values that
/// overflows f32 (rounds to ±infinity) counts as one non-finite contribution, and is dropped
/// (`None`, counted as dropped) under [`ValuePolicy::DropAndCount`]: the log's counts then
/// tell that finite light became infinite.
#[inline]
fn round_sum(counts: &mut ValueCounts, policy: ValuePolicy, sum: &[f64; 3]) -> Option<[f32; 3]> {
    let rgb = sum.map(|v| v as f32);
    if rgb.iter().any(|v| v.is_infinite()) && sum.iter().all(|v| v.is_finite()) {
        counts.nonfinite += 1;
        if policy == ValuePolicy::DropAndCount {
            counts.dropped += 1;
            return None;
        }
    }
    Some(rgb)
}

/// Sizes of one block, per segment, for `pathlog info`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct SegmentSizes {
    pub raw: [u64; SEGMENTS],
    pub stored: [u64; SEGMENTS],
}

fn shuffle(bytes: &[u8], elem: usize) -> Vec<u8> {
    if elem <= 1 {
        return bytes.to_vec();
    }
    let n = bytes.len() / elem;
    let mut out = vec![0u8; bytes.len()];
    for (i, chunk) in bytes.chunks_exact(elem).enumerate() {
        for (k, &b) in chunk.iter().enumerate() {
            out[k * n + i] = b;
        }
    }
    out
}

fn unshuffle(bytes: &[u8], elem: usize) -> Vec<u8> {
    if elem <= 1 {
        return bytes.to_vec();
    }
    let n = bytes.len() / elem;
    let mut out = vec![0u8; bytes.len()];
    for (i, chunk) in out.chunks_exact_mut(elem).enumerate() {
        for (k, b) in chunk.iter_mut().enumerate() {
            *b = bytes[k * n + i];
        }
    }
    out
}

/// Whether `v` must be escaped when stored as f16.
fn needs_escape(v: f32) -> bool {
    !v.is_finite() || !(0.0..=F16_MAX).contains(&v) || (v != 0.0 && v < F16_MIN_NORMAL)
}

/// A block's contents as columns, pixels in increasing id order: what [`encode_columns`]
/// encodes.
#[derive(Debug, Clone, Copy)]
pub struct Columns<'a> {
    /// Per pixel: (pixel id, sample count, entry count).
    pub pixels: &'a [(u32, u32, u32)],
    /// Every entry's node id, pixel after pixel.
    pub nodes: &'a [u32],
    pub rgb: &'a [[f32; 3]],
    /// Samples mode: every entry's sample index; empty in aggregated mode.
    pub samples: &'a [u32],
}

/// `values` as little-endian bytes: borrowed on little-endian machines.
fn le_bytes<T: bytemuck::Pod>(values: &[T], swap: impl Fn(&T) -> Vec<u8>) -> Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        Cow::Borrowed(bytemuck::cast_slice(values))
    } else {
        Cow::Owned(values.iter().flat_map(swap).collect())
    }
}

/// Encodes a block: the 64-byte header followed by the payload. `pixels` must be sorted by
/// pixel id with entries sorted by (node, sample); `n_nodes` decides the node id width.
pub fn encode_block(
    index: u32,
    pixels: &[PixelData],
    mode: LogMode,
    colour: ColourCodec,
    codec: BlockCodec,
    n_nodes: u32,
) -> (Vec<u8>, SegmentSizes) {
    let heads: Vec<(u32, u32, u32)> = pixels
        .iter()
        .map(|p| (p.pixel, p.samples, p.entries.len() as u32))
        .collect();
    let entries = pixels.iter().flat_map(|p| &p.entries);
    let nodes: Vec<u32> = entries.clone().map(|e| e.node).collect();
    let rgb: Vec<[f32; 3]> = entries.clone().map(|e| e.rgb).collect();
    let samples: Vec<u32> = if mode == LogMode::Samples {
        entries.map(|e| e.sample).collect()
    } else {
        Vec::new()
    };
    let cols = Columns {
        pixels: &heads,
        nodes: &nodes,
        rgb: &rgb,
        samples: &samples,
    };
    encode_columns(index, &cols, mode, colour, codec, n_nodes)
}

/// [`encode_block`] from columns. The order of a pixel's entries is stored as given
/// (readers of a log require them sorted by (node, sample)).
///
/// # Panics
/// If the columns' lengths disagree (entry counts, `samples` present exactly in samples
/// mode).
pub fn encode_columns(
    index: u32,
    cols: &Columns<'_>,
    mode: LogMode,
    colour: ColourCodec,
    codec: BlockCodec,
    n_nodes: u32,
) -> (Vec<u8>, SegmentSizes) {
    let n_entries = cols.nodes.len();
    assert_eq!(cols.rgb.len(), n_entries, "one colour per entry");
    assert_eq!(
        cols.samples.len(),
        if mode == LogMode::Samples {
            n_entries
        } else {
            0
        },
        "sample indices exactly in samples mode"
    );
    assert_eq!(
        cols.pixels.iter().map(|p| p.2 as usize).sum::<usize>(),
        n_entries,
        "the pixels' entry counts add up to the entries"
    );
    let node_width: usize = if n_nodes <= 1 << 16 { 2 } else { 4 };
    let first_pixel = cols.pixels.first().map_or(0, |p| p.0);
    let last_pixel = cols.pixels.last().map_or(0, |p| p.0);
    let mut pixel_col = Vec::with_capacity(cols.pixels.len() * 3);
    let mut prev = first_pixel;
    for &(pixel, samples, n) in cols.pixels {
        put_varint(&mut pixel_col, u64::from(pixel - prev));
        prev = pixel;
        put_varint(&mut pixel_col, u64::from(samples));
        put_varint(&mut pixel_col, u64::from(n));
    }
    let node_col: Cow<[u8]> = if node_width == 2 {
        Cow::Owned(
            cols.nodes
                .iter()
                .flat_map(|&n| (n as u16).to_le_bytes())
                .collect(),
        )
    } else {
        le_bytes(cols.nodes, |n| n.to_le_bytes().to_vec())
    };
    let mut escapes = Vec::new();
    let mut n_escapes = 0u32;
    let colour_col: Cow<[u8]> = match colour {
        ColourCodec::F32 => le_bytes(cols.rgb, |c| {
            c.iter().flat_map(|v| v.to_le_bytes()).collect()
        }),
        ColourCodec::F16 => {
            let mut out = Vec::with_capacity(n_entries * 6);
            for (k, rgb) in cols.rgb.iter().enumerate() {
                if rgb.iter().any(|&v| needs_escape(v)) {
                    out.extend_from_slice(&[0u8; 6]);
                    escapes.extend_from_slice(&(k as u32).to_le_bytes());
                    for c in rgb {
                        escapes.extend_from_slice(&c.to_le_bytes());
                    }
                    n_escapes += 1;
                } else {
                    for &c in rgb {
                        out.extend_from_slice(&f16::from_f32(c).to_le_bytes());
                    }
                }
            }
            Cow::Owned(out)
        }
    };
    let sample_col = le_bytes(cols.samples, |s| s.to_le_bytes().to_vec());
    let seg: [Cow<[u8]>; SEGMENTS] = [
        Cow::Owned(pixel_col),
        node_col,
        colour_col,
        sample_col,
        Cow::Owned(escapes),
    ];
    let elem = [
        1,
        node_width,
        if colour == ColourCodec::F32 { 4 } else { 2 },
        4,
        1,
    ];
    let mut sizes = SegmentSizes::default();
    let mut stored: Vec<Cow<[u8]>> = Vec::with_capacity(SEGMENTS);
    for i in 0..SEGMENTS {
        sizes.raw[i] = seg[i].len() as u64;
        let s: Cow<[u8]> = match codec {
            BlockCodec::Raw => Cow::Borrowed(&seg[i]),
            BlockCodec::Zstd(_) if seg[i].is_empty() => Cow::Borrowed(&seg[i]),
            BlockCodec::Zstd(level) => Cow::Owned(
                zstd::bulk::compress(&shuffle(&seg[i], elem[i]), level)
                    .expect("zstd compression of an in-memory buffer"),
            ),
        };
        sizes.stored[i] = s.len() as u64;
        stored.push(s);
    }
    // The block in one buffer: header (filled in last), directory, segments each padded to
    // the alignment (the payload starts aligned: the header is a multiple of it).
    let payload_len: usize = DIRECTORY_LEN
        + stored
            .iter()
            .map(|s| align_up(s.len() as u64) as usize)
            .sum::<usize>();
    let mut out = Vec::with_capacity(BLOCK_HEADER_LEN + payload_len);
    out.resize(BLOCK_HEADER_LEN, 0);
    for s in &stored {
        out.extend_from_slice(&(s.len() as u64).to_le_bytes());
    }
    out.resize(BLOCK_HEADER_LEN + DIRECTORY_LEN, 0);
    for s in &stored {
        out.extend_from_slice(s);
        let padded = BLOCK_HEADER_LEN + align_up((out.len() - BLOCK_HEADER_LEN) as u64) as usize;
        out.resize(padded, 0);
    }
    debug_assert_eq!(out.len(), BLOCK_HEADER_LEN + payload_len);
    let payload = &out[BLOCK_HEADER_LEN..];
    let header = BlockHeader {
        index,
        codec: codec.tag(),
        colour: match colour {
            ColourCodec::F32 => 0,
            ColourCodec::F16 => 1,
        },
        mode: match mode {
            LogMode::Aggregated => 0,
            LogMode::Samples => 1,
        },
        node_width: node_width as u8,
        n_pixels: cols.pixels.len() as u32,
        n_entries: n_entries as u64,
        first_pixel,
        last_pixel,
        stored_len: payload.len() as u64,
        raw_len: sizes.raw.iter().sum(),
        n_escapes,
        pixel_col_len: seg[0].len() as u32,
        payload_crc: crc32(payload),
    };
    out[..BLOCK_HEADER_LEN].copy_from_slice(&header.to_bytes());
    (out, sizes)
}

/// A pixel of a decoded block: its id, sample count and entry range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelSpan {
    pub pixel: PixelId,
    pub samples: u32,
    /// First entry index in the block.
    pub start: u32,
    pub len: u32,
}

/// The node id column.
#[derive(Debug, Clone)]
pub enum NodeColumn<'a> {
    U16(Cow<'a, [u16]>),
    U32(Cow<'a, [u32]>),
}

/// The colour column.
#[derive(Debug, Clone)]
pub enum ColourColumn<'a> {
    F32(Cow<'a, [[f32; 3]]>),
    /// Half floats; entries listed in `escapes` (sorted by index) hold exact f32 values.
    F16 {
        values: Cow<'a, [[f16; 3]]>,
        escapes: Vec<(u32, [f32; 3])>,
    },
}

/// A decoded, validated block. Raw blocks borrow their columns from the file's bytes.
#[derive(Debug, Clone)]
pub struct BlockView<'a> {
    pub header: BlockHeader,
    pub pixels: Vec<PixelSpan>,
    pub nodes: NodeColumn<'a>,
    pub colours: ColourColumn<'a>,
    /// Samples mode only.
    pub samples: Option<Cow<'a, [u32]>>,
    pub sizes: SegmentSizes,
}

thread_local! {
    /// One zstd decompression context per thread: creating one costs ~20 µs, more than
    /// decoding a small segment.
    static DECOMPRESSOR: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> =
        const { std::cell::RefCell::new(None) };
}

/// Decompresses one zstd frame of at most `capacity` bytes with this thread's context.
fn zstd_decompress(src: &[u8], capacity: usize) -> std::io::Result<Vec<u8>> {
    DECOMPRESSOR.with(|cell| {
        let mut slot = cell.borrow_mut();
        if slot.is_none() {
            *slot = Some(zstd::bulk::Decompressor::new()?);
        }
        match slot.as_mut() {
            Some(d) => d.decompress(src, capacity),
            None => zstd::bulk::decompress(src, capacity),
        }
    })
}

/// [`get_varint`] with the one-byte case (most pixel-column values) inline.
#[inline(always)]
fn varint(b: &[u8], pos: &mut usize) -> Option<u64> {
    match b.get(*pos) {
        Some(&x) if x < 0x80 => {
            *pos += 1;
            Some(u64::from(x))
        }
        _ => get_varint(b, pos),
    }
}

fn pod_column<'a, T: bytemuck::Pod>(bytes: Cow<'a, [u8]>) -> Cow<'a, [T]> {
    match bytes {
        Cow::Borrowed(b) => match bytemuck::try_cast_slice(b) {
            Ok(s) => Cow::Borrowed(s),
            Err(_) => Cow::Owned(bytemuck::pod_collect_to_vec(b)),
        },
        Cow::Owned(v) => Cow::Owned(bytemuck::pod_collect_to_vec(&v)),
    }
}

impl<'a> BlockView<'a> {
    /// Number of entries.
    pub fn len(&self) -> usize {
        self.header.n_entries as usize
    }

    pub fn is_empty(&self) -> bool {
        self.header.n_entries == 0
    }

    /// The node id of entry `i`.
    pub fn node(&self, i: usize) -> u32 {
        match &self.nodes {
            NodeColumn::U16(v) => u32::from(v[i]),
            NodeColumn::U32(v) => v[i],
        }
    }

    /// The colour of entry `i`, exact for f32 and escaped values.
    pub fn rgb(&self, i: usize) -> [f32; 3] {
        match &self.colours {
            ColourColumn::F32(v) => v[i],
            ColourColumn::F16 { values, escapes } => {
                match escapes.binary_search_by_key(&(i as u32), |e| e.0) {
                    Ok(k) => escapes[k].1,
                    Err(_) => values[i].map(f16::to_f32),
                }
            }
        }
    }

    /// Every entry's colour as exact f32 (escapes applied): borrowed for f32 blocks, one
    /// conversion pass for f16 ones. Faster than [`BlockView::rgb`] per entry.
    pub fn colours_f32(&self) -> Cow<'_, [[f32; 3]]> {
        match &self.colours {
            ColourColumn::F32(v) => Cow::Borrowed(v.as_ref()),
            ColourColumn::F16 { values, escapes } => {
                let mut out: Vec<[f32; 3]> = values.iter().map(|c| c.map(f16::to_f32)).collect();
                for &(i, rgb) in escapes {
                    out[i as usize] = rgb;
                }
                Cow::Owned(out)
            }
        }
    }

    /// The sample index of entry `i` (0 in aggregated mode).
    pub fn sample(&self, i: usize) -> u32 {
        self.samples.as_ref().map_or(0, |s| s[i])
    }

    /// Decodes the block whose header starts at `bytes[0]` (at file offset `offset`).
    /// `pixels` and `n_nodes` bound pixel and node ids. Never panics on corrupt input.
    pub fn decode(
        bytes: &'a [u8],
        offset: u64,
        pixels: u32,
        n_nodes: u32,
    ) -> Result<BlockView<'a>, LogError> {
        let header = BlockHeader::from_bytes(bytes, offset)?;
        let blk = header.index;
        let err = |kind: LogErrorKind| LogError::new(kind, offset).in_block(blk);
        let inconsistent = |m: String| err(LogErrorKind::Inconsistent(m));
        let available = bytes.len() as u64 - BLOCK_HEADER_LEN as u64;
        if header.stored_len > available {
            return Err(err(LogErrorKind::Truncated {
                needed: header.stored_len,
                available,
            }));
        }
        let payload = &bytes[BLOCK_HEADER_LEN..BLOCK_HEADER_LEN + header.stored_len as usize];
        let computed = crc32(payload);
        if computed != header.payload_crc {
            return Err(err(LogErrorKind::BadCrc {
                stored: header.payload_crc,
                computed,
            }));
        }
        if payload.len() < DIRECTORY_LEN {
            return Err(inconsistent("payload shorter than its directory".into()));
        }
        let n = header.n_entries;
        let f16 = header.colour == 1;
        let samples_mode = header.mode == 1;
        let raw_len: [u64; SEGMENTS] = [
            u64::from(header.pixel_col_len),
            n.saturating_mul(u64::from(header.node_width)),
            n.saturating_mul(if f16 { 6 } else { 12 }),
            if samples_mode { n.saturating_mul(4) } else { 0 },
            if f16 {
                u64::from(header.n_escapes) * 16
            } else {
                0
            },
        ];
        if !f16 && header.n_escapes != 0 {
            return Err(inconsistent("escapes in an f32 block".into()));
        }
        let elem = [
            1,
            usize::from(header.node_width),
            if f16 { 2 } else { 4 },
            4,
            1,
        ];
        let mut segs: Vec<Cow<'a, [u8]>> = Vec::with_capacity(SEGMENTS);
        let mut sizes = SegmentSizes::default();
        let mut at = DIRECTORY_LEN as u64;
        for i in 0..SEGMENTS {
            let len = u64_at(payload, i * 8);
            let end = at.checked_add(len).filter(|&e| e <= payload.len() as u64);
            let Some(end) = end else {
                return Err(inconsistent(format!("segment {i} runs past the payload")));
            };
            let stored = &payload[at as usize..end as usize];
            sizes.raw[i] = raw_len[i];
            sizes.stored[i] = len;
            let seg: Cow<'a, [u8]> = if header.codec == 0 || raw_len[i] == 0 {
                if len != raw_len[i] {
                    return Err(inconsistent(format!(
                        "segment {i} has {len} bytes, its counts need {}",
                        raw_len[i]
                    )));
                }
                Cow::Borrowed(stored)
            } else {
                if raw_len[i] > len.max(1).saturating_mul(MAX_ZSTD_RATIO) {
                    return Err(inconsistent(format!(
                        "segment {i} claims {} decoded bytes from {len} stored",
                        raw_len[i]
                    )));
                }
                let out = zstd_decompress(stored, raw_len[i] as usize)
                    .map_err(|e| err(LogErrorKind::Decompress(e.to_string())))?;
                if out.len() as u64 != raw_len[i] {
                    return Err(inconsistent(format!(
                        "segment {i} decodes to {} bytes, its counts need {}",
                        out.len(),
                        raw_len[i]
                    )));
                }
                Cow::Owned(unshuffle(&out, elem[i]))
            };
            segs.push(seg);
            at = align_up(end);
        }
        let mut segs = segs.into_iter();
        let pix_bytes = segs.next().expect("5 segments");
        let node_bytes = segs.next().expect("5 segments");
        let colour_bytes = segs.next().expect("5 segments");
        let sample_bytes = segs.next().expect("5 segments");
        let escape_bytes = segs.next().expect("5 segments");

        // Pixels.
        let mut spans = Vec::with_capacity((header.n_pixels as usize).min(pix_bytes.len()));
        let mut pos = 0usize;
        let mut prev: u64 = u64::from(header.first_pixel);
        let mut start: u64 = 0;
        for k in 0..header.n_pixels {
            let bad = || inconsistent(format!("pixel column cut off or malformed at pixel {k}"));
            let delta = varint(&pix_bytes, &mut pos).ok_or_else(bad)?;
            let samples = varint(&pix_bytes, &mut pos).ok_or_else(bad)?;
            let len = varint(&pix_bytes, &mut pos).ok_or_else(bad)?;
            let pixel = prev.saturating_add(delta);
            if (k > 0 && delta == 0)
                || pixel >= u64::from(pixels)
                || pixel > u64::from(header.last_pixel)
            {
                return Err(err(LogErrorKind::PixelOutOfRange {
                    pixel: pixel.min(u64::from(u32::MAX)) as u32,
                    pixels,
                }));
            }
            if samples > u64::from(u32::MAX) || len > n - start {
                return Err(inconsistent(format!(
                    "pixel {pixel}: counts exceed the block's"
                )));
            }
            spans.push(PixelSpan {
                pixel: PixelId(pixel as u32),
                samples: samples as u32,
                start: start as u32,
                len: len as u32,
            });
            start += len;
            prev = pixel;
        }
        if pos != pix_bytes.len() || start != n {
            return Err(inconsistent(format!(
                "pixel column: {} of {} bytes used, {start} of {n} entries accounted for",
                pos,
                pix_bytes.len()
            )));
        }
        if spans.last().is_some_and(|s| s.pixel.0 != header.last_pixel)
            || spans
                .first()
                .is_some_and(|s| s.pixel.0 != header.first_pixel)
        {
            return Err(inconsistent("pixel range differs from the header's".into()));
        }

        // Nodes: every id inside the trie.
        let nodes = if header.node_width == 2 {
            NodeColumn::U16(pod_column::<u16>(node_bytes))
        } else {
            NodeColumn::U32(pod_column::<u32>(node_bytes))
        };
        let max = match &nodes {
            NodeColumn::U16(v) => v.iter().copied().max().map(u32::from),
            NodeColumn::U32(v) => v.iter().copied().max(),
        };
        if let Some(m) = max.filter(|&m| m >= n_nodes) {
            return Err(err(LogErrorKind::NodeOutOfRange {
                node: m,
                nodes: n_nodes,
            }));
        }

        // Colours and escapes.
        let colours = if f16 {
            let mut escapes = Vec::with_capacity(header.n_escapes as usize);
            for chunk in escape_bytes.chunks_exact(16) {
                let idx = u32::from_le_bytes(chunk[0..4].try_into().expect("4"));
                let rgb = [0, 1, 2].map(|c| {
                    f32::from_le_bytes(chunk[4 + 4 * c..8 + 4 * c].try_into().expect("4"))
                });
                if u64::from(idx) >= n || escapes.last().is_some_and(|&(p, _)| p >= idx) {
                    return Err(inconsistent(format!(
                        "escape index {idx} out of order or range"
                    )));
                }
                escapes.push((idx, rgb));
            }
            ColourColumn::F16 {
                values: pod_column::<[f16; 3]>(colour_bytes),
                escapes,
            }
        } else {
            ColourColumn::F32(pod_column::<[f32; 3]>(colour_bytes))
        };
        let samples = samples_mode.then(|| pod_column::<u32>(sample_bytes));
        Ok(BlockView {
            header,
            pixels: spans,
            nodes,
            colours,
            samples,
            sizes,
        })
    }

    /// Checks what decoding does not (it costs a pass): entries of each pixel sorted by
    /// (node, sample) — strictly increasing node ids in aggregated mode.
    pub fn check_sorted(&self) -> Result<(), String> {
        for p in &self.pixels {
            let (s, e) = (p.start as usize, (p.start + p.len) as usize);
            for i in s + 1..e {
                let a = (self.node(i - 1), self.sample(i - 1));
                let b = (self.node(i), self.sample(i));
                // Aggregated: one entry per node. Samples: a node may repeat within one
                // sample (e.g. light sampling and a BSDF hit on the same light).
                let out_of_order = if self.samples.is_some() {
                    a > b
                } else {
                    a >= b
                };
                if out_of_order {
                    return Err(format!(
                        "pixel {}: entries not sorted by node id at entry {i}",
                        p.pixel.0
                    ));
                }
            }
        }
        Ok(())
    }

    /// The block's contents as owned pixel data (for rewriting and tests).
    pub fn to_pixels(&self) -> Vec<PixelData> {
        self.pixels
            .iter()
            .map(|p| PixelData {
                pixel: p.pixel.0,
                samples: p.samples,
                entries: (p.start as usize..(p.start + p.len) as usize)
                    .map(|i| Entry {
                        node: self.node(i),
                        sample: self.sample(i),
                        rgb: self.rgb(i),
                    })
                    .collect(),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_pixels() -> Vec<PixelData> {
        vec![
            PixelData {
                pixel: 3,
                samples: 4,
                entries: vec![
                    Entry {
                        node: 1,
                        sample: 0,
                        rgb: [0.5, 1e-9, 7.0],
                    },
                    Entry {
                        node: 9,
                        sample: 0,
                        rgb: [f32::NAN, 1.0, -2.0],
                    },
                ],
            },
            PixelData {
                pixel: 4,
                samples: 4,
                entries: vec![],
            },
            PixelData {
                pixel: 300,
                samples: 1,
                entries: vec![Entry {
                    node: 70_000,
                    sample: 0,
                    rgb: [1e8, 0.0, 3.25],
                }],
            },
        ]
    }

    fn same(a: &[PixelData], b: &[PixelData]) -> bool {
        pixels_bit_eq(a, b)
    }

    #[test]
    fn every_codec_round_trips_bit_exactly() {
        let px = sample_pixels();
        for colour in [ColourCodec::F32, ColourCodec::F16] {
            for codec in [BlockCodec::Raw, BlockCodec::Zstd(3)] {
                for n_nodes in [70_001u32, 1 << 20] {
                    let (bytes, sizes) =
                        encode_block(7, &px, LogMode::Aggregated, colour, codec, n_nodes);
                    let v = BlockView::decode(&bytes, 0, 1000, n_nodes).unwrap();
                    assert_eq!(v.header.index, 7);
                    assert_eq!(v.sizes, sizes);
                    let back = v.to_pixels();
                    if colour == ColourCodec::F32 {
                        assert!(same(&back, &px), "{colour:?} {codec:?}");
                    } else {
                        // Escaped values are exact; the rest within f16 precision.
                        assert_eq!(back[0].entries[0].rgb[1].to_bits(), 1e-9f32.to_bits());
                        assert!(back[0].entries[1].rgb[0].is_nan());
                        assert_eq!(back[0].entries[1].rgb[2], -2.0);
                        assert_eq!(back[2].entries[0].rgb[0], 1e8);
                        assert_eq!(back[0].entries[0].rgb[0], 0.5);
                        assert_eq!(back[2].entries[0].rgb[2], 3.25);
                    }
                    v.check_sorted().unwrap();
                    let bulk = v.colours_f32();
                    for (i, c) in bulk.iter().enumerate() {
                        let one = v.rgb(i);
                        assert!(c.iter().zip(one).all(|(a, b)| a.to_bits() == b.to_bits()));
                    }
                }
            }
        }
    }

    #[test]
    fn narrow_node_ids_and_samples_mode() {
        let px = vec![PixelData {
            pixel: 0,
            samples: 2,
            entries: vec![
                Entry {
                    node: 5,
                    sample: 0,
                    rgb: [1.0; 3],
                },
                Entry {
                    node: 5,
                    sample: 1,
                    rgb: [2.0; 3],
                },
            ],
        }];
        let (bytes, _) = encode_block(
            0,
            &px,
            LogMode::Samples,
            ColourCodec::F32,
            BlockCodec::Raw,
            10,
        );
        let v = BlockView::decode(&bytes, 0, 1, 10).unwrap();
        assert!(matches!(v.nodes, NodeColumn::U16(_)));
        assert_eq!(v.sample(1), 1);
        assert!(same(&v.to_pixels(), &px));
        // A node id beyond the trie is an error.
        let err = BlockView::decode(&bytes, 0, 1, 5).unwrap_err();
        assert!(matches!(
            err.kind,
            LogErrorKind::NodeOutOfRange { node: 5, nodes: 5 }
        ));
        assert_eq!(err.block, Some(0));
    }

    #[test]
    fn builder_aggregates_in_f64_and_applies_the_policy() {
        let mut b = BlockBuilder::new(LogMode::Aggregated, ValuePolicy::DropAndCount);
        for _ in 0..1000 {
            b.add(PixelId(2), NodeId(4), 0, [0.1, 1e8, 1e-8]);
        }
        b.add(PixelId(2), NodeId(4), 0, [f32::NAN, 0.0, 0.0]);
        b.add(PixelId(2), NodeId(4), 0, [-1.0, 0.0, 0.0]);
        b.add_samples(PixelId(2), 1000);
        let (px, counts) = b.into_pixels();
        assert_eq!(
            counts,
            ValueCounts {
                contributions: 1002,
                nonfinite: 1,
                negative: 1,
                dropped: 2
            }
        );
        let rgb = px[0].entries[0].rgb;
        assert_eq!(rgb[0], (1000.0 * f64::from(0.1f32)) as f32);
        assert_eq!(rgb[1], 1e11);
        assert_eq!(px[0].samples, 1000);
    }

    #[test]
    fn value_checks_count_exactly_what_is_unusual() {
        let mut b = BlockBuilder::new(LogMode::Aggregated, ValuePolicy::DropAndCount);
        // Kept, uncounted: exponents whose bits OR to all ones, -0.0, the largest finite.
        for rgb in [[1.5, 3.0, 0.0], [-0.0, 0.0, 2.0], [f32::MAX, 1e-38, 0.0]] {
            b.add(PixelId(0), NodeId(1), 0, rgb);
        }
        for rgb in [[f32::INFINITY, 0.0, 0.0], [0.0, f32::NEG_INFINITY, 0.0]] {
            b.add(PixelId(0), NodeId(1), 0, rgb);
        }
        b.add(PixelId(0), NodeId(1), 0, [0.0, 0.0, -1e-30]);
        let (px, counts) = b.into_pixels();
        assert_eq!(
            counts,
            ValueCounts {
                contributions: 6,
                nonfinite: 2,
                negative: 1,
                dropped: 3
            }
        );
        let rgb = px[0].entries[0].rgb;
        assert_eq!(
            rgb[0].to_bits(),
            ((f64::from(f32::MAX) + 1.5) as f32).to_bits()
        );
        // -0.0 first added to a sum is +0 (0 + x), as before.
        let mut b = BlockBuilder::new(LogMode::Aggregated, ValuePolicy::Keep);
        b.add(PixelId(0), NodeId(1), 0, [-0.0, f32::NAN, -2.0]);
        let (px, counts) = b.into_pixels();
        assert_eq!(px[0].entries[0].rgb[0].to_bits(), 0);
        assert!(px[0].entries[0].rgb[1].is_nan());
        assert_eq!(
            (counts.nonfinite, counts.negative, counts.dropped),
            (1, 0, 0)
        );
    }

    /// A pixel id and its contributions (node, sample, rgb), in the pixel's own order.
    type Stream = (u32, Vec<(u32, u32, [f32; 3])>);

    /// Contributions of a few pixels.
    fn pixel_streams() -> Vec<Stream> {
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        (0..7u32)
            .map(|p| {
                let n = (next() % 300) as usize;
                let stream = (0..n)
                    .map(|i| {
                        let node = (next() % 40) as u32 * 1000;
                        let v = (next() % 1_000_000) as f32 * 1e-3;
                        (node, i as u32 / 4, [v, v * 1e-7, v * 3e5])
                    })
                    .collect();
                (p * 13 + 5, stream)
            })
            .collect()
    }

    /// The builder's result, sums done naively (f64, in each pixel's order).
    fn naive(streams: &[Stream], mode: LogMode) -> Vec<PixelData> {
        let mut out: Vec<PixelData> = streams
            .iter()
            .map(|(pixel, stream)| {
                let mut entries: Vec<Entry> = match mode {
                    LogMode::Aggregated => {
                        let mut sums: Vec<(u32, [f64; 3])> = Vec::new();
                        for &(node, _, rgb) in stream {
                            match sums.iter_mut().find(|s| s.0 == node) {
                                Some(s) => (0..3).for_each(|c| s.1[c] += f64::from(rgb[c])),
                                None => sums.push((node, rgb.map(|v| 0.0 + f64::from(v)))),
                            }
                        }
                        sums.into_iter()
                            .map(|(node, s)| Entry {
                                node,
                                sample: 0,
                                rgb: s.map(|v| v as f32),
                            })
                            .collect()
                    }
                    LogMode::Samples => stream
                        .iter()
                        .map(|&(node, sample, rgb)| Entry { node, sample, rgb })
                        .collect(),
                };
                entries.sort_by_key(|e| (e.node, e.sample));
                PixelData {
                    pixel: *pixel,
                    samples: stream.len() as u32,
                    entries,
                }
            })
            .collect();
        out.sort_by_key(|p| p.pixel);
        out
    }

    #[test]
    fn any_interleaving_of_pixels_gives_the_same_block() {
        let streams = pixel_streams();
        for mode in [LogMode::Aggregated, LogMode::Samples] {
            let want = naive(&streams, mode);
            // Pixel after pixel; round robin one contribution at a time (every add
            // reopens a pixel, and compaction runs over and over); reverse round robin.
            for style in 0..3 {
                let mut b = BlockBuilder::new(mode, ValuePolicy::Keep);
                let mut order: Vec<(usize, usize)> = Vec::new();
                let longest = streams.iter().map(|s| s.1.len()).max().unwrap();
                match style {
                    0 => {
                        for (k, s) in streams.iter().enumerate() {
                            order.extend((0..s.1.len()).map(|i| (k, i)));
                        }
                    }
                    _ => {
                        for i in 0..longest {
                            for k in 0..streams.len() {
                                let k = if style == 2 { streams.len() - 1 - k } else { k };
                                if i < streams[k].1.len() {
                                    order.push((k, i));
                                }
                            }
                        }
                    }
                }
                for (k, i) in order {
                    let (pixel, stream) = &streams[k];
                    let (node, sample, rgb) = stream[i];
                    b.add(PixelId(*pixel), NodeId(node), sample, rgb);
                    b.add_samples(PixelId(*pixel), 1);
                }
                // The spill's columns hold the same entries, in the order first added.
                let mut cols = ColumnScratch::default();
                b.columns(&mut cols);
                let heads: Vec<(u32, u32, u32)> = want
                    .iter()
                    .map(|p| (p.pixel, p.samples, p.entries.len() as u32))
                    .collect();
                assert_eq!(cols.pixels, heads, "{mode:?} style {style}");
                let (got, _) = b.into_pixels();
                assert!(same(&got, &want), "{mode:?} style {style}");
                let mut at = 0;
                for p in &got {
                    let mut spilled: Vec<Entry> = (at..at + p.entries.len())
                        .map(|i| Entry {
                            node: cols.nodes[i],
                            sample: cols.samples.get(i).copied().unwrap_or(0),
                            rgb: cols.rgb[i],
                        })
                        .collect();
                    at += p.entries.len();
                    spilled.sort_by_key(|e| (e.node, e.sample));
                    assert!(same(
                        &[PixelData {
                            entries: spilled,
                            ..p.clone()
                        }],
                        std::slice::from_ref(p)
                    ));
                }
            }
        }
    }

    #[test]
    fn columns_keep_the_order_given() {
        let pixels = [(4u32, 2u32, 3u32), (9, 1, 1)];
        let nodes = [7u32, 2, 5, 1];
        let rgb = [
            [1.0f32, 2.0, 3.0],
            [4.0, 5.0, 6.0],
            [7.0, 8.0, 9.0],
            [0.5; 3],
        ];
        let cols = Columns {
            pixels: &pixels,
            nodes: &nodes,
            rgb: &rgb,
            samples: &[],
        };
        for codec in [BlockCodec::Raw, BlockCodec::Zstd(1)] {
            let (bytes, _) =
                encode_columns(3, &cols, LogMode::Aggregated, ColourCodec::F32, codec, 8);
            let v = BlockView::decode(&bytes, 0, 10, 8).unwrap();
            assert_eq!((0..4).map(|i| v.node(i)).collect::<Vec<_>>(), nodes);
            assert_eq!(v.colours_f32().as_ref(), &rgb);
            assert_eq!(v.pixels[1].pixel, PixelId(9));
            assert!(
                v.check_sorted().is_err(),
                "unsorted entries are stored as given"
            );
        }
    }

    #[test]
    fn corrupt_blocks_are_errors_not_panics() {
        let (bytes, _) = encode_block(
            1,
            &sample_pixels(),
            LogMode::Aggregated,
            ColourCodec::F16,
            BlockCodec::Zstd(1),
            100_000,
        );
        for i in 0..bytes.len() {
            for bit in [0x01u8, 0x80] {
                let mut b = bytes.clone();
                b[i] ^= bit;
                assert!(
                    BlockView::decode(&b, 0, 1000, 100_000).is_err(),
                    "flip at {i}"
                );
            }
        }
        for cut in 0..bytes.len() {
            assert!(BlockView::decode(&bytes[..cut], 0, 1000, 100_000).is_err());
        }
    }
}
