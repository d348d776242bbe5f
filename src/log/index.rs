//! The path-space index: a sidecar file (`<log>.pidx`) holding, per pixel, the log's entries
//! summed by *key*, so that an expression decided at a shallow prefix is evaluated from a few
//! sums per pixel instead of every entry (`docs/log-format.md` §10).
//!
//! A node's key is (its ancestor at depth `min(depth of its parent, D)`, its own event): a
//! path of at most `D + 1` events keeps a key of its own, a longer one is merged with every
//! path that shares its first `D` events and its last event (the terminator: `L` with its
//! light, `O`, `B`). The keys are a pure function of the trie and `D`, so the evaluator
//! recomputes them and only the sums are stored. An expression whose match is the same for
//! every node of a key (it is "decided" there — the usual case: `C<RD>L` is decided after two
//! events, `C<RD>.*L` after the first and the terminator) is evaluated from the key's sum;
//! pixels with a key where it is not decided are evaluated from the log's own entries.
//!
//! Cost: building reads the log once; the index is usually a fraction of the log (one record
//! per key and pixel instead of one per path and pixel), and its size does not grow with the
//! samples once every common prefix has been seen.
//!
//! The file reuses the log's structures: a preamble with its own magic, a header section
//! (bincode [`IndexHeader`]), one block per log block with the same pixels (the block format
//! of §4, samples mode: the `u32` column holds how many log entries a record sums), the block
//! index section and the log's footer layout.

use std::fs::OpenOptions;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::event::Event;
use crate::log::block::{BlockView, Entry, PixelData, encode_block};
use crate::log::error::{LogError, LogErrorKind};
use crate::log::format::{
    ALIGN, BLOCK_HEADER_LEN, BlockCodec, BlockHeader, BlockIndexEntry, ColourCodec, FOOTER_LEN,
    Footer, LogMode, PREAMBLE_LEN, SECTION_INDEX, align_up, crc32, u32_at,
};
use crate::log::reader::{LogReader, decode_index, decode_limited, map_file, read_section};
use crate::log::trie::PathTrie;
use crate::log::writer::Out;
use crate::tempfile::Temporary;

/// The first 8 bytes of an index file.
pub const INDEX_MAGIC: [u8; 8] = *b"PLOGIDX\0";
/// The index format version this code writes and reads.
pub const INDEX_VERSION: u32 = 1;
/// The header section's kind.
pub const SECTION_INDEX_HEADER: [u8; 4] = *b"PXHD";
/// The default prefix depth `D` (events from the root, the camera's included).
pub const DEFAULT_DEPTH: u32 = 2;
/// The deepest prefix depth accepted.
pub const MAX_DEPTH: u32 = 64;
/// Offset of the header section.
const HEADER_OFFSET: u64 = ALIGN;
/// Log blocks indexed per parallel batch (bounds the memory of [`build_index`]).
const BATCH: usize = 64;

/// The index file of `log`: the log's path with `.pidx` appended.
pub fn sidecar_path(log: &Path) -> PathBuf {
    let mut s = log.as_os_str().to_os_string();
    s.push(".pidx");
    PathBuf::from(s)
}

/// The key of every trie node for a prefix depth.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndexKeys {
    of_node: Vec<u32>,
    count: u32,
    depth: u32,
}

impl IndexKeys {
    /// Keys of `trie`'s nodes for prefix depth `depth` (the root is key 0; keys are numbered
    /// in the preorder of their first node).
    pub fn new(trie: &PathTrie, depth: u32) -> IndexKeys {
        let events = trie.events();
        if events.par_iter().all(|e| pack(e).is_some()) {
            // Every event packs (checked above), so `0` is never used.
            Self::with_events(trie, depth, |i| pack(&events[i]).unwrap_or(0))
        } else {
            // Label ids too large to pack: the events themselves as map keys.
            Self::with_events(trie, depth, |i| events[i])
        }
    }

    /// [`IndexKeys::new`] with `event(i)` standing for node `i`'s event (equal exactly when
    /// the events are).
    fn with_events<E: std::hash::Hash + Eq>(
        trie: &PathTrie,
        depth: u32,
        event: impl Fn(usize) -> E,
    ) -> IndexKeys {
        let parents = trie.parents();
        let n = trie.len();
        let mut node_depth = vec![0u32; n];
        // Ancestor-or-self of each node at depth ≤ `depth`.
        let mut cut = vec![0u32; n];
        let mut of_node = vec![0u32; n];
        let mut ids: rustc_hash::FxHashMap<(u32, bool, E), u32> = rustc_hash::FxHashMap::default();
        let mut count = 1u32;
        for i in 1..n {
            let p = parents[i] as usize;
            if p >= i {
                // A trie that broke preorder failed validation when the log was opened.
                continue;
            }
            node_depth[i] = node_depth[p] + 1;
            cut[i] = if node_depth[i] <= depth {
                i as u32
            } else {
                cut[p]
            };
            // Paths whose parent is within the prefix depth keep a key of their own.
            let key = (cut[p], cut[p] as usize != p, event(i));
            of_node[i] = *ids.entry(key).or_insert_with(|| {
                count += 1;
                count - 1
            });
        }
        IndexKeys {
            of_node,
            count,
            depth,
        }
    }

    /// The key of node `n` (0 outside the trie).
    pub fn key(&self, n: u32) -> u32 {
        self.of_node.get(n as usize).copied().unwrap_or(0)
    }

    /// The key of every node.
    pub fn of_nodes(&self) -> &[u32] {
        &self.of_node
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.count as usize
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The prefix depth.
    pub fn depth(&self) -> u32 {
        self.depth
    }

    /// CRC of the key column (little-endian u32 per node).
    fn crc(&self) -> u32 {
        if cfg!(target_endian = "little") {
            return crc32fast::hash(bytemuck::cast_slice(&self.of_node));
        }
        let mut h = crc32fast::Hasher::new();
        for k in &self.of_node {
            h.update(&k.to_le_bytes());
        }
        h.finalize()
    }
}

/// An event as one number, if its label ids allow: type and scattering in the low byte,
/// then each label as `id + 1` (0 for none) in 30 bits, so distinct events give distinct
/// numbers. `None` for an id of 2^30 - 1 or more (label tables are far smaller).
fn pack(e: &Event) -> Option<u128> {
    let mut x = u128::from((e.ty as u8) << 3 | e.scatter as u8);
    let labels = [
        e.object.map(|o| o.0),
        e.material.map(|m| m.0),
        e.lobe.map(|m| m.0),
        e.light.map(|l| l.0),
    ];
    for (k, v) in labels.into_iter().enumerate() {
        let slot = match v {
            None => 0,
            Some(id) if id < (1 << 30) - 1 => id + 1,
            Some(_) => return None,
        };
        x |= u128::from(slot) << (8 + 30 * k);
    }
    Some(x)
}

/// The index's header.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct IndexHeader {
    /// The indexed log's length in bytes.
    pub log_file_len: u64,
    /// [`log_identity`] of the indexed log.
    pub log_identity: u32,
    /// Prefix depth `D`.
    pub depth: u32,
    /// Number of keys (recomputed and compared on open).
    pub keys: u32,
    /// CRC of the key column (recomputed and compared on open).
    pub keys_crc: u32,
    /// Pixels, records, log entries summed into records (finite ones), non-finite entries
    /// (kept as records of their own).
    pub pixels: u64,
    pub records: u64,
    pub entries: u64,
    pub nonfinite: u64,
    /// The writer, e.g. "pathlog 0.1.0".
    pub software: String,
}

impl IndexHeader {
    /// See [`IndexReader::is_useful`].
    pub fn is_useful(&self) -> bool {
        self.records.saturating_mul(4) <= self.entries + self.nonfinite
    }

    fn encode(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard())
            .expect("an index header always encodes")
    }
}

/// A checksum of what identifies a log: its header, trie size and every block header (each
/// with its payload's CRC). Computed from what [`LogReader::open`] already read.
pub fn log_identity(reader: &LogReader) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&reader.header().encode());
    h.update(&(reader.trie().len() as u64).to_le_bytes());
    h.update(&reader.file_len().to_le_bytes());
    for b in reader.block_headers() {
        h.update(&b.to_bytes());
    }
    h.finalize()
}

/// What [`build_index`] wrote.
#[derive(Debug, Clone)]
pub struct IndexSummary {
    pub path: PathBuf,
    pub header: IndexHeader,
    pub file_len: u64,
}

/// An encoded index block and its counts: pixels, records, finite and non-finite entries.
type EncodedBlock = (Vec<u8>, [u64; 4]);

/// Records of one log block, and its counts (records, finite entries, non-finite entries).
fn index_pixels(view: &BlockView<'_>, keys: &IndexKeys) -> (Vec<PixelData>, [u64; 3]) {
    let colours = view.colours_f32();
    let mut out = Vec::with_capacity(view.pixels.len());
    let mut counts = [0u64; 3];
    let mut order: Vec<(u32, u32)> = Vec::new();
    for span in &view.pixels {
        let (s, e) = (span.start as usize, (span.start + span.len) as usize);
        order.clear();
        order.extend((s..e).map(|i| (keys.key(view.node(i)), i as u32)));
        order.sort_unstable();
        let mut entries: Vec<Entry> = Vec::new();
        let mut g = 0;
        while g < order.len() {
            let key = order[g].0;
            let mut h = g;
            while h < order.len() && order[h].0 == key {
                h += 1;
            }
            let group = &order[g..h];
            let finite = |i: u32| colours[i as usize].iter().all(|v| v.is_finite());
            let mut sum = [0.0f64; 3];
            let mut n = 0u32;
            for &(_, i) in group {
                if finite(i) {
                    for (a, v) in sum.iter_mut().zip(colours[i as usize]) {
                        *a += f64::from(v);
                    }
                    n += 1;
                }
            }
            let rgb = sum.map(|v| v as f32);
            if n > 0 && rgb.iter().all(|v| v.is_finite()) {
                entries.push(Entry {
                    node: key,
                    sample: n,
                    rgb,
                });
                counts[1] += u64::from(n);
            } else if n > 0 {
                // The f32 sum overflows: keep the entries one by one (each is finite), so the
                // evaluator's f64 sum sees exactly what it would see in the log.
                for &(_, i) in group.iter().filter(|&&(_, i)| finite(i)) {
                    entries.push(Entry {
                        node: key,
                        sample: 1,
                        rgb: colours[i as usize],
                    });
                    counts[1] += 1;
                }
            }
            // Non-finite entries stay records of their own, so evaluation skips and counts
            // them as it does in the log.
            for &(_, i) in group.iter().filter(|&&(_, i)| !finite(i)) {
                entries.push(Entry {
                    node: key,
                    sample: 1,
                    rgb: colours[i as usize],
                });
                counts[2] += 1;
            }
            g = h;
        }
        entries.sort_by_key(|e| (e.node, e.sample));
        counts[0] += entries.len() as u64;
        out.push(PixelData {
            pixel: span.pixel.0,
            samples: span.samples,
            entries,
        });
    }
    (out, counts)
}

/// Builds the index of `reader`'s log at prefix depth `depth` and writes it to `path`
/// (under a temporary name, see [`crate::tempfile`], fsynced, then renamed). `progress` is
/// called with the number of log blocks done.
///
/// # Errors
/// A log block that fails to decode (naming it), I/O errors, a depth above [`MAX_DEPTH`], a
/// salvaged reader (an index describes a whole log).
pub fn build_index(
    reader: &LogReader,
    depth: u32,
    path: &Path,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<IndexSummary, LogError> {
    let shown = path.display().to_string();
    if depth == 0 || depth > MAX_DEPTH {
        return Err(LogError::usage(format!(
            "index depth {depth} is outside 1..={MAX_DEPTH}"
        )));
    }
    if reader.is_salvaged() {
        return Err(LogError::usage(
            "a salvaged log cannot be indexed (the index describes a whole log)",
        )
        .with_path(reader.path().display().to_string()));
    }
    let keys = IndexKeys::new(reader.trie(), depth);
    let n_keys = keys.len() as u32;
    // Removed on every early return (dropped), and by a signal handler's `remove_all`.
    let (tmp, file) = Temporary::create(path, "tmp", OpenOptions::new().write(true))
        .map_err(|e| LogError::io(&e, 0).with_path(shown.clone()))?;
    let tmp_shown = tmp.path().display().to_string();
    let mut out = Out {
        w: BufWriter::with_capacity(1 << 20, file),
        pos: 0,
        path: tmp.path(),
    };
    let mut preamble = [0u8; PREAMBLE_LEN];
    preamble[0..8].copy_from_slice(&INDEX_MAGIC);
    preamble[8..12].copy_from_slice(&INDEX_VERSION.to_le_bytes());
    out.write(&preamble)?;
    out.pad()?;
    // The header's counts are known only at the end: reserve its section at a fixed size
    // (a varint-encoded header is at most this long) and rewrite it then.
    let mut header = IndexHeader {
        log_file_len: reader.file_len(),
        log_identity: log_identity(reader),
        depth,
        keys: n_keys,
        keys_crc: keys.crc(),
        pixels: 0,
        records: 0,
        entries: 0,
        nonfinite: 0,
        software: format!("pathlog {}", env!("CARGO_PKG_VERSION")),
    };
    const HEADER_ROOM: usize = 192;
    let reserved = vec![0u8; HEADER_ROOM];
    out.section(SECTION_INDEX_HEADER, 0, &reserved, HEADER_ROOM)?;

    let n_blocks = reader.blocks().len();
    let done = std::sync::atomic::AtomicU64::new(0);
    let mut index: Vec<BlockIndexEntry> = Vec::with_capacity(n_blocks);
    for start in (0..n_blocks).step_by(BATCH) {
        let encoded: Vec<Result<EncodedBlock, LogError>> = (start..(start + BATCH).min(n_blocks))
            .into_par_iter()
            .map(|b| {
                let view = reader.block(b)?;
                let (pixels, c) = index_pixels(&view, &keys);
                let (bytes, _) = encode_block(
                    b as u32,
                    &pixels,
                    LogMode::Samples,
                    ColourCodec::F32,
                    BlockCodec::Raw,
                    n_keys,
                );
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(d);
                Ok((bytes, [pixels.len() as u64, c[0], c[1], c[2]]))
            })
            .collect();
        for r in encoded {
            let (bytes, c) = r?;
            let h = BlockHeader::from_bytes(&bytes, out.pos)?;
            index.push(BlockIndexEntry {
                offset: out.pos,
                len: bytes.len() as u64,
                first_pixel: h.first_pixel,
                last_pixel: h.last_pixel,
                n_pixels: h.n_pixels,
                n_entries: h.n_entries,
            });
            out.write(&bytes)?;
            out.pad()?;
            header.pixels += c[0];
            header.records += c[1];
            header.entries += c[2];
            header.nonfinite += c[3];
        }
    }
    let first_block_offset = index.first().map_or(out.pos, |b| b.offset);
    let index_bytes = bincode::serde::encode_to_vec(&index, bincode::config::standard())
        .expect("a block index always encodes");
    let index_offset = out.section(SECTION_INDEX, 0, &index_bytes, index_bytes.len())?;
    let footer = Footer {
        header_offset: HEADER_OFFSET,
        trie_offset: 0,
        first_block_offset,
        index_offset,
        n_blocks: index.len() as u64,
        file_len: out.pos + FOOTER_LEN as u64,
    };
    out.write(&footer.to_bytes())?;
    let file_len = out.pos;
    let pos = out.pos;
    let mut file = out
        .w
        .into_inner()
        .map_err(|e| LogError::io(e.error(), pos).with_path(tmp_shown.clone()))?;
    // The real header, padded with zeros to the reserved size (bincode ignores nothing, so
    // the frame records its true length and the padding is covered by the alignment).
    let hb = header.encode();
    if hb.len() > HEADER_ROOM {
        return Err(LogError::usage(format!(
            "index header needs {} bytes, {HEADER_ROOM} reserved (a pathlog bug)",
            hb.len()
        )));
    }
    {
        use std::io::{Seek, SeekFrom, Write};
        let frame = crate::log::format::SectionFrame {
            kind: SECTION_INDEX_HEADER,
            codec: 0,
            stored_len: hb.len() as u64,
            raw_len: hb.len() as u64,
            crc: crc32(&hb),
        };
        let mut sec = frame.to_bytes().to_vec();
        sec.extend_from_slice(&hb);
        sec.resize(crate::log::format::FRAME_LEN + HEADER_ROOM, 0);
        file.seek(SeekFrom::Start(HEADER_OFFSET))
            .and_then(|_| file.write_all(&sec))
            .map_err(|e| LogError::io(&e, HEADER_OFFSET).with_path(tmp_shown.clone()))?;
    }
    file.sync_all()
        .map_err(|e| LogError::io(&e, pos).with_path(tmp_shown.clone()))?;
    drop(file);
    tmp.persist(path)
        .map_err(|e| LogError::io(&e, 0).with_path(shown))?;
    Ok(IndexSummary {
        path: path.to_path_buf(),
        header,
        file_len,
    })
}

/// An index file opened for reading, checked against its log.
pub struct IndexReader {
    map: Mmap,
    path: PathBuf,
    header: IndexHeader,
    keys: IndexKeys,
    blocks: Vec<BlockIndexEntry>,
    /// The byte ranges between the structures, which must be zero (checked by `verify`).
    padding: Vec<(u64, u64)>,
}

impl std::fmt::Debug for IndexReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IndexReader")
            .field("path", &self.path)
            .field("header", &self.header)
            .field("blocks", &self.blocks.len())
            .finish()
    }
}

impl IndexReader {
    /// Opens the index at `path` for `log`: checks the preamble, footer, header and index
    /// sections (with their CRCs), that it was built for this very log
    /// ([`LogErrorKind::StaleIndex`] otherwise), that the keys recomputed from the log's trie
    /// are the ones it was built with, and every block header against the log's block of
    /// the same position (same pixels). Block payloads are checked when decoded.
    pub fn open(path: impl AsRef<Path>, log: &LogReader) -> Result<IndexReader, LogError> {
        let path = path.as_ref();
        let ps = path.display().to_string();
        let map = map_file(path).map_err(|e| e.with_path(ps.clone()))?;
        let (header, keys, blocks, padding) =
            Self::parse(&map, log).map_err(|e| e.with_path(ps))?;
        Ok(IndexReader {
            map,
            path: path.to_path_buf(),
            header,
            keys,
            blocks,
            padding,
        })
    }

    #[allow(clippy::type_complexity)]
    fn parse(
        b: &[u8],
        log: &LogReader,
    ) -> Result<
        (
            IndexHeader,
            IndexKeys,
            Vec<BlockIndexEntry>,
            Vec<(u64, u64)>,
        ),
        LogError,
    > {
        let n = b.len().min(8);
        if n == 0 || b[..n] != INDEX_MAGIC[..n] {
            return Err(LogError::new(
                LogErrorKind::BadMagic {
                    what: "index",
                    found: b[..n].to_vec(),
                },
                0,
            ));
        }
        let min = ALIGN + FOOTER_LEN as u64;
        if (b.len() as u64) < min {
            return Err(LogError::new(
                LogErrorKind::Truncated {
                    needed: min,
                    available: b.len() as u64,
                },
                0,
            ));
        }
        let version = u32_at(b, 8);
        if version != INDEX_VERSION {
            return Err(LogError::new(LogErrorKind::UnknownVersion(version), 0));
        }
        let len = b.len() as u64;
        let footer_offset = len - FOOTER_LEN as u64;
        let footer = Footer::from_bytes(&b[footer_offset as usize..], footer_offset)?;
        let bad = |m: String, at: u64| LogError::inconsistent(m, at);
        if footer.file_len != len || footer.header_offset != HEADER_OFFSET {
            return Err(bad(
                format!(
                    "the footer says {} bytes with the header at {}; the file has {len}",
                    footer.file_len, footer.header_offset
                ),
                footer_offset,
            ));
        }
        let (hb, header_end) = read_section(
            b,
            HEADER_OFFSET,
            footer_offset,
            SECTION_INDEX_HEADER,
            "index header",
        )?;
        let (header, used): (IndexHeader, usize) = decode_limited(&hb)
            .map_err(|e| LogError::new(LogErrorKind::Header(e.to_string()), HEADER_OFFSET))?;
        if used != hb.len() {
            return Err(bad(
                "trailing bytes after the index header".into(),
                HEADER_OFFSET,
            ));
        }
        let stale = |m: String| LogError::new(LogErrorKind::StaleIndex(m), HEADER_OFFSET);
        let identity = log_identity(log);
        if header.log_file_len != log.file_len() || header.log_identity != identity {
            return Err(stale(format!(
                "built for a log of {} bytes (identity {:08x}), not this one of {} bytes \
                 ({:08x}); rebuild it with `pathlog index {}`",
                header.log_file_len,
                header.log_identity,
                log.file_len(),
                identity,
                log.path().display()
            )));
        }
        if header.depth == 0 || header.depth > MAX_DEPTH {
            return Err(bad(
                format!("prefix depth {} outside 1..={MAX_DEPTH}", header.depth),
                HEADER_OFFSET,
            ));
        }
        let keys = IndexKeys::new(log.trie(), header.depth);
        if keys.len() as u32 != header.keys || keys.crc() != header.keys_crc {
            return Err(stale(format!(
                "its {} keys differ from the {} this pathlog computes from the log's trie at \
                 depth {} (built by {})",
                header.keys,
                keys.len(),
                header.depth,
                header.software
            )));
        }
        let (ib, index_end) = read_section(
            b,
            footer.index_offset,
            footer_offset,
            SECTION_INDEX,
            "index",
        )?;
        let blocks = decode_index(&ib, footer.index_offset)?;
        if blocks.len() != log.blocks().len() || blocks.len() as u64 != footer.n_blocks {
            return Err(bad(
                format!(
                    "{} blocks (footer: {}), the log has {}",
                    blocks.len(),
                    footer.n_blocks,
                    log.blocks().len()
                ),
                footer.index_offset,
            ));
        }
        let mut prev_end = HEADER_OFFSET;
        // The header's reserved bytes after its end, then the padding after each block.
        let mut padding = vec![(PREAMBLE_LEN as u64, HEADER_OFFSET)];
        let mut gap_from = header_end;
        for (i, (e, l)) in blocks.iter().zip(log.blocks()).enumerate() {
            let end = e.offset.checked_add(e.len);
            if !e.offset.is_multiple_of(ALIGN)
                || e.offset < prev_end
                || end.is_none_or(|x| x > footer.index_offset)
                || e.len < BLOCK_HEADER_LEN as u64
            {
                return Err(bad(
                    format!(
                        "block {i}: offset {} / length {} out of place",
                        e.offset, e.len
                    ),
                    footer.index_offset,
                ));
            }
            let h = BlockHeader::from_bytes(&b[e.offset as usize..], e.offset)?;
            if h.index as usize != i
                || h.first_pixel != l.first_pixel
                || h.last_pixel != l.last_pixel
                || h.n_pixels != l.n_pixels
                || h.first_pixel != e.first_pixel
                || h.last_pixel != e.last_pixel
                || h.n_entries != e.n_entries
                || BLOCK_HEADER_LEN as u64 + h.stored_len != e.len
                || h.mode != 1
                || h.colour != 0
            {
                return Err(bad(
                    format!(
                        "block {i}: its header does not match its index entry or the log's \
                         block (pixels {}..={})",
                        l.first_pixel, l.last_pixel
                    ),
                    e.offset,
                ));
            }
            prev_end = align_up(e.offset + e.len);
            padding.push((gap_from, e.offset));
            gap_from = e.offset + e.len;
        }
        padding.push((gap_from, footer.index_offset));
        padding.push((index_end, footer_offset));
        padding.retain(|&(start, end)| start < end);
        Ok((header, keys, blocks, padding))
    }

    pub fn header(&self) -> &IndexHeader {
        &self.header
    }

    /// Whether reading this index is expected to be faster than the log: it holds at most a
    /// quarter as many records as the log has entries. (Measured: a render of the Cornell box
    /// has 0.08 records per entry and evaluates 1.7–2.5× faster from its index; a synthetic
    /// log whose pixels start their paths with many different events, 0.48 per entry, was
    /// slower from its index than from the log.)
    pub fn is_useful(&self) -> bool {
        self.header.is_useful()
    }

    pub fn keys(&self) -> &IndexKeys {
        &self.keys
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn file_len(&self) -> u64 {
        self.map.len() as u64
    }

    pub fn blocks(&self) -> &[BlockIndexEntry] {
        &self.blocks
    }

    /// Checks every block completely, in parallel, against the log: payload CRC, contents,
    /// records sorted by key, and per pixel the same pixel id and sample count as the log's
    /// and records summing exactly the log's entry count; and that the padding between the
    /// structures is zero. Returns the problems found (empty: intact), each naming the index
    /// file, block and offset, in file order.
    pub fn verify(&self, log: &LogReader) -> Vec<LogError> {
        let ps = self.path.display().to_string();
        let mut padding_problems = Vec::new();
        for &(start, end) in &self.padding {
            if let Some(p) = self.map[start as usize..end as usize]
                .iter()
                .position(|&x| x != 0)
            {
                let at = start + p as u64;
                padding_problems.push(
                    LogError::inconsistent(format!("padding byte at {at} is not zero"), at)
                        .with_path(ps.clone()),
                );
            }
        }
        let results: Vec<Vec<LogError>> = (0..self.blocks.len())
            .into_par_iter()
            .map(|b| {
                let iv = match self.block(b) {
                    Ok(v) => v,
                    Err(e) => return vec![e],
                };
                let at = self.blocks[b].offset;
                let bad = |m: String| {
                    LogError::inconsistent(m, at)
                        .in_block(b as u32)
                        .with_path(ps.clone())
                };
                let mut problems = Vec::new();
                if let Err(m) = iv.check_sorted() {
                    problems.push(bad(m));
                }
                let lv = match log.block(b) {
                    Ok(v) => v,
                    // The log's own damage is reported by the log's verification.
                    Err(_) => return problems,
                };
                if iv.pixels.len() != lv.pixels.len() {
                    problems.push(bad(format!(
                        "{} pixels, the log's block has {}",
                        iv.pixels.len(),
                        lv.pixels.len()
                    )));
                    return problems;
                }
                for (p, q) in iv.pixels.iter().zip(&lv.pixels) {
                    let counted: u64 = (p.start..p.start + p.len)
                        .map(|i| u64::from(iv.sample(i as usize)))
                        .sum();
                    if p.pixel != q.pixel || p.samples != q.samples || counted != u64::from(q.len) {
                        problems.push(bad(format!(
                            "pixel {}: {} samples and {counted} entries, the log has pixel {} \
                             with {} samples and {} entries",
                            p.pixel.0, p.samples, q.pixel.0, q.samples, q.len
                        )));
                        break;
                    }
                }
                problems
            })
            .collect();
        let mut problems: Vec<LogError> = results.into_iter().flatten().collect();
        problems.extend(padding_problems);
        problems.sort_by_key(|p| p.offset);
        problems
    }

    /// Decodes block `i` (the log's block `i`, summed by key) and checks its payload CRC.
    pub fn block(&self, i: usize) -> Result<BlockView<'_>, LogError> {
        let ps = || self.path.display().to_string();
        let Some(e) = self.blocks.get(i) else {
            return Err(LogError::usage(format!(
                "index block {i} does not exist (the index has {})",
                self.blocks.len()
            ))
            .with_path(ps()));
        };
        let bytes = &self.map[e.offset as usize..(e.offset + e.len) as usize];
        BlockView::decode(
            bytes,
            e.offset,
            e.last_pixel.saturating_add(1),
            self.header.keys,
        )
        .map_err(|err| err.with_path(ps()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::event::{Event, EventType, Scatter};
    use crate::log::trie::TrieBuilder;

    fn ev(ty: EventType, s: Scatter) -> Event {
        Event::new(ty, s)
    }

    #[test]
    fn keys_merge_deep_paths_by_prefix_and_last_event() {
        let t = TrieBuilder::new();
        let c = ev(EventType::Camera, Scatter::None);
        let rd = ev(EventType::Reflect, Scatter::Diffuse);
        let rs = ev(EventType::Reflect, Scatter::Singular);
        let l = ev(EventType::Light, Scatter::None);
        let b = Event::background();
        let paths = [
            vec![c, l],
            vec![c, rd, l],
            vec![c, rd, rd, l],
            vec![c, rd, rd, rd, l],
            vec![c, rd, rs, rd, l],
            vec![c, rd, rs, rd, b],
        ];
        for p in &paths {
            t.path(p);
        }
        let (trie, _) = t.finish();
        let keys = IndexKeys::new(&trie, 2);
        let node = |p: &[Event]| -> u32 {
            (1..trie.len() as u32)
                .find(|&n| trie.event_string(crate::log::NodeId(n)).0 == p)
                .expect("path in trie")
        };
        let k = |p: &[Event]| keys.key(node(p));
        // Short paths keep their own keys.
        assert_ne!(k(&paths[0]), k(&paths[1]));
        assert_ne!(k(&paths[1]), k(&paths[2]));
        // C RD RD RD L and C RD RS RD L share C RD and the terminator: merged.
        assert_eq!(k(&paths[3]), k(&paths[4]));
        assert_eq!(k(&paths[2]), k(&paths[3]));
        // A different terminator keeps them apart.
        assert_ne!(k(&paths[4]), k(&paths[5]));
        // Depth 8: every node its own key.
        let all = IndexKeys::new(&trie, 8);
        assert_eq!(all.len(), trie.len());
    }

    /// Packed events key the map exactly as the events do; labels too large to pack use the
    /// events themselves, with the same keys.
    #[test]
    fn packed_events_give_the_same_keys() {
        use crate::event::{LightId, MaterialId, ObjectId};
        // One trie of small label ids (packed), one with ids too large to pack (fallback).
        for big in [false, true] {
            let t = TrieBuilder::new();
            let c = Event::camera();
            let mut n = 0u32;
            for o in 0..6u32 {
                for m in 0..3u32 {
                    let object = if big && o == 5 { u32::MAX - 1 } else { o };
                    let hit = Event {
                        object: Some(ObjectId(object)),
                        material: Some(MaterialId(m)),
                        ..ev(EventType::Reflect, Scatter::Diffuse)
                    };
                    let light = Event::light(Some(LightId(n % 4)));
                    t.path(&[c, hit, light]);
                    t.path(&[c, hit, hit, ev(EventType::Reflect, Scatter::Glossy), light]);
                    n += 1;
                }
            }
            let (trie, _) = t.finish();
            assert_eq!(trie.events().iter().any(|e| pack(e).is_none()), big);
            for depth in [1, 2, 3] {
                let reference = IndexKeys::with_events(&trie, depth, |i| trie.events()[i]);
                let keys = IndexKeys::new(&trie, depth);
                assert_eq!(keys.of_nodes(), reference.of_nodes(), "depth {depth}");
                assert_eq!(keys.len(), reference.len());
                assert!(keys.len() > 10);
            }
            // Distinct events, distinct packings.
            let small: Vec<&Event> = trie.events().iter().filter(|e| pack(e).is_some()).collect();
            for a in &small {
                for b in &small {
                    assert_eq!(a == b, pack(a) == pack(b));
                }
            }
        }
    }
}
