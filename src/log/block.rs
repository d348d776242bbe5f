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

/// Counts of what a builder was given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ValueCounts {
    pub contributions: u64,
    pub nonfinite: u64,
    pub negative: u64,
    pub dropped: u64,
}

impl ValueCounts {
    pub fn add(&mut self, o: &ValueCounts) {
        self.contributions += o.contributions;
        self.nonfinite += o.nonfinite;
        self.negative += o.negative;
        self.dropped += o.dropped;
    }
}

#[derive(Debug, Default)]
struct PixelAcc {
    samples: u32,
    /// Aggregated: (node, f64 sums in the order contributions arrive), one per node, in order
    /// of first contribution; [`BlockBuilder::slots`] finds a node's entry.
    sums: Vec<(u32, [f64; 3])>,
    /// Samples mode: every contribution.
    list: Vec<Entry>,
}

/// Accumulates the contributions of one block of pixels (a tile or a row range), owned by
/// one thread. Sums are kept in f64 and stored as f32.
#[derive(Debug)]
pub struct BlockBuilder {
    mode: LogMode,
    policy: ValuePolicy,
    /// The pixels in the order they were first seen, found through `index`; `last` is the
    /// most recent one (renderers add a pixel's contributions together).
    pixels: Vec<(u32, PixelAcc)>,
    index: rustc_hash::FxHashMap<u32, usize>,
    last: usize,
    /// Aggregated: node → position in the `last` pixel's `sums`. One map reused for every
    /// pixel (rebuilt when the pixel changes), so adding allocates nothing once warm.
    slots: rustc_hash::FxHashMap<u32, u32>,
    counts: ValueCounts,
}

impl BlockBuilder {
    pub fn new(mode: LogMode, policy: ValuePolicy) -> BlockBuilder {
        BlockBuilder {
            mode,
            policy,
            pixels: Vec::new(),
            index: Default::default(),
            last: usize::MAX,
            slots: Default::default(),
            counts: ValueCounts::default(),
        }
    }

    /// Adds one contribution: `rgb` reaching `pixel` along the path of trie node `node`, in
    /// sample `sample`. Non-finite and negative values are counted, and dropped if the
    /// policy says so.
    pub fn add(&mut self, pixel: PixelId, node: NodeId, sample: u32, rgb: [f32; 3]) {
        self.counts.contributions += 1;
        if rgb.iter().any(|v| !v.is_finite()) {
            self.counts.nonfinite += 1;
            if self.policy == ValuePolicy::DropAndCount {
                self.counts.dropped += 1;
                return;
            }
        } else if rgb.iter().any(|&v| v < 0.0) {
            self.counts.negative += 1;
            if self.policy == ValuePolicy::DropAndCount {
                self.counts.dropped += 1;
                return;
            }
        }
        self.select(pixel.0);
        let acc = &mut self.pixels[self.last].1;
        match self.mode {
            LogMode::Aggregated => {
                let rgb = rgb.map(f64::from);
                match self.slots.entry(node.0) {
                    std::collections::hash_map::Entry::Occupied(slot) => {
                        let s = &mut acc.sums[*slot.get() as usize].1;
                        for c in 0..3 {
                            s[c] += rgb[c];
                        }
                    }
                    std::collections::hash_map::Entry::Vacant(slot) => {
                        slot.insert(acc.sums.len() as u32);
                        // 0 + x, as the first addition to a zeroed sum did (-0 becomes +0).
                        acc.sums.push((node.0, rgb.map(|v| 0.0 + v)));
                    }
                }
            }
            LogMode::Samples => acc.list.push(Entry {
                node: node.0,
                sample,
                rgb,
            }),
        }
    }

    /// Adds `n` to the pixel's sample count (call once per sample, or once per pixel with
    /// the total; a pixel with samples but no contribution is stored too).
    pub fn add_samples(&mut self, pixel: PixelId, n: u32) {
        self.select(pixel.0);
        self.pixels[self.last].1.samples += n;
    }

    /// Makes `pixel` the `last` one (creating it if new) and `slots` its node index.
    fn select(&mut self, pixel: u32) {
        if self.pixels.get(self.last).is_some_and(|p| p.0 == pixel) {
            return;
        }
        self.last = *self.index.entry(pixel).or_insert_with(|| {
            self.pixels.push((pixel, PixelAcc::default()));
            self.pixels.len() - 1
        });
        self.slots.clear();
        let sums = &self.pixels[self.last].1.sums;
        self.slots.extend(
            sums.iter()
                .enumerate()
                .map(|(i, &(node, _))| (node, i as u32)),
        );
    }

    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    pub fn counts(&self) -> ValueCounts {
        self.counts
    }

    pub fn mode(&self) -> LogMode {
        self.mode
    }

    /// The pixels in id order, entries sorted by (node, sample), sums rounded to f32.
    pub fn into_pixels(mut self) -> (Vec<PixelData>, ValueCounts) {
        self.pixels.sort_unstable_by_key(|p| p.0);
        let mut out = Vec::with_capacity(self.pixels.len());
        for (pixel, acc) in self.pixels {
            let entries: Vec<Entry> = match self.mode {
                LogMode::Aggregated => {
                    // One entry per node: the order among equal keys cannot matter.
                    let mut sums = acc.sums;
                    sums.sort_unstable_by_key(|&(node, _)| node);
                    sums.into_iter()
                        .map(|(node, s)| Entry {
                            node,
                            sample: 0,
                            rgb: [s[0] as f32, s[1] as f32, s[2] as f32],
                        })
                        .collect()
                }
                LogMode::Samples => {
                    let mut list = acc.list;
                    list.sort_by_key(|e| (e.node, e.sample));
                    list
                }
            };
            out.push(PixelData {
                pixel,
                samples: acc.samples,
                entries,
            });
        }
        (out, self.counts)
    }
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
    let node_width: usize = if n_nodes <= 1 << 16 { 2 } else { 4 };
    let first_pixel = pixels.first().map_or(0, |p| p.pixel);
    let last_pixel = pixels.last().map_or(0, |p| p.pixel);
    let n_entries: usize = pixels.iter().map(|p| p.entries.len()).sum();
    let mut seg: [Vec<u8>; SEGMENTS] = Default::default();
    let mut prev = first_pixel;
    for p in pixels {
        put_varint(&mut seg[0], u64::from(p.pixel - prev));
        prev = p.pixel;
        put_varint(&mut seg[0], u64::from(p.samples));
        put_varint(&mut seg[0], p.entries.len() as u64);
    }
    seg[1].reserve(n_entries * node_width);
    seg[2].reserve(n_entries * if colour == ColourCodec::F32 { 12 } else { 6 });
    if mode == LogMode::Samples {
        seg[3].reserve(n_entries * 4);
    }
    let mut n_escapes = 0u32;
    let mut k = 0u32;
    for p in pixels {
        for e in &p.entries {
            if node_width == 2 {
                seg[1].extend_from_slice(&(e.node as u16).to_le_bytes());
            } else {
                seg[1].extend_from_slice(&e.node.to_le_bytes());
            }
            match colour {
                ColourCodec::F32 => {
                    for c in e.rgb {
                        seg[2].extend_from_slice(&c.to_le_bytes());
                    }
                }
                ColourCodec::F16 => {
                    if e.rgb.iter().any(|&v| needs_escape(v)) {
                        seg[2].extend_from_slice(&[0u8; 6]);
                        seg[4].extend_from_slice(&k.to_le_bytes());
                        for c in e.rgb {
                            seg[4].extend_from_slice(&c.to_le_bytes());
                        }
                        n_escapes += 1;
                    } else {
                        for c in e.rgb {
                            seg[2].extend_from_slice(&f16::from_f32(c).to_le_bytes());
                        }
                    }
                }
            }
            if mode == LogMode::Samples {
                seg[3].extend_from_slice(&e.sample.to_le_bytes());
            }
            k += 1;
        }
    }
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
        n_pixels: pixels.len() as u32,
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
