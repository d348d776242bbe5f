//! Reading logs: a strict, fully validating open; salvage of truncated or partly corrupt
//! files; random access by pixel; parallel block decoding; verification.
//!
//! The file is memory-mapped read-only. [`LogReader::open`] checks the structure of the
//! whole file without touching block payloads (preamble, footer, the header, trie and index
//! sections with their CRCs, every block header against its index entry, offsets and
//! counts), so it costs a few kilobytes of reading however large the log is. Block payloads
//! are checked (CRC and contents) each time a block is decoded by [`LogReader::block`], and
//! all at once, in parallel, by [`LogReader::verify`].
//!
//! Validation never panics and bounds what a forged file can make the reader allocate: every
//! count and length is checked against the bytes that actually hold it before anything is
//! sized from it (zstd sections and segments are bounded by [`MAX_ZSTD_RATIO`] times their
//! stored length). Every error names the file, the byte offset of the offending structure
//! and, inside a block, the block's index.
//!
//! [`LogReader::open_salvage`] reads what can be read from a damaged log: with an intact
//! preamble, header and trie, it walks the 64-byte-aligned offsets after the trie, keeps
//! every block that decodes intact and reports the damaged regions and missing pixels.

use std::borrow::Cow;
use std::fmt;
use std::fs::File;
use std::ops::Range;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use rayon::prelude::*;
use serde::de::DeserializeOwned;

use crate::event::{Alphabet, LabelTable};
use crate::log::block::{
    BlockView, DIRECTORY_LEN, Entry, MAX_ZSTD_RATIO, PixelData, SEGMENTS, SegmentSizes,
};
use crate::log::error::{LogError, LogErrorKind};
use crate::log::format::{
    ALIGN, BLOCK_HEADER_LEN, BLOCK_MAGIC, BlockHeader, BlockIndexEntry, ColourCodec, FOOTER_LEN,
    FRAME_LEN, Footer, LogHeader, LogMode, MAGIC, PREAMBLE_LEN, SECTION_HEADER, SECTION_INDEX,
    SECTION_TRIE, SectionFrame, VERSION, ValuePolicy, align_up, crc32, u32_at, u64_at,
};
use crate::log::trie::{NodeId, PathTrie, SHAPE_COMPLETE};

/// Offset of the header section (right after the padded preamble).
const HEADER_OFFSET: u64 = ALIGN;
/// Bytes the smallest encoded [`BlockIndexEntry`] takes (six one-byte varints).
const MIN_INDEX_ENTRY_LEN: usize = 6;
/// Bytes per trie node in the trie section's raw encoding.
const TRIE_NODE_LEN: u64 = 21;

/// A log file opened for reading: a read-only memory map plus the decoded header, label
/// alphabet, trie and block index. `Send + Sync`: share it between threads by reference.
pub struct LogReader {
    map: Mmap,
    path: PathBuf,
    header: LogHeader,
    alphabet: Alphabet,
    trie: PathTrie,
    /// The blocks (after salvage: only the intact ones), in file order.
    blocks: Vec<BlockIndexEntry>,
    /// The checked header of each block in `blocks`.
    block_headers: Vec<BlockHeader>,
    /// width × height.
    image_pixels: u32,
    /// Where the sections are; `None` for a salvaged reader.
    layout: Option<Layout>,
}

/// CRCs of a file's prefixes every [`PrefixCrcs::STRIDE`] bytes, computed as far as asked:
/// the CRC of any byte range then costs at most two strides of hashing and one combine,
/// however long the range. Salvage checks a candidate block's payload CRC with it, so that a
/// forged header at every 64 bytes, each claiming a payload to the end of the file, costs a
/// linear walk instead of one CRC of the rest of the file per candidate.
struct PrefixCrcs<'a> {
    bytes: &'a [u8],
    /// `at[i]`: the CRC of `bytes[..STRIDE · i]`.
    at: Vec<u32>,
    /// Bytes hashed so far (the work, for tests of its bound).
    hashed: u64,
}

impl<'a> PrefixCrcs<'a> {
    const STRIDE: usize = 4096;

    fn new(bytes: &'a [u8]) -> PrefixCrcs<'a> {
        PrefixCrcs {
            bytes,
            at: vec![0],
            hashed: 0,
        }
    }

    /// The CRC of `bytes[..end]`.
    fn prefix(&mut self, end: usize) -> u32 {
        let i = end / Self::STRIDE;
        while self.at.len() <= i {
            let k = self.at.len() - 1;
            let mut h = crc32fast::Hasher::new_with_initial(self.at[k]);
            h.update(&self.bytes[k * Self::STRIDE..(k + 1) * Self::STRIDE]);
            self.at.push(h.finalize());
            self.hashed += Self::STRIDE as u64;
        }
        let mut h = crc32fast::Hasher::new_with_initial(self.at[i]);
        h.update(&self.bytes[i * Self::STRIDE..end]);
        self.hashed += (end - i * Self::STRIDE) as u64;
        h.finalize()
    }

    /// The CRC of `bytes[range]`: CRC(a‖b) = CRC(a) shifted by |b| zero bytes, xor CRC(b).
    fn range(&mut self, range: Range<usize>) -> u32 {
        let before = self.prefix(range.start);
        let through = self.prefix(range.end);
        let mut shifted = crc32fast::Hasher::new_with_initial_len(before, range.start as u64);
        shifted.combine(&crc32fast::Hasher::new_with_initial_len(
            0,
            range.len() as u64,
        ));
        through ^ shifted.finalize()
    }
}

/// The section offsets of a strictly opened log, for the padding checks of `verify`.
#[derive(Debug, Clone, Copy)]
struct Layout {
    header_end: u64,
    trie_offset: u64,
    trie_end: u64,
    first_block: u64,
    index_offset: u64,
    index_end: u64,
    footer_offset: u64,
}

/// What [`LogReader::open_salvage`] found.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct SalvageReport {
    /// Blocks that decoded intact (the reader's [`LogReader::blocks`]).
    pub intact_blocks: usize,
    /// Damaged regions and blocks: the byte offset where each begins, and why, in file order.
    pub damaged: Vec<(u64, String)>,
    /// Whether the footer and the index it points to are intact and match the file.
    pub footer_ok: bool,
    /// Pixels the header counts (`counts.pixels`) that no intact block holds.
    pub missing_pixels: u64,
}

/// What [`LogReader::verify`] found.
#[derive(Debug, Clone, Default)]
pub struct VerifyReport {
    /// No problem found.
    pub ok: bool,
    /// Every problem, in file order (block problems first, then whole-log ones).
    pub problems: Vec<LogError>,
    /// Blocks examined.
    pub blocks_checked: usize,
    /// Entries in the blocks that decoded.
    pub entries: u64,
    /// Segment sizes summed over the blocks that decoded.
    pub sizes: SegmentSizes,
}

impl fmt::Debug for LogReader {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LogReader")
            .field("path", &self.path)
            .field("file_len", &self.map.len())
            .field("blocks", &self.blocks.len())
            .field("trie_nodes", &self.trie.len())
            .field("salvaged", &self.layout.is_none())
            .finish()
    }
}

/// The pieces of a log shared by strict open and salvage.
#[derive(Debug)]
struct Front {
    header: LogHeader,
    alphabet: Alphabet,
    trie: PathTrie,
    image_pixels: u32,
    header_end: u64,
    trie_offset: u64,
    trie_end: u64,
}

fn path_string(path: &Path) -> String {
    path.display().to_string()
}

pub(crate) fn map_file(path: &Path) -> Result<Mmap, LogError> {
    let file = File::open(path).map_err(|e| LogError::io(&e, 0))?;
    let meta = file.metadata().map_err(|e| LogError::io(&e, 0))?;
    if !meta.is_file() {
        return Err(LogError::new(
            LogErrorKind::Io("not a regular file".into()),
            0,
        ));
    }
    // SAFETY: the map is read-only and pathlog never modifies a finished log in place (its
    // writer writes a temporary file and renames it over the final name), so the mapped bytes
    // do not change under the reader. As with every memory-mapped reader, another process
    // truncating the file while it is mapped could still fault the process.
    #[allow(unsafe_code)]
    let map = unsafe { Mmap::map(&file) }.map_err(|e| LogError::io(&e, 0))?;
    Ok(map)
}

fn truncated(needed: u64, available: u64, offset: u64) -> LogError {
    LogError::new(LogErrorKind::Truncated { needed, available }, offset)
}

/// Checks the magic and the version of the preamble.
fn check_preamble(b: &[u8]) -> Result<(), LogError> {
    let n = b.len().min(MAGIC.len());
    // An empty file is no log either (a log is written under a temporary name and renamed
    // when whole: an unfinished one still has its preamble).
    if n == 0 || b[..n] != MAGIC[..n] {
        return Err(LogError::new(
            LogErrorKind::BadMagic {
                what: "log",
                found: b[..n].to_vec(),
            },
            0,
        ));
    }
    if b.len() < PREAMBLE_LEN {
        return Err(truncated(PREAMBLE_LEN as u64, b.len() as u64, 0));
    }
    let version = u32_at(b, 8);
    if version != VERSION {
        return Err(LogError::new(LogErrorKind::UnknownVersion(version), 0));
    }
    // Bytes 12..16 are reserved: ignored by v1 readers (docs/log-format.md §7).
    Ok(())
}

/// bincode 2 `standard()` decoding with a memory limit of 16 to 64 × `bytes.len()` (at least
/// 16 KiB). bincode's limit counts decoded sizes, not encoded bytes (a one-byte varint `u64`
/// or length claims 8), so a valid encoding claims up to 8 × its length; beyond that, a
/// forged string or sequence length cannot claim more than the limit.
pub(crate) fn decode_limited<T: DeserializeOwned>(
    bytes: &[u8],
) -> Result<(T, usize), bincode::error::DecodeError> {
    fn dec<T: DeserializeOwned, const L: usize>(
        b: &[u8],
    ) -> Result<(T, usize), bincode::error::DecodeError> {
        bincode::serde::decode_from_slice(b, bincode::config::standard().with_limit::<L>())
    }
    match bytes.len().saturating_mul(16) {
        0..=0x4000 => dec::<T, 0x4000>(bytes),
        0x4001..=0x1_0000 => dec::<T, 0x1_0000>(bytes),
        0x1_0001..=0x4_0000 => dec::<T, 0x4_0000>(bytes),
        0x4_0001..=0x10_0000 => dec::<T, 0x10_0000>(bytes),
        0x10_0001..=0x40_0000 => dec::<T, 0x40_0000>(bytes),
        0x40_0001..=0x100_0000 => dec::<T, 0x100_0000>(bytes),
        0x100_0001..=0x400_0000 => dec::<T, 0x400_0000>(bytes),
        0x400_0001..=0x1000_0000 => dec::<T, 0x1000_0000>(bytes),
        _ => dec::<T, 0x8000_0000>(bytes),
    }
}

/// Decodes the bytes of a header section (at file offset `offset`, for errors) with bounded
/// allocation: every length prefix is checked against the bytes after it first, and the
/// decoder's memory limit is a small multiple of the input's length.
pub(crate) fn decode_header(hbytes: &[u8], offset: u64) -> Result<LogHeader, LogError> {
    check_header_lengths(hbytes).map_err(|m| LogError::new(LogErrorKind::Header(m), offset))?;
    let (header, used): (LogHeader, usize) = decode_limited(hbytes)
        .map_err(|e| LogError::new(LogErrorKind::Header(e.to_string()), offset))?;
    if used != hbytes.len() {
        return Err(LogError::inconsistent(
            format!("header has {} trailing bytes", hbytes.len() - used),
            offset,
        ));
    }
    Ok(header)
}

/// Why [`check_header_lengths`] stopped.
enum Stop {
    /// Something the walk does not understand: left to the decoder to report.
    Quiet,
    /// A length prefix larger than the bytes after it.
    TooLong(String),
}

/// Walks an encoded [`LogHeader`] (bincode `standard()`: varints, length-prefixed strings,
/// sequences and maps) and checks that every length prefix fits in the bytes after it, so
/// the decoder never sizes a buffer from a forged length (serde preallocates up to 1 MiB for
/// a sequence whatever the input's size). Anything else it does not understand is left to
/// the decoder.
fn check_header_lengths(b: &[u8]) -> Result<(), String> {
    struct W<'a> {
        b: &'a [u8],
        pos: usize,
    }
    impl W<'_> {
        fn varint(&mut self) -> Result<u64, Stop> {
            let t = *self.b.get(self.pos).ok_or(Stop::Quiet)?;
            self.pos += 1;
            let n = match t {
                0..=250 => return Ok(u64::from(t)),
                251 => 2,
                252 => 4,
                253 => 8,
                _ => return Err(Stop::Quiet),
            };
            let bytes = self.b.get(self.pos..self.pos + n).ok_or(Stop::Quiet)?;
            self.pos += n;
            let mut v = [0u8; 8];
            v[..n].copy_from_slice(bytes);
            Ok(u64::from_le_bytes(v))
        }
        /// A length prefix of items of at least `min` bytes each.
        fn len(&mut self, what: &str, min: u64) -> Result<u64, Stop> {
            let n = self.varint()?;
            let rest = (self.b.len() - self.pos) as u64;
            if n.saturating_mul(min) > rest {
                return Err(Stop::TooLong(format!(
                    "{what} claims {n} items in the header's last {rest} bytes"
                )));
            }
            Ok(n)
        }
        fn string(&mut self, what: &str) -> Result<(), Stop> {
            let n = self.len(what, 1)?;
            self.pos += n as usize;
            Ok(())
        }
    }
    let mut w = W { b, pos: 0 };
    let walk = |w: &mut W| -> Result<(), Stop> {
        for _ in 0..5 {
            w.varint()?; // width, height, spp, sample range
        }
        w.string("scene_path")?;
        w.string("scene_hash")?;
        w.varint()?; // max_depth
        w.varint()?; // seed
        w.string("filter")?;
        match w.varint()? {
            0 => {}
            1 => {
                for _ in 0..4 {
                    w.varint()?;
                }
            }
            _ => return Err(Stop::Quiet),
        }
        let extra = w.len("extra settings", 2)?;
        for _ in 0..extra {
            w.string("an extra setting's name")?;
            w.string("an extra setting's value")?;
        }
        w.string("software")?;
        for what in ["object labels", "material labels", "light labels"] {
            let n = w.len(what, 1)?;
            for _ in 0..n {
                w.string(what)?;
            }
        }
        Ok(())
    };
    match walk(&mut w) {
        Ok(()) | Err(Stop::Quiet) => Ok(()),
        Err(Stop::TooLong(m)) => Err(m),
    }
}

/// Reads the section whose frame is at `offset` and whose bytes must end by `end`: checks the
/// frame, the alignment, the length against the file, the CRC, and decompresses (bounded).
/// Returns the raw bytes and the end offset of the stored bytes.
pub(crate) fn read_section<'a>(
    b: &'a [u8],
    offset: u64,
    end: u64,
    kind: [u8; 4],
    what: &str,
) -> Result<(Cow<'a, [u8]>, u64), LogError> {
    let end = end.min(b.len() as u64);
    if !offset.is_multiple_of(ALIGN) {
        return Err(LogError::inconsistent(
            format!("the {what} section is not 64-byte aligned"),
            offset,
        ));
    }
    if offset >= end || end - offset < FRAME_LEN as u64 {
        return Err(truncated(
            FRAME_LEN as u64,
            end.saturating_sub(offset),
            offset,
        ));
    }
    let start = offset as usize;
    let frame = SectionFrame::from_bytes(&b[start..start + FRAME_LEN], kind, offset)?;
    let data_start = offset + FRAME_LEN as u64;
    let available = end - data_start;
    if frame.stored_len > available {
        return Err(truncated(frame.stored_len, available, offset));
    }
    let data_end = data_start + frame.stored_len;
    let stored = &b[data_start as usize..data_end as usize];
    let computed = crc32(stored);
    if computed != frame.crc {
        return Err(LogError::new(
            LogErrorKind::BadCrc {
                stored: frame.crc,
                computed,
            },
            offset,
        ));
    }
    let raw = match frame.codec {
        0 => {
            if frame.raw_len != frame.stored_len {
                return Err(LogError::inconsistent(
                    format!(
                        "raw {what} section: raw length {} differs from stored length {}",
                        frame.raw_len, frame.stored_len
                    ),
                    offset,
                ));
            }
            Cow::Borrowed(stored)
        }
        1 => {
            if frame.raw_len > frame.stored_len.max(1).saturating_mul(MAX_ZSTD_RATIO) {
                return Err(LogError::inconsistent(
                    format!(
                        "{what} section claims {} decoded bytes from {} stored",
                        frame.raw_len, frame.stored_len
                    ),
                    offset,
                ));
            }
            let out = zstd::bulk::decompress(stored, frame.raw_len as usize)
                .map_err(|e| LogError::new(LogErrorKind::Decompress(e.to_string()), offset))?;
            if out.len() as u64 != frame.raw_len {
                return Err(LogError::inconsistent(
                    format!(
                        "{what} section decodes to {} bytes, its frame says {}",
                        out.len(),
                        frame.raw_len
                    ),
                    offset,
                ));
            }
            Cow::Owned(out)
        }
        c => {
            return Err(LogError::inconsistent(
                format!("unknown codec {c} in the {what} section's frame"),
                offset,
            ));
        }
    };
    Ok((raw, data_end))
}

/// Checks the header's own consistency.
fn check_header(h: &LogHeader) -> Result<u32, LogError> {
    let bad = |m: String| Err(LogError::inconsistent(m, HEADER_OFFSET));
    let (w, ht) = (h.info.width, h.info.height);
    let pixels = u64::from(w) * u64::from(ht);
    if pixels > u64::from(u32::MAX) {
        return bad(format!(
            "image of {w} × {ht} pixels has more than 2^32 - 1 pixels"
        ));
    }
    if let Some((x0, y0, x1, y1)) = h.info.crop {
        if x0 > x1 || y0 > y1 || x1 > w || y1 > ht {
            return bad(format!(
                "crop window ({x0}, {y0})..({x1}, {y1}) is not inside the {w} × {ht} image"
            ));
        }
    }
    if h.counts.pixels > pixels {
        return bad(format!(
            "header counts {} pixels in an image of {pixels}",
            h.counts.pixels
        ));
    }
    if h.counts.trie_nodes > u64::from(u32::MAX) || h.counts.trie_nodes == 0 {
        return bad(format!(
            "header counts {} trie nodes (1 to 2^32 - 1 allowed)",
            h.counts.trie_nodes
        ));
    }
    Ok(pixels as u32)
}

fn table(names: &[String], what: &str) -> Result<LabelTable, LogError> {
    let t = LabelTable::from_names(names.iter().cloned());
    if t.len() != names.len() {
        return Err(LogError::inconsistent(
            format!("the {what} label table names a label twice"),
            HEADER_OFFSET,
        ));
    }
    Ok(t)
}

/// Reads the preamble, header and trie sections. `header_end_limit` bounds the header
/// section (the trie offset of a footer, or the file's end); `trie_end_limit` the trie's.
fn read_front(
    b: &[u8],
    trie_offset_expected: Option<u64>,
    trie_end_limit: u64,
) -> Result<Front, LogError> {
    check_preamble(b)?;
    let header_limit = trie_offset_expected.unwrap_or(b.len() as u64);
    let (hbytes, header_end) =
        read_section(b, HEADER_OFFSET, header_limit, SECTION_HEADER, "header")?;
    let header = decode_header(&hbytes, HEADER_OFFSET)?;
    let image_pixels = check_header(&header)?;
    let alphabet = Alphabet {
        objects: table(&header.labels.objects, "object")?,
        materials: table(&header.labels.materials, "material")?,
        lights: table(&header.labels.lights, "light")?,
    };
    let trie_offset = align_up(header_end);
    if let Some(t) = trie_offset_expected {
        if t != trie_offset {
            return Err(LogError::inconsistent(
                format!(
                    "the footer puts the trie section at byte {t}, the header section ends at \
                     byte {header_end} (the trie must follow at {trie_offset})"
                ),
                t,
            ));
        }
    }
    // The trie's decoded size is known from the header: check it before decoding.
    if trie_end_limit >= trie_offset + FRAME_LEN as u64 && b.len() as u64 >= trie_end_limit {
        let t = trie_offset as usize;
        if let Ok(f) = SectionFrame::from_bytes(&b[t..t + FRAME_LEN], SECTION_TRIE, trie_offset) {
            let expected = header.counts.trie_nodes * TRIE_NODE_LEN;
            if f.raw_len != expected {
                return Err(LogError::inconsistent(
                    format!(
                        "the header counts {} trie nodes ({expected} bytes), the trie section \
                         holds {} bytes",
                        header.counts.trie_nodes, f.raw_len
                    ),
                    trie_offset,
                ));
            }
        }
    }
    let (tbytes, trie_end) = read_section(b, trie_offset, trie_end_limit, SECTION_TRIE, "trie")?;
    let trie = PathTrie::decode(&tbytes, &alphabet, trie_offset)?;
    Ok(Front {
        header,
        alphabet,
        trie,
        image_pixels,
        header_end,
        trie_offset,
        trie_end,
    })
}

/// Reads one byte of every block header `index` points to, so that their pages of a
/// memory-mapped log are in before they are checked one by one.
fn touch_block_headers(b: &[u8], index: &[BlockIndexEntry]) {
    index.par_iter().with_min_len(64).for_each(|e| {
        if let Some(&byte) = b.get(e.offset as usize) {
            std::hint::black_box(byte);
        }
    });
}

/// Decodes the index section's bytes.
pub(crate) fn decode_index(bytes: &[u8], offset: u64) -> Result<Vec<BlockIndexEntry>, LogError> {
    let bad = |m: String| LogError::inconsistent(m, offset);
    // The length prefix first: every entry takes at least 6 bytes, so a forged count is
    // rejected before anything is sized from it.
    let (n, used): (u64, usize) = decode_limited(bytes)
        .map_err(|e| bad(format!("index section: cannot read its length: {e}")))?;
    let room = (bytes.len() - used) / MIN_INDEX_ENTRY_LEN;
    if n > room as u64 {
        return Err(bad(format!(
            "index section claims {n} blocks in {} bytes",
            bytes.len()
        )));
    }
    let (entries, used): (Vec<BlockIndexEntry>, usize) =
        decode_limited(bytes).map_err(|e| bad(format!("index section: {e}")))?;
    if used != bytes.len() {
        return Err(bad(format!(
            "index section has {} trailing bytes",
            bytes.len() - used
        )));
    }
    Ok(entries)
}

fn entry_of(h: &BlockHeader, offset: u64) -> BlockIndexEntry {
    BlockIndexEntry {
        offset,
        len: BLOCK_HEADER_LEN as u64 + h.stored_len,
        first_pixel: h.first_pixel,
        last_pixel: h.last_pixel,
        n_pixels: h.n_pixels,
        n_entries: h.n_entries,
    }
}

fn mode_tag(m: LogMode) -> u8 {
    match m {
        LogMode::Aggregated => 0,
        LogMode::Samples => 1,
    }
}

fn colour_tag(c: ColourCodec) -> u8 {
    match c {
        ColourCodec::F32 => 0,
        ColourCodec::F16 => 1,
    }
}

/// Checks a (CRC-valid) block header against the log header: mode, colour, pixel range.
fn check_block_header(
    h: &BlockHeader,
    header: &LogHeader,
    image_pixels: u32,
    offset: u64,
) -> Result<(), LogError> {
    let bad = |m: String| Err(LogError::inconsistent(m, offset).in_block(h.index));
    if h.mode != mode_tag(header.mode) {
        return bad(format!(
            "block mode {} differs from the log's {:?}",
            h.mode, header.mode
        ));
    }
    if h.colour != colour_tag(header.colour) {
        return bad(format!(
            "block colour codec {} differs from the log's {:?}",
            h.colour, header.colour
        ));
    }
    if h.n_pixels == 0 {
        return bad("block has no pixels".into());
    }
    if h.last_pixel >= image_pixels {
        return Err(LogError::new(
            LogErrorKind::PixelOutOfRange {
                pixel: h.last_pixel,
                pixels: image_pixels,
            },
            offset,
        )
        .in_block(h.index));
    }
    if u64::from(h.n_pixels) > u64::from(h.last_pixel - h.first_pixel) + 1 {
        return bad(format!(
            "{} pixels cannot lie in the pixel range {}..={}",
            h.n_pixels, h.first_pixel, h.last_pixel
        ));
    }
    Ok(())
}

impl LogReader {
    /// Opens a log strictly: the preamble, the footer, the header, trie and index sections
    /// (with their CRCs), every block header against its index entry, the layout (every
    /// offset 64-byte aligned, in order, not overlapping, inside the file) and the counts of
    /// the header against the index. Block payloads are checked when decoded.
    pub fn open(path: impl AsRef<Path>) -> Result<LogReader, LogError> {
        let path = path.as_ref();
        let ps = path_string(path);
        let map = map_file(path).map_err(|e| e.with_path(ps.clone()))?;
        let parts = Self::parse_strict(&map).map_err(|e| e.with_path(ps))?;
        let (front, blocks, block_headers, layout) = parts;
        Ok(LogReader {
            map,
            path: path.to_path_buf(),
            header: front.header,
            alphabet: front.alphabet,
            trie: front.trie,
            blocks,
            block_headers,
            image_pixels: front.image_pixels,
            layout: Some(layout),
        })
    }

    #[allow(clippy::type_complexity)]
    fn parse_strict(
        b: &[u8],
    ) -> Result<(Front, Vec<BlockIndexEntry>, Vec<BlockHeader>, Layout), LogError> {
        check_preamble(b)?;
        let len = b.len() as u64;
        let min = ALIGN + FOOTER_LEN as u64;
        if len < min {
            return Err(truncated(min, len, 0));
        }
        let footer_offset = len - FOOTER_LEN as u64;
        let footer = Footer::from_bytes(&b[footer_offset as usize..], footer_offset)?;
        let fbad = |m: String| Err(LogError::inconsistent(m, footer_offset));
        if footer.file_len != len {
            if footer.file_len > len {
                return Err(truncated(footer.file_len, len, footer_offset));
            }
            return fbad(format!(
                "the footer says the file has {} bytes, it has {len}",
                footer.file_len
            ));
        }
        if footer.header_offset != HEADER_OFFSET {
            return fbad(format!(
                "the footer puts the header section at byte {}, not {HEADER_OFFSET}",
                footer.header_offset
            ));
        }
        let (t, fb, ix) = (
            footer.trie_offset,
            footer.first_block_offset,
            footer.index_offset,
        );
        if [t, fb, ix].iter().any(|o| o % ALIGN != 0) {
            return fbad(format!(
                "the footer's offsets (trie {t}, first block {fb}, index {ix}) are not all \
                 64-byte aligned"
            ));
        }
        if !(HEADER_OFFSET < t && t < fb && fb <= ix && ix < footer_offset) {
            return fbad(format!(
                "the footer's offsets (header {HEADER_OFFSET}, trie {t}, first block {fb}, \
                 index {ix}, footer {footer_offset}) are not in order"
            ));
        }
        // While the trie decodes, the index section is read and decoded and the pages of
        // the block headers it points to are faulted in (in parallel). Errors are reported
        // in file order: the front's first, then the index's below.
        let (front, index_section) = rayon::join(
            || read_front(b, Some(footer.trie_offset), footer.first_block_offset),
            || {
                let (ibytes, index_end) = read_section(
                    b,
                    footer.index_offset,
                    footer_offset,
                    SECTION_INDEX,
                    "index",
                )?;
                let index = decode_index(&ibytes, footer.index_offset);
                if let Ok(index) = &index {
                    touch_block_headers(b, index);
                }
                Ok::<_, LogError>((index_end, index))
            },
        );
        let front = front?;
        if align_up(front.trie_end) != footer.first_block_offset {
            return Err(LogError::inconsistent(
                format!(
                    "the trie section ends at byte {}, the footer puts the first block at {} \
                     (expected {})",
                    front.trie_end,
                    footer.first_block_offset,
                    align_up(front.trie_end)
                ),
                footer.first_block_offset,
            ));
        }
        let (index_end, index) = index_section?;
        if align_up(index_end) != footer_offset {
            return Err(LogError::inconsistent(
                format!(
                    "the index section ends at byte {index_end}, the footer is at \
                     {footer_offset} (expected {})",
                    align_up(index_end)
                ),
                footer.index_offset,
            ));
        }
        let index = index?;
        if index.len() as u64 != footer.n_blocks {
            return Err(LogError::inconsistent(
                format!(
                    "the index lists {} blocks, the footer says {}",
                    index.len(),
                    footer.n_blocks
                ),
                footer.index_offset,
            ));
        }
        let header = &front.header;
        let mut headers = Vec::with_capacity(index.len());
        let mut expected = footer.first_block_offset;
        let (mut pixels, mut entries) = (0u64, 0u64);
        for (i, e) in index.iter().enumerate() {
            let bad = |m: String| Err(LogError::inconsistent(m, e.offset).in_block(i as u32));
            if e.offset != expected {
                return bad(format!(
                    "the index puts block {i} at byte {}, expected {expected} (aligned, in \
                     order, not overlapping)",
                    e.offset
                ));
            }
            let end = e
                .offset
                .checked_add(e.len)
                .filter(|&end| end <= footer.index_offset);
            let Some(end) = end else {
                return bad(format!(
                    "block {i} of {} bytes runs past the index section at {}",
                    e.len, footer.index_offset
                ));
            };
            if e.len < BLOCK_HEADER_LEN as u64 {
                return bad(format!(
                    "block {i} is {} bytes, shorter than its header",
                    e.len
                ));
            }
            let at = e.offset as usize;
            let h = BlockHeader::from_bytes(&b[at..at + BLOCK_HEADER_LEN], e.offset).map_err(
                |err| match err.block {
                    Some(_) => err,
                    None => err.in_block(i as u32),
                },
            )?;
            if h.index != i as u32 {
                return bad(format!(
                    "the block at byte {} says it is block {}, the index says {i}",
                    e.offset, h.index
                ));
            }
            if entry_of(&h, e.offset) != *e {
                return bad(format!(
                    "index entry {e:?} differs from the block header it points to \
                     ({:?})",
                    entry_of(&h, e.offset)
                ));
            }
            check_block_header(&h, header, front.image_pixels, e.offset)?;
            if i > 0 && e.first_pixel <= index[i - 1].last_pixel {
                return bad(format!(
                    "block {i} starts at pixel {}, not after block {}'s last pixel {}",
                    e.first_pixel,
                    i - 1,
                    index[i - 1].last_pixel
                ));
            }
            pixels += u64::from(e.n_pixels);
            entries = entries.saturating_add(e.n_entries);
            headers.push(h);
            expected = align_up(end);
        }
        if expected != footer.index_offset {
            return Err(LogError::inconsistent(
                format!(
                    "the blocks end at byte {expected}, the index section is at {}",
                    footer.index_offset
                ),
                footer.index_offset,
            ));
        }
        let c = &header.counts;
        let hbad = |m: String| Err(LogError::inconsistent(m, HEADER_OFFSET));
        if c.blocks != index.len() as u64 {
            return hbad(format!(
                "the header counts {} blocks, the index lists {}",
                c.blocks,
                index.len()
            ));
        }
        if c.pixels != pixels {
            return hbad(format!(
                "the header counts {} pixels, the blocks hold {pixels}",
                c.pixels
            ));
        }
        if c.entries != entries {
            return hbad(format!(
                "the header counts {} entries, the blocks hold {entries}",
                c.entries
            ));
        }
        let layout = Layout {
            header_end: front.header_end,
            trie_offset: front.trie_offset,
            trie_end: front.trie_end,
            first_block: footer.first_block_offset,
            index_offset: footer.index_offset,
            index_end,
            footer_offset,
        };
        Ok((front, index, headers, layout))
    }

    /// Opens a damaged log: needs an intact preamble, header and trie (else returns the
    /// strict error), then walks every 64-byte-aligned offset after the trie section, keeps
    /// each block that decodes intact (header, payload CRC and contents, in pixel order) and
    /// scans past damaged ones for the next block header. Stops at the index section or the
    /// end of the file. The footer and index, when intact, are used to cross-check (blocks
    /// the index lists that were not found intact are reported), but are not needed.
    pub fn open_salvage(path: impl AsRef<Path>) -> Result<(LogReader, SalvageReport), LogError> {
        let path = path.as_ref();
        let ps = path_string(path);
        let map = map_file(path).map_err(|e| e.with_path(ps.clone()))?;
        let (front, blocks, block_headers, report) =
            Self::parse_salvage(&map).map_err(|e| e.with_path(ps))?;
        Ok((
            LogReader {
                map,
                path: path.to_path_buf(),
                header: front.header,
                alphabet: front.alphabet,
                trie: front.trie,
                blocks,
                block_headers,
                image_pixels: front.image_pixels,
                layout: None,
            },
            report,
        ))
    }

    #[allow(clippy::type_complexity)]
    fn parse_salvage(
        b: &[u8],
    ) -> Result<(Front, Vec<BlockIndexEntry>, Vec<BlockHeader>, SalvageReport), LogError> {
        let len = b.len() as u64;
        let front = read_front(b, None, len)?;
        let header = &front.header;
        let n_nodes = front.trie.len() as u32;

        // The footer and index, if intact.
        let mut index: Option<Vec<BlockIndexEntry>> = None;
        let mut stop = len;
        let mut footer_ok = false;
        if len >= front.trie_end + FOOTER_LEN as u64 {
            let fo = len - FOOTER_LEN as u64;
            if let Ok(f) = Footer::from_bytes(&b[fo as usize..], fo) {
                let plausible = f.file_len == len
                    && f.trie_offset == front.trie_offset
                    && f.index_offset >= align_up(front.trie_end)
                    && f.index_offset < fo;
                if plausible {
                    if let Ok((ib, _)) = read_section(b, f.index_offset, fo, SECTION_INDEX, "index")
                    {
                        if let Ok(ix) = decode_index(&ib, f.index_offset) {
                            footer_ok = ix.len() as u64 == f.n_blocks;
                            index = Some(ix);
                            stop = f.index_offset;
                        }
                    }
                }
            }
        }

        let mut kept: Vec<BlockIndexEntry> = Vec::new();
        let mut headers: Vec<BlockHeader> = Vec::new();
        let mut damaged: Vec<(u64, String)> = Vec::new();
        let mut in_damage = false;
        let mut crcs = PrefixCrcs::new(b);
        let mut off = align_up(front.trie_end);
        while off < stop {
            let at = off as usize;
            let rest = &b[at..stop as usize];
            if rest.len() >= FRAME_LEN
                && rest[..4] == SECTION_INDEX
                && SectionFrame::from_bytes(&rest[..FRAME_LEN], SECTION_INDEX, off).is_ok()
            {
                // The index section: the blocks end here.
                if index.is_none() {
                    if let Ok((ib, _)) = read_section(b, off, len, SECTION_INDEX, "index") {
                        index = decode_index(&ib, off).ok();
                    }
                }
                break;
            }
            if rest.len() < BLOCK_HEADER_LEN {
                if !in_damage {
                    damaged.push((
                        off,
                        format!(
                            "{} bytes at the end of the file: a block header cut off",
                            rest.len()
                        ),
                    ));
                }
                break;
            }
            match BlockHeader::from_bytes(&rest[..BLOCK_HEADER_LEN], off) {
                Ok(h) => {
                    // The payload CRC first, in O(1): only a block that passes it is decoded.
                    let payload = at + BLOCK_HEADER_LEN
                        ..(at + BLOCK_HEADER_LEN).saturating_add(h.stored_len as usize);
                    let crc_checked = if payload.end <= stop as usize {
                        let computed = crcs.range(payload);
                        if computed == h.payload_crc {
                            Ok(())
                        } else {
                            let stored = h.payload_crc;
                            Err(
                                LogError::new(LogErrorKind::BadCrc { stored, computed }, off)
                                    .in_block(h.index),
                            )
                        }
                    } else {
                        Ok(())
                    };
                    let verdict = crc_checked
                        .and_then(|()| BlockView::decode(rest, off, front.image_pixels, n_nodes))
                        .and_then(|_| check_block_header(&h, header, front.image_pixels, off))
                        .and_then(|()| {
                            let bad =
                                |m: String| Err(LogError::inconsistent(m, off).in_block(h.index));
                            match headers.last() {
                                Some(p) if h.first_pixel <= p.last_pixel => bad(format!(
                                    "pixels {}..={} overlap or precede those of the intact \
                                     block {} before it",
                                    h.first_pixel, h.last_pixel, p.index
                                )),
                                Some(p) if h.index <= p.index => bad(format!(
                                    "block index {} not after that of the intact block before \
                                     it ({})",
                                    h.index, p.index
                                )),
                                _ => Ok(()),
                            }
                        });
                    match verdict {
                        Ok(()) => {
                            kept.push(entry_of(&h, off));
                            headers.push(h);
                            in_damage = false;
                            off = align_up(off + BLOCK_HEADER_LEN as u64 + h.stored_len);
                        }
                        Err(e) => {
                            damaged.push((off, format!("block {}: {}", h.index, e.kind)));
                            in_damage = true;
                            off += ALIGN;
                        }
                    }
                }
                Err(e) => {
                    if !in_damage {
                        let why = if rest[..4] == BLOCK_MAGIC {
                            format!("damaged block header: {}", e.kind)
                        } else {
                            "no block header where one was expected".to_string()
                        };
                        damaged.push((off, why));
                        in_damage = true;
                    }
                    off += ALIGN;
                }
            }
        }

        // Cross-check with the index, if there is one.
        if let Some(ix) = &index {
            // Both in increasing offset order, from the walk.
            let walked = damaged.len();
            for (i, e) in ix.iter().enumerate() {
                let known = damaged[..walked]
                    .binary_search_by_key(&e.offset, |d| d.0)
                    .is_ok();
                match kept.binary_search_by_key(&e.offset, |k| k.offset).ok() {
                    Some(k) if kept[k] != *e => damaged.push((
                        e.offset,
                        format!("index entry {i} differs from the intact block at its offset"),
                    )),
                    Some(_) => {}
                    None if known => {}
                    None => damaged.push((
                        e.offset,
                        format!(
                            "block {i} (pixels {}..={}, {} entries) listed in the index is not \
                             intact",
                            e.first_pixel, e.last_pixel, e.n_entries
                        ),
                    )),
                }
            }
        }
        damaged.sort_by_key(|d| d.0);
        let intact_pixels: u64 = kept.iter().map(|k| u64::from(k.n_pixels)).sum();
        let report = SalvageReport {
            intact_blocks: kept.len(),
            damaged,
            footer_ok,
            missing_pixels: header.counts.pixels.saturating_sub(intact_pixels),
        };
        Ok((front, kept, headers, report))
    }

    /// Salvage of a log that opened strictly: decodes every block in parallel (payload CRC
    /// and contents, as [`LogReader::block`]) and keeps the intact ones, so that a damaged
    /// block inside an intact structure is skipped and reported as [`open_salvage`] would.
    /// Returns the reader unchanged and no report when every block is intact; otherwise a
    /// salvaged reader (no longer strict: its index, if any, does not apply).
    ///
    /// [`open_salvage`]: LogReader::open_salvage
    pub fn salvage_blocks(mut self) -> (LogReader, Option<SalvageReport>) {
        let damaged: Vec<(usize, LogError)> = (0..self.blocks.len())
            .into_par_iter()
            .filter_map(|i| self.block(i).err().map(|e| (i, e)))
            .collect();
        if damaged.is_empty() {
            return (self, None);
        }
        let mut keep = vec![true; self.blocks.len()];
        let damaged: Vec<(u64, String)> = damaged
            .into_iter()
            .map(|(i, e)| {
                keep[i] = false;
                let h = &self.block_headers[i];
                (
                    self.blocks[i].offset,
                    format!("block {}: {}", h.index, e.kind),
                )
            })
            .collect();
        let mut k = keep.iter();
        self.blocks.retain(|_| *k.next().unwrap_or(&true));
        let mut k = keep.iter();
        self.block_headers.retain(|_| *k.next().unwrap_or(&true));
        self.layout = None;
        let intact_pixels: u64 = self.blocks.iter().map(|b| u64::from(b.n_pixels)).sum();
        let report = SalvageReport {
            intact_blocks: self.blocks.len(),
            damaged,
            footer_ok: true,
            missing_pixels: self.header.counts.pixels.saturating_sub(intact_pixels),
        };
        (self, Some(report))
    }

    fn located(&self, e: LogError) -> LogError {
        e.with_path(path_string(&self.path))
    }

    pub fn header(&self) -> &LogHeader {
        &self.header
    }

    /// The label alphabet, built from the header's tables (ids = positions).
    pub fn alphabet(&self) -> &Alphabet {
        &self.alphabet
    }

    pub fn trie(&self) -> &PathTrie {
        &self.trie
    }

    /// The blocks, in file (and pixel) order; after salvage only the intact ones.
    pub fn blocks(&self) -> &[BlockIndexEntry] {
        &self.blocks
    }

    /// The (checked) header of each block in [`LogReader::blocks`].
    pub fn block_headers(&self) -> &[BlockHeader] {
        &self.block_headers
    }

    /// Whether this reader came from [`LogReader::open_salvage`].
    pub fn is_salvaged(&self) -> bool {
        self.layout.is_none()
    }

    /// Image pixels, width × height.
    pub fn image_pixels(&self) -> u32 {
        self.image_pixels
    }

    /// Decodes block `i` (a position in [`LogReader::blocks`]) and checks its payload CRC
    /// and contents. Raw blocks borrow their columns from the memory map.
    pub fn block(&self, i: usize) -> Result<BlockView<'_>, LogError> {
        let Some(e) = self.blocks.get(i) else {
            return Err(self.located(LogError::usage(format!(
                "block {i} does not exist (the log has {})",
                self.blocks.len()
            ))));
        };
        // Index entries were checked against the file at open: the slice is in bounds.
        let bytes = &self.map[e.offset as usize..(e.offset + e.len) as usize];
        let v = BlockView::decode(bytes, e.offset, self.image_pixels, self.trie.len() as u32)
            .map_err(|err| self.located(err))?;
        if v.header != self.block_headers[i] {
            return Err(self.located(
                LogError::inconsistent("block header changed since the log was opened", e.offset)
                    .in_block(v.header.index),
            ));
        }
        Ok(v)
    }

    /// The range of positions in [`LogReader::blocks`] whose pixel ranges meet `pixels`.
    pub fn blocks_for_pixels(&self, pixels: Range<u32>) -> Range<usize> {
        if pixels.is_empty() {
            let s = self.blocks.partition_point(|b| b.last_pixel < pixels.start);
            return s..s;
        }
        let start = self.blocks.partition_point(|b| b.last_pixel < pixels.start);
        let end = self.blocks.partition_point(|b| b.first_pixel < pixels.end);
        start..end.max(start)
    }

    /// Decodes every block in parallel (rayon) and applies `f` to each; results in block
    /// order.
    pub fn par_map_blocks<R: Send>(
        &self,
        f: impl Fn(usize, BlockView<'_>) -> R + Sync + Send,
    ) -> Vec<Result<R, LogError>> {
        (0..self.blocks.len())
            .into_par_iter()
            .map(|i| self.block(i).map(|v| f(i, v)))
            .collect()
    }

    /// The data of pixel (`x`, `y`): `None` if no block holds it (not rendered, or lost).
    pub fn pixel(&self, x: u32, y: u32) -> Result<Option<PixelData>, LogError> {
        let (w, h) = (self.header.info.width, self.header.info.height);
        if x >= w || y >= h {
            return Err(self.located(LogError::usage(format!(
                "pixel ({x}, {y}) is outside the {w} × {h} image"
            ))));
        }
        let id = y * w + x;
        for i in self.blocks_for_pixels(id..id + 1) {
            let v = self.block(i)?;
            if let Ok(k) = v.pixels.binary_search_by_key(&id, |s| s.pixel.0) {
                let s = v.pixels[k];
                let range = s.start as usize..s.start as usize + s.len as usize;
                return Ok(Some(PixelData {
                    pixel: id,
                    samples: s.samples,
                    entries: range
                        .map(|j| Entry {
                            node: v.node(j),
                            sample: v.sample(j),
                            rgb: v.rgb(j),
                        })
                        .collect(),
                }));
            }
        }
        Ok(None)
    }

    /// Segment sizes summed over the blocks, from the block headers and payload directories,
    /// without decompressing (the directories are not checksum-verified here; `verify` does
    /// that).
    pub fn segment_sizes(&self) -> SegmentSizes {
        let mut s = SegmentSizes::default();
        for (e, h) in self.blocks.iter().zip(&self.block_headers) {
            let n = h.n_entries;
            let f16 = h.colour == 1;
            let raw = [
                u64::from(h.pixel_col_len),
                n.saturating_mul(u64::from(h.node_width)),
                n.saturating_mul(if f16 { 6 } else { 12 }),
                if h.mode == 1 { n.saturating_mul(4) } else { 0 },
                if f16 { u64::from(h.n_escapes) * 16 } else { 0 },
            ];
            let dir = e.offset as usize + BLOCK_HEADER_LEN;
            for (k, r) in raw.iter().enumerate() {
                s.raw[k] = s.raw[k].saturating_add(*r);
                if h.stored_len >= DIRECTORY_LEN as u64 {
                    s.stored[k] = s.stored[k].saturating_add(u64_at(&self.map, dir + 8 * k));
                }
            }
        }
        s
    }

    /// Checks the whole log: decodes every block in parallel (payload CRC, contents, node and
    /// pixel ids), checks the per-pixel entry order, recounts pixels, entries and samples and
    /// compares them with the header, checks pixel ranges are disjoint and increasing, pixels
    /// inside the crop window, entries only on complete paths (`C`, scattering events, one
    /// terminator) and every trie node a prefix of one, sample counts within the sample
    /// range's length and (samples mode) sample indices inside it, the sample range within
    /// the samples per pixel, the value counts' relations, and that padding bytes are zero.
    pub fn verify(&self) -> VerifyReport {
        struct Stats {
            pixels: u64,
            entries: u64,
            samples: u64,
            sizes: SegmentSizes,
            first: u32,
            last: u32,
            problems: Vec<LogError>,
        }
        let info = &self.header.info;
        let crop = info.crop;
        let width = info.width.max(1);
        let (s0, s1) = info.sample_range;
        let most_samples = s1.saturating_sub(s0);
        let samples_mode = self.header.mode == LogMode::Samples;
        // Entries belong on complete paths only (C, scattering events, one terminator).
        let (shapes, bad_node) = self.trie.shapes();
        let results = self.par_map_blocks(|i, v| {
            let e = &self.blocks[i];
            let mut problems = Vec::new();
            // Aggregated: node ids strictly increasing per pixel; samples mode: (node,
            // sample) non-decreasing (a path may contribute twice within one sample).
            if let Err(m) = v.check_sorted() {
                problems.push(LogError::inconsistent(m, e.offset).in_block(v.header.index));
            }
            // Node 0 is the root, the empty path: no light arrives along it.
            if let Some(s) = v
                .pixels
                .iter()
                .find(|s| s.len > 0 && v.node(s.start as usize) == NodeId::ROOT.0)
            {
                let (x, y) = s.pixel.xy(width);
                problems.push(
                    LogError::inconsistent(
                        format!(
                            "pixel ({x}, {y}) has an entry on node 0 (the trie's root, an empty \
                             path)"
                        ),
                        e.offset,
                    )
                    .in_block(v.header.index),
                );
            }
            let incomplete = v.pixels.iter().find_map(|s| {
                (s.start as usize..s.start as usize + s.len as usize)
                    .map(|j| v.node(j))
                    .find(|&n| {
                        n != NodeId::ROOT.0
                            && shapes
                                .get(n as usize)
                                .is_some_and(|&sh| sh != SHAPE_COMPLETE)
                    })
                    .map(|n| (s, n))
            });
            if let Some((s, n)) = incomplete {
                let (x, y) = s.pixel.xy(width);
                problems.push(
                    LogError::inconsistent(
                        format!(
                            "pixel ({x}, {y}) has an entry on node {n} ({}), which is not a \
                             complete path (C, scattering events, then one terminator)",
                            self.trie.event_string(NodeId(n)).display(&self.alphabet)
                        ),
                        e.offset,
                    )
                    .in_block(v.header.index),
                );
            }
            if let Some(s) = v.pixels.iter().find(|s| s.samples > most_samples) {
                let (x, y) = s.pixel.xy(width);
                problems.push(
                    LogError::inconsistent(
                        format!(
                            "pixel ({x}, {y}) has {} samples, more than the {most_samples} of \
                             the sample range {s0}..{s1}",
                            s.samples
                        ),
                        e.offset,
                    )
                    .in_block(v.header.index),
                );
            }
            if samples_mode {
                let outside = v.pixels.iter().find_map(|s| {
                    (s.start as usize..s.start as usize + s.len as usize)
                        .map(|j| v.sample(j))
                        .find(|k| !(s0..s1).contains(k))
                        .map(|k| (s, k))
                });
                if let Some((s, k)) = outside {
                    let (x, y) = s.pixel.xy(width);
                    problems.push(
                        LogError::inconsistent(
                            format!(
                                "pixel ({x}, {y}) has an entry of sample index {k}, outside \
                                 the sample range {s0}..{s1}"
                            ),
                            e.offset,
                        )
                        .in_block(v.header.index),
                    );
                }
            }
            if let Some((x0, y0, x1, y1)) = crop {
                if let Some(s) = v.pixels.iter().find(|s| {
                    let (x, y) = s.pixel.xy(width);
                    x < x0 || x >= x1 || y < y0 || y >= y1
                }) {
                    let (x, y) = s.pixel.xy(width);
                    problems.push(
                        LogError::inconsistent(
                            format!(
                                "pixel ({x}, {y}) lies outside the crop window \
                                 ({x0}, {y0})..({x1}, {y1})"
                            ),
                            e.offset,
                        )
                        .in_block(v.header.index),
                    );
                }
            }
            Stats {
                pixels: v.pixels.len() as u64,
                entries: v.header.n_entries,
                samples: v.pixels.iter().map(|s| u64::from(s.samples)).sum(),
                sizes: v.sizes,
                first: v.pixels.first().map_or(0, |s| s.pixel.0),
                last: v.pixels.last().map_or(0, |s| s.pixel.0),
                problems,
            }
        });
        let mut report = VerifyReport {
            blocks_checked: results.len(),
            ..VerifyReport::default()
        };
        let mut all_decoded = true;
        let (mut pixels, mut samples) = (0u64, 0u64);
        let mut prev_last: Option<(usize, u32)> = None;
        for (i, r) in results.into_iter().enumerate() {
            match r {
                Ok(s) => {
                    pixels += s.pixels;
                    samples += s.samples;
                    report.entries += s.entries;
                    for k in 0..SEGMENTS {
                        report.sizes.raw[k] += s.sizes.raw[k];
                        report.sizes.stored[k] += s.sizes.stored[k];
                    }
                    report.problems.extend(s.problems);
                    if let Some((p, last)) = prev_last {
                        if s.first <= last {
                            report.problems.push(
                                LogError::inconsistent(
                                    format!(
                                        "pixels from {} overlap or precede block {p}'s, which \
                                         end at {last}",
                                        s.first
                                    ),
                                    self.blocks[i].offset,
                                )
                                .in_block(self.block_headers[i].index),
                            );
                        }
                    }
                    prev_last = Some((i, s.last));
                }
                Err(e) => {
                    all_decoded = false;
                    report.problems.push(e);
                }
            }
        }
        let c = &self.header.counts;
        let mut whole = Vec::new();
        if all_decoded {
            let mut compare = |what: &str, header: u64, found: u64| {
                if header != found {
                    whole.push(LogError::inconsistent(
                        format!("the header counts {header} {what}, the blocks hold {found}"),
                        HEADER_OFFSET,
                    ));
                }
            };
            compare("pixels", c.pixels, pixels);
            compare("entries", c.entries, report.entries);
            compare("samples", c.samples, samples);
            compare("blocks", c.blocks, self.blocks.len() as u64);
        }
        if c.trie_nodes != self.trie.len() as u64 {
            whole.push(LogError::inconsistent(
                format!(
                    "the header counts {} trie nodes, the trie has {}",
                    c.trie_nodes,
                    self.trie.len()
                ),
                HEADER_OFFSET,
            ));
        }
        let mut counts_bad = |m: String| whole.push(LogError::inconsistent(m, HEADER_OFFSET));
        let terminals = self.trie.terminal_count() as u64;
        if c.distinct_paths != terminals {
            counts_bad(format!(
                "the header counts {} distinct paths, the trie has {terminals} complete paths",
                c.distinct_paths
            ));
        }
        let kept = c.contributions.checked_sub(c.dropped);
        match (self.header.mode, kept) {
            (_, None) => counts_bad(format!(
                "the header counts {} dropped contributions of {}",
                c.dropped, c.contributions
            )),
            (LogMode::Samples, Some(k)) if all_decoded && k != c.entries => counts_bad(format!(
                "samples mode: {} entries, but {} contributions were kept",
                c.entries, k
            )),
            (LogMode::Aggregated, Some(k)) if all_decoded && c.entries > k => counts_bad(format!(
                "{} aggregated entries from only {} kept contributions",
                c.entries, k
            )),
            _ => {}
        }
        let flagged = c.nonfinite.saturating_add(c.negative);
        match self.header.policy {
            ValuePolicy::Keep if c.dropped != 0 => counts_bad(format!(
                "policy Keep, yet {} contributions were dropped",
                c.dropped
            )),
            ValuePolicy::DropAndCount if c.dropped != flagged => counts_bad(format!(
                "policy DropAndCount: {} dropped, but {} non-finite + {} negative",
                c.dropped, c.nonfinite, c.negative
            )),
            _ => {}
        }
        if flagged > c.contributions {
            counts_bad(format!(
                "{} non-finite and {} negative contributions of {}",
                c.nonfinite, c.negative, c.contributions
            ));
        }
        if info.sample_range.0 > info.sample_range.1 {
            counts_bad(format!(
                "sample range {}..{} is reversed",
                info.sample_range.0, info.sample_range.1
            ));
        }
        if info.sample_range.1 > info.spp {
            counts_bad(format!(
                "sample range {}..{} ends beyond the {} samples per pixel",
                info.sample_range.0, info.sample_range.1, info.spp
            ));
        }
        if let Some((n, why)) = bad_node {
            whole.push(LogError::inconsistent(
                format!(
                    "trie node {n} ({}) is no prefix of a complete path: {why}",
                    self.trie.event_string(NodeId(n)).display(&self.alphabet)
                ),
                self.layout.map_or(HEADER_OFFSET, |l| l.trie_offset),
            ));
        }
        if let Some(l) = self.layout {
            for (start, end) in self.padding(&l) {
                if let Some(p) = self.map[start as usize..end as usize]
                    .iter()
                    .position(|&x| x != 0)
                {
                    whole.push(LogError::inconsistent(
                        format!("padding byte at {} is not zero", start + p as u64),
                        start + p as u64,
                    ));
                }
            }
        }
        report.problems.extend(whole);
        for p in &mut report.problems {
            if p.path.is_none() {
                p.path = Some(path_string(&self.path));
            }
        }
        report.problems.sort_by_key(|p| p.offset);
        report.ok = report.problems.is_empty();
        report
    }

    /// The byte ranges that must be zero padding (strictly opened logs).
    fn padding(&self, l: &Layout) -> Vec<(u64, u64)> {
        let mut out = vec![
            (PREAMBLE_LEN as u64, HEADER_OFFSET),
            (l.header_end, l.trie_offset),
            (l.trie_end, l.first_block),
        ];
        for (i, e) in self.blocks.iter().enumerate() {
            let end = e.offset + e.len;
            let next = self.blocks.get(i + 1).map_or(l.index_offset, |n| n.offset);
            out.push((end, next));
        }
        out.push((l.index_end, l.footer_offset));
        out.retain(|&(s, e)| s < e);
        out
    }

    /// The file's size in bytes.
    pub fn file_len(&self) -> u64 {
        self.map.len() as u64
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::event::{Event, EventType, LightId, ObjectId, Scatter};
    use crate::log::block::encode_block;
    use crate::log::format::{BlockCodec, LabelTables, LogCounts, RenderInfo};
    use crate::log::trie::TrieBuilder;

    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn reader_is_send_and_sync() {
        assert_send_sync::<LogReader>();
    }

    struct Built {
        bytes: Vec<u8>,
        block_offsets: Vec<u64>,
        pixels: Vec<Vec<PixelData>>,
    }

    /// Assembles a log by hand from the format primitives: 4 × 3 image, two blocks.
    fn build(codec: BlockCodec, colour: ColourCodec, mode: LogMode) -> Built {
        let tb = TrieBuilder::new();
        let c = tb.child(crate::log::NodeId::ROOT, Event::camera());
        let rd = tb.child(
            c,
            Event {
                object: Some(ObjectId(0)),
                ..Event::new(EventType::Reflect, Scatter::Diffuse)
            },
        );
        tb.child(rd, Event::light(Some(LightId(0))));
        tb.child(c, Event::background());
        let (trie, _) = tb.finish();
        let n_nodes = trie.len() as u32;
        let e = |node: u32, sample: u32, rgb: [f32; 3]| Entry { node, sample, rgb };
        let blocks = vec![
            vec![
                PixelData {
                    pixel: 0,
                    samples: 2,
                    entries: vec![e(3, 0, [0.5, 0.25, 1e-9]), e(4, 1, [1.0, 2.0, -3.0])],
                },
                PixelData {
                    pixel: 2,
                    samples: 2,
                    entries: vec![],
                },
            ],
            vec![PixelData {
                pixel: 7,
                samples: 1,
                entries: vec![e(3, 0, [f32::INFINITY, 1e7, 0.0])],
            }],
        ];
        let header = LogHeader {
            info: RenderInfo {
                width: 4,
                height: 3,
                spp: 2,
                sample_range: (0, 2),
                ..RenderInfo::default()
            },
            labels: LabelTables {
                objects: vec!["floor".into()],
                materials: vec![],
                lights: vec!["key".into()],
            },
            mode,
            colour,
            codec,
            policy: ValuePolicy::Keep,
            counts: LogCounts {
                pixels: 3,
                entries: 3,
                contributions: 3,
                samples: 5,
                trie_nodes: u64::from(n_nodes),
                distinct_paths: 2,
                blocks: 2,
                nonfinite: 1,
                negative: 1,
                dropped: 0,
            },
        };
        let mut out = vec![0u8; 64];
        out[..8].copy_from_slice(&MAGIC);
        out[8..12].copy_from_slice(&VERSION.to_le_bytes());
        let section = |out: &mut Vec<u8>, kind: [u8; 4], raw: &[u8], zstd: bool| {
            let stored = if zstd {
                zstd::bulk::compress(raw, 3).unwrap()
            } else {
                raw.to_vec()
            };
            let f = SectionFrame {
                kind,
                codec: u8::from(zstd),
                stored_len: stored.len() as u64,
                raw_len: raw.len() as u64,
                crc: crc32(&stored),
            };
            let at = out.len() as u64;
            out.extend_from_slice(&f.to_bytes());
            out.extend_from_slice(&stored);
            out.resize(align_up(out.len() as u64) as usize, 0);
            at
        };
        let h = section(&mut out, SECTION_HEADER, &header.encode(), false);
        let t = section(&mut out, SECTION_TRIE, &trie.encode(), true);
        let first = out.len() as u64;
        let mut index = Vec::new();
        let mut block_offsets = Vec::new();
        for (i, px) in blocks.iter().enumerate() {
            let (bytes, _) = encode_block(i as u32, px, mode, colour, codec, n_nodes);
            let at = out.len() as u64;
            block_offsets.push(at);
            index.push(BlockIndexEntry {
                offset: at,
                len: bytes.len() as u64,
                first_pixel: px[0].pixel,
                last_pixel: px.last().unwrap().pixel,
                n_pixels: px.len() as u32,
                n_entries: px.iter().map(|p| p.entries.len() as u64).sum(),
            });
            out.extend_from_slice(&bytes);
            out.resize(align_up(out.len() as u64) as usize, 0);
        }
        let ib = bincode::serde::encode_to_vec(&index, bincode::config::standard()).unwrap();
        let ix = section(&mut out, SECTION_INDEX, &ib, false);
        let footer = Footer {
            header_offset: h,
            trie_offset: t,
            first_block_offset: first,
            index_offset: ix,
            n_blocks: 2,
            file_len: out.len() as u64 + FOOTER_LEN as u64,
        };
        out.extend_from_slice(&footer.to_bytes());
        Built {
            bytes: out,
            block_offsets,
            pixels: blocks,
        }
    }

    fn same_bits(a: &[PixelData], b: &[PixelData]) -> bool {
        crate::log::block::pixels_bit_eq(a, b)
    }

    fn tmp(dir: &str) -> PathBuf {
        std::env::temp_dir().join(format!("pathlog-reader-unit-{dir}-{}", std::process::id()))
    }

    fn write(dir: &str, name: &str, bytes: &[u8]) -> PathBuf {
        let d = tmp(dir);
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn hand_built_logs_read_back_and_verify() {
        for codec in [BlockCodec::Raw, BlockCodec::Zstd(1)] {
            for mode in [LogMode::Aggregated, LogMode::Samples] {
                let built = build(codec, ColourCodec::F32, mode);
                let p = write("rt", &format!("{codec:?}-{mode:?}.plog"), &built.bytes);
                let r = LogReader::open(&p).unwrap();
                assert_eq!(r.blocks().len(), 2);
                for (i, px) in built.pixels.iter().enumerate() {
                    let back = r.block(i).unwrap().to_pixels();
                    let want: Vec<PixelData> = px
                        .iter()
                        .map(|p| PixelData {
                            entries: p
                                .entries
                                .iter()
                                .map(|e| Entry {
                                    sample: if mode == LogMode::Samples {
                                        e.sample
                                    } else {
                                        0
                                    },
                                    ..*e
                                })
                                .collect(),
                            ..p.clone()
                        })
                        .collect();
                    assert!(same_bits(&back, &want), "{codec:?} {mode:?} block {i}");
                }
                let v = r.verify();
                assert!(v.ok, "{:?}", v.problems);
                assert_eq!(v.entries, 3);
                assert_eq!(r.pixel(3, 1).unwrap().unwrap().entries.len(), 1);
                assert_eq!(r.pixel(1, 0).unwrap(), None);
                assert!(r.pixel(4, 0).is_err());
                assert_eq!(r.blocks_for_pixels(0..1), 0..1);
                assert_eq!(r.blocks_for_pixels(3..7), 1..1);
                assert_eq!(r.blocks_for_pixels(3..8), 1..2);
                assert_eq!(r.blocks_for_pixels(0..12), 0..2);
                assert_eq!(r.blocks_for_pixels(8..12), 2..2);
                assert_eq!(r.blocks_for_pixels(5..5), 1..1);
                let sizes = r.segment_sizes();
                assert_eq!(sizes, v.sizes);
                let (s, rep) = LogReader::open_salvage(&p).unwrap();
                assert_eq!(s.blocks(), r.blocks());
                assert_eq!(
                    rep,
                    SalvageReport {
                        intact_blocks: 2,
                        damaged: vec![],
                        footer_ok: true,
                        missing_pixels: 0
                    }
                );
            }
        }
        let _ = std::fs::remove_dir_all(tmp("rt"));
    }

    #[test]
    fn every_flipped_byte_is_caught() {
        let built = build(BlockCodec::Zstd(1), ColourCodec::F16, LogMode::Aggregated);
        let good = &built.bytes;
        for i in 0..good.len() {
            if (12..16).contains(&i) {
                continue; // reserved, ignored by v1 readers
            }
            let mut b = good.clone();
            b[i] ^= 0x10;
            let outcome = LogReader::parse_strict(&b);
            if let Ok((front, blocks, headers, layout)) = outcome {
                // Structure intact: the flip must be in a payload or padding; verify finds it.
                let p = write("flip", "f.plog", &b);
                let r = LogReader::open(&p).unwrap();
                assert_eq!(r.blocks(), &blocks[..]);
                assert_eq!(r.block_headers(), &headers[..]);
                let _ = (front, layout);
                assert!(!r.verify().ok, "flip at {i} not detected");
            }
            // Salvage never panics and never keeps a block whose bytes changed.
            if let Ok((_, kept, _, _)) = LogReader::parse_salvage(&b) {
                for k in kept {
                    let range = k.offset as usize..(k.offset + k.len) as usize;
                    assert!(!range.contains(&i), "salvage kept the flipped block at {i}");
                }
            }
        }
        let _ = std::fs::remove_dir_all(tmp("flip"));
    }

    #[test]
    fn range_crcs_equal_direct_crcs() {
        let bytes: Vec<u8> = (0..3 * PrefixCrcs::STRIDE as u32 + 77)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect();
        let mut crcs = PrefixCrcs::new(&bytes);
        let n = bytes.len();
        for (a, b) in [
            (0, 0),
            (0, n),
            (64, 64),
            (64, 4160),
            (4095, 4097),
            (100, n),
            (8192, n),
        ] {
            assert_eq!(crcs.range(a..b), crc32(&bytes[a..b]), "{a}..{b}");
        }
    }

    #[test]
    fn salvage_of_forged_headers_everywhere_is_linear() {
        // A header at every 64 bytes after the trie, each claiming a payload to the end of
        // the file with a wrong CRC: every one is damaged, and checking each used to hash the
        // rest of the file (quadratic: seconds for a few MB).
        let built = build(BlockCodec::Raw, ColourCodec::F32, LogMode::Aggregated);
        let front_end = built.block_offsets[0] as usize;
        let mut b = built.bytes[..front_end].to_vec();
        let n = 1 << 16;
        let len = front_end + n * 64;
        for k in 0..n {
            let off = front_end + k * 64;
            let h = BlockHeader {
                index: k as u32,
                codec: 0,
                colour: 0,
                mode: 0,
                node_width: 2,
                n_pixels: 1,
                n_entries: 1,
                first_pixel: 0,
                last_pixel: 0,
                stored_len: (len - off - BLOCK_HEADER_LEN) as u64,
                raw_len: 0,
                n_escapes: 0,
                pixel_col_len: 3,
                payload_crc: 0,
            };
            b.extend_from_slice(&h.to_bytes());
        }
        let (_, kept, _, rep) = LogReader::parse_salvage(&b).unwrap();
        assert!(kept.is_empty());
        assert_eq!(rep.damaged.len(), n);
        // The payload CRC of each candidate, as salvage asks for it, costs at most two
        // strides beyond one pass over the file (counted, not timed).
        let mut crcs = PrefixCrcs::new(&b);
        for k in 0..n {
            let off = front_end + k * 64;
            let _ = crcs.range(off + BLOCK_HEADER_LEN..len);
        }
        let bound = len as u64 + (n * 2 * PrefixCrcs::STRIDE) as u64;
        assert!(
            crcs.hashed <= bound,
            "{} bytes hashed for {n} candidates of a {len}-byte file (bound {bound})",
            crcs.hashed
        );
    }

    #[test]
    fn truncation_keeps_the_blocks_before_the_cut() {
        let built = build(BlockCodec::Raw, ColourCodec::F32, LogMode::Aggregated);
        let good = &built.bytes;
        let r = LogReader::parse_strict(good).unwrap();
        let ends: Vec<u64> = r.1.iter().map(|e| e.offset + e.len).collect();
        for cut in 0..good.len() - 1 {
            let b = &good[..cut];
            assert!(LogReader::parse_strict(b).is_err(), "cut at {cut} accepted");
            match LogReader::parse_salvage(b) {
                Ok((_, kept, _, rep)) => {
                    let expect = ends.iter().filter(|&&e| e as usize <= cut).count();
                    assert_eq!(kept, r.1[..expect], "cut at {cut}");
                    assert_eq!(rep.intact_blocks, kept.len());
                    assert!(!rep.footer_ok);
                }
                Err(e) => {
                    assert!(cut < built.block_offsets[0] as usize, "cut at {cut}: {e}");
                }
            }
        }
    }

    #[test]
    fn short_and_foreign_files() {
        // An empty file is no log (the writer renames a log into place with its preamble).
        let e = LogReader::parse_strict(b"").unwrap_err();
        assert_eq!(
            e.kind,
            LogErrorKind::BadMagic {
                what: "log",
                found: Vec::new()
            }
        );
        assert_eq!(e.to_string(), "not a pathlog log (the file is empty)");
        let e = LogReader::parse_strict(b"GIF89a......").unwrap_err();
        assert!(e.kind.is_wrong_file(), "{e}");
        // What the file starts with, without a byte position.
        assert_eq!(
            e.to_string(),
            "not a pathlog log (file starts with \"GIF89a..\")"
        );
        let e = LogReader::parse_strict(b"v/1\x01\x02\0\0\0channels").unwrap_err();
        assert_eq!(
            e.to_string(),
            "not a pathlog log (file starts with 76 2f 31 01 02 00 00 00: an OpenEXR image)"
        );
        // A log cut inside its preamble is a truncated log, not a foreign file.
        let e = LogReader::parse_strict(b"PATHL").unwrap_err();
        assert!(matches!(e.kind, LogErrorKind::Truncated { .. }), "{e}");
        let mut b = build(BlockCodec::Raw, ColourCodec::F32, LogMode::Aggregated).bytes;
        b[8] = 2;
        assert_eq!(
            LogReader::parse_strict(&b).unwrap_err().kind,
            LogErrorKind::UnknownVersion(2)
        );
        let e = LogReader::open("/nonexistent/x.plog").unwrap_err();
        assert!(matches!(e.kind, LogErrorKind::Io(_)));
        assert_eq!(e.path.as_deref(), Some("/nonexistent/x.plog"));
    }

    #[test]
    fn forged_string_lengths_are_bounded() {
        // A header claiming a 1 GB scene path inside a few bytes is an error, not an
        // allocation.
        let mut bytes = Vec::new();
        bincode::serde::encode_into_std_write(
            (1u32, 1u32, 1u32, (0u32, 1u32), 1_000_000_000u64),
            &mut bytes,
            bincode::config::standard(),
        )
        .unwrap();
        bytes.extend_from_slice(&[b'a'; 64]);
        let r: Result<(LogHeader, usize), _> = decode_limited(&bytes);
        assert!(r.is_err());
        assert!(check_header_lengths(&bytes).is_err());
    }

    #[test]
    fn the_header_walk_knows_every_field() {
        let mut h = build(BlockCodec::Raw, ColourCodec::F32, LogMode::Aggregated).bytes;
        h.clear();
        let header = LogHeader {
            info: RenderInfo {
                width: 300,
                height: 70_000,
                spp: 1 << 20,
                sample_range: (5, 1 << 20),
                scene_path: "a".repeat(300),
                scene_hash: "ff".into(),
                max_depth: -1,
                seed: u64::MAX,
                filter: "gaussian".into(),
                crop: Some((1, 2, 300, 70_000)),
                extra: [
                    ("k".to_string(), "v".repeat(260)),
                    ("z".into(), String::new()),
                ]
                .into_iter()
                .collect(),
                software: "x".into(),
            },
            labels: LabelTables {
                objects: (0..300).map(|i| format!("o{i}")).collect(),
                materials: vec![String::new()],
                lights: vec!["key".into()],
            },
            mode: LogMode::Samples,
            colour: ColourCodec::F16,
            codec: BlockCodec::Zstd(-5),
            policy: ValuePolicy::DropAndCount,
            counts: LogCounts::default(),
        };
        let bytes = header.encode();
        check_header_lengths(&bytes).unwrap();
        assert_eq!(decode_limited::<LogHeader>(&bytes).unwrap().0, header);
        // Every prefix is either fine for the walk or a decoder error, never a wrong
        // length claim (a cut string's length is a claim past the end: rejected).
        for cut in 0..bytes.len() {
            let _ = check_header_lengths(&bytes[..cut]);
            assert!(decode_limited::<LogHeader>(&bytes[..cut]).is_err());
        }
        // The object table's length forged: the walk rejects it before serde preallocates.
        // After the software string "x": the object count, varint 300.
        let at = bytes
            .windows(5)
            .position(|w| w == [1, b'x', 251, 44, 1])
            .unwrap()
            + 2;
        let mut forged = bytes.clone();
        forged[at..at + 3].copy_from_slice(&[251, 0xff, 0xff]);
        let e = check_header_lengths(&forged).unwrap_err();
        assert!(e.contains("object labels"), "{e}");
    }
}
