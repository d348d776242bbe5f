//! Writing a log: [`LogWriter`], the API a renderer writes through — the bundled tracer and
//! any third-party renderer alike.
//!
//! # How a renderer uses it
//!
//! 1. Build the label tables (an [`Alphabet`]: object, material and light names) and the
//!    [`RenderInfo`], then [`LogWriter::create`] the log.
//!    A [`NodeId`] is only meaningful for the writer whose trie made it: **never keep node
//!    ids from one writer for the next** — an id cached from a previous writer is usually
//!    a valid id of the new one too, for another path, and nothing can tell them apart.
//! 2. While tracing, extend each path one event at a time with
//!    [`writer.trie().child(parent, event)`](TrieBuilder::child), starting from
//!    [`NodeId::ROOT`] (the first event is usually [`Event::camera`]). The trie is shared by
//!    all threads; a node is created the first time any thread asks for it. A renderer that
//!    looks children up at every vertex should give each render thread its own handle,
//!    [`writer.trie().local()`](TrieBuilder::local) (a [`LocalTrie`]): it takes no lock and
//!    touches no memory other threads write; [`intern`](LocalTrie::intern) each distinct
//!    event once and use [`child_key`](LocalTrie::child_key), which hashes and compares an
//!    8-byte (node, key) pair instead of the whole event. Two handles make separate nodes for
//!    one path, merged by `finish`, so **one pixel's paths must all come from one handle**
//!    (a pixel belongs to one block, built on one thread: use that thread's handle).
//! 3. Per tile (or row range), on its own thread, fill a [`BlockBuilder`] from
//!    [`LogWriter::new_block`]: [`BlockBuilder::add`] for every contribution (pixel, the node of
//!    its whole event string, sample index, RGB), [`BlockBuilder::add_samples`] for the
//!    pixel's sample count. Then [`LogWriter::submit`] it, or keep one block per thread and
//!    [`LogWriter::submit_and_clear`] it after each tile (its memory is reused). Tiles may
//!    arrive in any order, from any number of threads; each pixel belongs to exactly one
//!    block. Adding a pixel's contributions together is fastest (the builder keeps one
//!    pixel open); any order gives the same log.
//! 4. [`LogWriter::finish`] writes the log and returns a [`LogSummary`];
//!    [`LogWriter::abort`] (or dropping the writer) throws everything away.
//!
//! # Guarantees
//!
//! - **Bounded memory.** A submitted block is encoded at once and appended to a *spill file*
//!   next to the log (`<log>.spill-<pid>-<n>`, raw f32 blocks with each pixel's entries in
//!   the order they were first added — `finish` sorts them by final node id: about the size of a raw log,
//!   so the folder needs room for both until `finish` removes it); the writer keeps only a
//!   few numbers per block (and one bit per pixel, to reject a pixel submitted twice).
//!   `finish` reads the spill back through a memory map and encodes the output blocks in
//!   parallel on the current rayon pool, writing each one as soon as it and those before it
//!   are encoded; blocks encoded ahead of the one being written hold at most about 2^20
//!   entries per worker thread ([`LogWriter::set_finish_batch`]). The trie is renumbered
//!   while the spill is decoded. Memory beyond the map: those blocks, plus a few bytes per
//!   pixel (its place in the merged order) and the trie's arrays.
//! - **Disjoint block ranges.** The format stores blocks in increasing, non-overlapping pixel
//!   ranges. Row-range blocks are written as they were submitted; tiles, whose pixel-id ranges
//!   interleave, are merged per row of tiles in pixel order and cut into as many row-range
//!   blocks of equal pixel count as there were tiles.
//! - **Atomic finish.** Nothing is created under the log's final name until `finish` has
//!   written the whole file under a temporary name in the same folder
//!   (`<log>.tmp-<pid>-<n>`, see [`crate::tempfile`]: a name left by a crashed run is skipped,
//!   a name too long is cut), fsynced it and renamed it. A crash at any point leaves at most
//!   temporary files, never a file under the final name that claims to be complete.
//! - **Deterministic bytes.** The finished trie is numbered in depth-first preorder (children
//!   by event), every pixel's entries are sorted by final node id (entries equal in node and
//!   sample keep the order they were added in), blocks are written in order of their first
//!   pixel, and the header holds no timestamps: the same contributions in the same blocks
//!   give a byte-identical file whatever the thread count and order of submission.
//! - **Exact colours until the end.** The spill stores f32 sums; the log's colour codec
//!   (f16 with an exact escape list, if chosen) is applied once, when the final file is
//!   written.
//!
//! The byte layout is specified in `docs/log-format.md` (and summarised in
//! [`format`](crate::log::format)).
//!
//! # Example
//!
//! ```
//! use pathlog::event::{Alphabet, Event, EventType, LightId, ObjectId, Scatter};
//! use pathlog::log::writer::{LogWriter, WriterOptions};
//! use pathlog::log::{LogError, NodeId, PixelId, RenderInfo};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // The scene's labels.
//! let mut alphabet = Alphabet::new();
//! let floor = ObjectId(alphabet.objects.intern("floor"));
//! let key = LightId(alphabet.lights.intern("key"));
//!
//! let info = RenderInfo {
//!     width: 4,
//!     height: 2,
//!     spp: 1,
//!     sample_range: (0, 1),
//!     software: "my renderer 1.0".into(),
//!     ..RenderInfo::default()
//! };
//! let dir = std::env::temp_dir().join(format!("pathlog-writer-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//! let path = dir.join("frame.plog");
//! let writer = LogWriter::create(&path, info, &alphabet, WriterOptions::default())?;
//!
//! // One thread per row; each row is one block.
//! std::thread::scope(|s| -> Result<(), LogError> {
//!     let rows: Vec<_> = (0..2u32)
//!         .map(|y| {
//!             let writer = &writer;
//!             s.spawn(move || {
//!                 let trie = writer.trie();
//!                 let mut block = writer.new_block();
//!                 for x in 0..4 {
//!                     let pixel = PixelId::new(x, y, 4);
//!                     // The path C<RD'floor'><L'key'>, one event at a time.
//!                     let camera = trie.child(NodeId::ROOT, Event::camera());
//!                     let hit = trie.child(
//!                         camera,
//!                         Event {
//!                             object: Some(floor),
//!                             ..Event::new(EventType::Reflect, Scatter::Diffuse)
//!                         },
//!                     );
//!                     let lit = trie.child(hit, Event::light(Some(key)));
//!                     block.add(pixel, lit, 0, [0.25, 0.5, 1.0]);
//!                     block.add_samples(pixel, 1);
//!                 }
//!                 writer.submit(block)
//!             })
//!         })
//!         .collect();
//!     for row in rows {
//!         row.join().expect("render thread")?;
//!     }
//!     Ok(())
//! })?;
//!
//! let summary = writer.finish()?;
//! assert_eq!(summary.header.counts.pixels, 8);
//! assert_eq!(summary.header.counts.entries, 8);
//! assert_eq!(summary.header.counts.distinct_paths, 1);
//! assert_eq!(summary.file_len, std::fs::metadata(&path)?.len());
//! std::fs::remove_dir_all(&dir)?;
//! # Ok(())
//! # }
//! ```

use std::borrow::Cow;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard, OnceLock};
use std::time::Instant;

use rayon::prelude::*;

use crate::event::{Alphabet, Event};
use crate::log::block::{
    BlockBuilder, BlockView, ColumnScratch, Columns, SEGMENTS, SegmentSizes, ValueCounts,
    encode_columns,
};
use crate::log::error::{LogError, LogErrorKind};
use crate::log::format::{
    ALIGN, BlockCodec, BlockIndexEntry, ColourCodec, FRAME_LEN, Footer, LabelTables, LogCounts,
    LogHeader, LogMode, MAGIC, RenderInfo, SECTION_HEADER, SECTION_INDEX, SECTION_TRIE,
    SectionFrame, VERSION, ValuePolicy, align_up,
};
#[cfg(doc)]
use crate::log::trie::LocalTrie;
use crate::log::trie::{FinishedTrie, NodeId, SHAPE_COMPLETE, SHAPE_ROOT, TrieBuilder, shape_step};
use crate::tempfile::Temporary;

/// zstd level of the trie section: level 3 makes it only ~0.3 % smaller than level 1 and
/// takes ~25 % longer (a 4.2 MB trie of a 128² cbox render at unbounded depth).
const TRIE_ZSTD_LEVEL: i32 = 1;
/// The trie section is compressed in independent zstd frames of this many raw bytes, in
/// parallel; the section is their concatenation, one zstd stream (RFC 8878 §3.1).
const TRIE_FRAME_BYTES: usize = 1 << 20;

/// `raw` as concatenated zstd frames of [`TRIE_FRAME_BYTES`], compressed in parallel. The
/// bytes depend only on `raw` and `level`, not on the thread count.
fn compress_frames(raw: &[u8], level: i32) -> std::io::Result<Vec<u8>> {
    let frames: Vec<Vec<u8>> = raw
        .par_chunks(TRIE_FRAME_BYTES)
        .map(|chunk| zstd::bulk::compress(chunk, level))
        .collect::<Result<_, _>>()?;
    Ok(frames.concat())
}

/// How a log is written. The default is aggregated mode, exact f32 colours, raw
/// (uncompressed) blocks, and keeping non-finite and negative values (they are counted
/// either way).
#[derive(Debug, Clone, Copy, Default)]
pub struct WriterOptions {
    /// One entry per (pixel, path) with the summed colour, or one per contribution.
    pub mode: LogMode,
    /// How colours are stored in the final file.
    pub colour: ColourCodec,
    /// How block payloads are stored in the final file.
    pub codec: BlockCodec,
    /// What happens to non-finite and negative contributions.
    pub policy: ValuePolicy,
}

/// What [`LogWriter::finish`] wrote.
#[derive(Debug, Clone)]
pub struct LogSummary {
    /// The log's final path.
    pub path: PathBuf,
    /// The header as written, with the log's counts.
    pub header: LogHeader,
    /// Bytes of the file, footer included.
    pub file_len: u64,
    /// Decoded and stored bytes per block segment, summed over all blocks.
    pub sizes: SegmentSizes,
    /// Where [`LogWriter::finish`]'s time went.
    pub times: FinishTimes,
}

/// The phases of [`LogWriter::finish`], in seconds of wall time; they add up to its whole.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct FinishTimes {
    /// Renumbering the trie (while the spill is read back) and checking its events.
    pub trie: f64,
    /// Writing the file: header, trie section, blocks (encoded in parallel), index, footer.
    pub write: f64,
    /// Making it durable under its name: flush, fsync, rename, the folder's fsync.
    pub sync: f64,
}

/// Where one spilled block is and what it holds.
#[derive(Debug, Clone, Copy)]
struct SpillBlock {
    offset: u64,
    len: u64,
    first_pixel: u32,
    last_pixel: u32,
    n_pixels: u32,
    n_entries: u64,
}

/// The spill file and what the writer knows about the blocks in it.
#[derive(Debug, Default)]
struct Spill {
    file: Option<File>,
    len: u64,
    blocks: Vec<SpillBlock>,
    counts: ValueCounts,
    samples: u64,
    /// An I/O error that left the spill unusable: every later call reports it.
    failed: Option<LogError>,
}

/// Pixels per chunk of [`PixelSet`].
const CHUNK_PIXELS: u64 = 1 << 16;

/// The set of pixels already submitted, allocated lazily in chunks of 2^16 pixels (8 KiB),
/// so a huge image whose renderer writes a small crop costs little.
#[derive(Debug)]
struct PixelSet {
    chunks: Vec<OnceLock<Box<[AtomicU64]>>>,
}

impl PixelSet {
    fn new(pixels: u64) -> PixelSet {
        let n = pixels.div_ceil(CHUNK_PIXELS) as usize;
        PixelSet {
            chunks: (0..n).map(|_| OnceLock::new()).collect(),
        }
    }

    fn word(&self, p: u32) -> (&AtomicU64, u64) {
        let p = u64::from(p);
        let chunk = self.chunks[(p / CHUNK_PIXELS) as usize]
            .get_or_init(|| (0..CHUNK_PIXELS / 64).map(|_| AtomicU64::new(0)).collect());
        let bit = p % CHUNK_PIXELS;
        (&chunk[(bit / 64) as usize], 1u64 << (bit % 64))
    }

    /// Adds `p`; false if it was there already.
    fn insert(&self, p: u32) -> bool {
        let (w, mask) = self.word(p);
        w.fetch_or(mask, Ordering::Relaxed) & mask == 0
    }

    fn remove(&self, p: u32) {
        let (w, mask) = self.word(p);
        w.fetch_and(!mask, Ordering::Relaxed);
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Every critical section leaves the data consistent (a failed write is recorded in
    // `failed` before the lock is released), so a panic elsewhere is not fatal here.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Writes one path log. Shared by reference between render threads (`LogWriter` is `Send`
/// and `Sync`): [`trie`](LogWriter::trie), [`new_block`](LogWriter::new_block) and
/// [`submit`](LogWriter::submit) take `&self`. See the [module documentation](self) for
/// the workflow and guarantees.
pub struct LogWriter {
    final_path: PathBuf,
    spill_path: PathBuf,
    /// The spill file's name, removed when the spill is read (or the writer dropped).
    spill_temp: Temporary,
    info: RenderInfo,
    alphabet: Alphabet,
    opts: WriterOptions,
    trie: TrieBuilder,
    /// width × height.
    n_pixels: u64,
    seen: PixelSet,
    next_spill_index: AtomicU32,
    spill: Mutex<Spill>,
    /// Set once the final file is in place: dropping then removes nothing.
    finished: bool,
    /// Entries of the blocks encoded and not yet written at finish (`None`:
    /// [`BATCH_ENTRIES_PER_THREAD`] per worker thread).
    batch_entries: Option<u64>,
}

impl std::fmt::Debug for LogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("path", &self.final_path)
            .field("spill", &self.spill_path)
            .field("opts", &self.opts)
            .field("trie_nodes", &self.trie.len())
            .finish_non_exhaustive()
    }
}

fn validate_info(info: &RenderInfo) -> Result<(), LogError> {
    if info.width == 0 || info.height == 0 {
        return Err(LogError::usage(format!(
            "the image must have at least one pixel (width {}, height {})",
            info.width, info.height
        )));
    }
    if u64::from(info.width) * u64::from(info.height) > u64::from(u32::MAX) {
        return Err(LogError::usage(format!(
            "an image of {} × {} pixels is too large: pixel ids are 32-bit",
            info.width, info.height
        )));
    }
    let (s0, s1) = info.sample_range;
    if s0 > s1 {
        return Err(LogError::usage(format!(
            "the sample range [{s0}, {s1}) ends before it starts"
        )));
    }
    if s1 > info.spp {
        return Err(LogError::usage(format!(
            "the sample range [{s0}, {s1}) ends beyond the render's {} samples per pixel \
             (RenderInfo::spp)",
            info.spp
        )));
    }
    let bad_crop = info
        .crop
        .filter(|&(x0, y0, x1, y1)| x0 >= x1 || y0 >= y1 || x1 > info.width || y1 > info.height);
    if let Some((x0, y0, x1, y1)) = bad_crop {
        return Err(LogError::usage(format!(
            "the crop window ({x0}, {y0})–({x1}, {y1}) (exclusive ends) is empty or \
             outside the {} × {} image",
            info.width, info.height
        )));
    }
    Ok(())
}

/// Checks that the log may be put at `path`: nothing is there, or a regular file (which
/// `finish` replaces). A folder, a symbolic link (the rename would replace the link, not the
/// file it points to), a FIFO, a socket or a device node is refused with a usage error.
fn check_target(path: &Path) -> Result<(), LogError> {
    let shown = || path.display().to_string();
    let meta = match fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(LogError::io(&e, 0).with_path(shown())),
    };
    let t = meta.file_type();
    if t.is_file() {
        return Ok(());
    }
    let what = if t.is_dir() {
        "a folder"
    } else if t.is_symlink() {
        "a symbolic link (the log would replace the link, not what it points to; give the \
         target's own path)"
    } else {
        special_file_kind(&t)
    };
    Err(LogError::usage(format!(
        "the log's path is {what}, not a regular file: a log only replaces a regular file \
         (remove it or choose another path)"
    ))
    .with_path(shown()))
}

#[cfg(unix)]
fn special_file_kind(t: &fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_char_device() {
        "a character device"
    } else {
        "a special file"
    }
}

#[cfg(not(unix))]
fn special_file_kind(_t: &fs::FileType) -> &'static str {
    "a special file"
}

/// Checks that LPE syntax can name every label: none is empty or holds `'` (a quoted label
/// ends at the first `'`; see docs/lpe-language.md, Labels).
fn check_labels(a: &Alphabet) -> Result<(), LogError> {
    let tables = [
        ("object", &a.objects),
        ("material", &a.materials),
        ("light", &a.lights),
    ];
    for (table, t) in tables {
        for (id, name) in t.names().iter().enumerate() {
            if name.is_empty() {
                return Err(LogError::usage(format!(
                    "the {table} label table's entry {id} is empty: light path expressions \
                     cannot name an empty label"
                )));
            }
            if name.contains('\'') {
                return Err(LogError::usage(format!(
                    "the {table} label {name:?} (id {id}) contains `'`, which light path \
                     expressions cannot name (a quoted label ends at the first `'`)"
                )));
            }
        }
    }
    Ok(())
}

/// Checks one trie event against the event model and the alphabet's tables.
fn check_event(e: &Event, a: &Alphabet) -> Result<(), String> {
    e.validate()?;
    let outside = |what: &str, id: u32, len: usize| {
        format!("{what} id {id} is outside the alphabet's table of {len}")
    };
    if let Some(o) = e.object.filter(|o| o.index() >= a.objects.len()) {
        return Err(outside("object label", o.0, a.objects.len()));
    }
    for m in e.material_labels() {
        if m.index() >= a.materials.len() {
            return Err(outside("material label", m.0, a.materials.len()));
        }
    }
    if let Some(l) = e.light.filter(|l| l.index() >= a.lights.len()) {
        return Err(outside("light", l.0, a.lights.len()));
    }
    Ok(())
}

/// A buffered output that knows its position and pads to [`ALIGN`].
pub(crate) struct Out<'p> {
    pub(crate) w: BufWriter<File>,
    pub(crate) pos: u64,
    pub(crate) path: &'p Path,
}

impl Out<'_> {
    fn err(&self, e: &std::io::Error) -> LogError {
        LogError::io(e, self.pos).with_path(self.path.display().to_string())
    }

    pub(crate) fn write(&mut self, bytes: &[u8]) -> Result<(), LogError> {
        self.w.write_all(bytes).map_err(|e| self.err(&e))?;
        self.pos += bytes.len() as u64;
        Ok(())
    }

    pub(crate) fn pad(&mut self) -> Result<(), LogError> {
        let n = (align_up(self.pos) - self.pos) as usize;
        self.write(&[0u8; ALIGN as usize][..n])
    }

    /// Writes a section frame and its stored bytes, padded; returns the frame's offset.
    pub(crate) fn section(
        &mut self,
        kind: [u8; 4],
        codec: u8,
        stored: &[u8],
        raw_len: usize,
    ) -> Result<u64, LogError> {
        let at = self.pos;
        let frame = SectionFrame {
            kind,
            codec,
            stored_len: stored.len() as u64,
            raw_len: raw_len as u64,
            crc: crate::log::format::crc32(stored),
        };
        debug_assert_eq!(frame.to_bytes().len(), FRAME_LEN);
        self.write(&frame.to_bytes())?;
        self.write(stored)?;
        self.pad()?;
        Ok(at)
    }

    /// [`Out::section`] for stored bytes that `emit` hands over in pieces: the frame is
    /// written last, at its place, once the bytes' checksum is known; returns the frame's
    /// offset.
    fn section_emitted(
        &mut self,
        kind: [u8; 4],
        emit: impl FnOnce(&mut dyn FnMut(&[u8]) -> Result<(), LogError>) -> Result<(), LogError>,
    ) -> Result<u64, LogError> {
        let at = self.pos;
        self.write(&[0u8; FRAME_LEN])?;
        let mut crc = crc32fast::Hasher::new();
        emit(&mut |b| {
            crc.update(b);
            self.write(b)
        })?;
        let len = self.pos - at - FRAME_LEN as u64;
        let frame = SectionFrame {
            kind,
            codec: 0,
            stored_len: len,
            raw_len: len,
            crc: crc.finalize(),
        };
        self.w.flush().map_err(|e| self.err(&e))?;
        write_at(self.w.get_ref(), &frame.to_bytes(), at, self.pos).map_err(|e| self.err(&e))?;
        self.pad()?;
        Ok(at)
    }
}

/// Writes all of `bytes` at `offset` of `file`, then moves its position to `end`.
fn write_at(file: &File, bytes: &[u8], offset: u64, end: u64) -> std::io::Result<()> {
    use std::io::{Seek, SeekFrom};
    let mut f = file;
    f.seek(SeekFrom::Start(offset))?;
    f.write_all(bytes)?;
    f.seek(SeekFrom::Start(end))?;
    Ok(())
}

fn add_sizes(total: &mut SegmentSizes, s: &SegmentSizes) {
    for i in 0..SEGMENTS {
        total.raw[i] += s.raw[i];
        total.stored[i] += s.stored[i];
    }
}

/// A run of spill blocks, in order of first pixel, whose pixel ranges overlap
/// (transitively) — e.g. one row of tiles. The format requires disjoint, increasing pixel
/// ranges, so a cluster's pixels are merged in id order and cut into output blocks of
/// `chunk` pixels (about as many blocks as went in). A block that overlaps no other (a row
/// range) is a cluster of one and is written as one block.
#[derive(Debug, Clone)]
struct Cluster {
    blocks: Range<usize>,
    pixels: u64,
    chunk: u64,
}

impl Cluster {
    fn out_blocks(&self) -> u64 {
        self.pixels.div_ceil(self.chunk)
    }
}

/// Groups `blocks` (sorted by first pixel, none empty) into clusters.
fn clusters(blocks: &[SpillBlock]) -> Vec<Cluster> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < blocks.len() {
        let mut last = blocks[i].last_pixel;
        let mut pixels = u64::from(blocks[i].n_pixels);
        let mut j = i + 1;
        while j < blocks.len() && blocks[j].first_pixel <= last {
            last = last.max(blocks[j].last_pixel);
            pixels += u64::from(blocks[j].n_pixels);
            j += 1;
        }
        let k = (j - i) as u64;
        out.push(Cluster {
            blocks: i..j,
            pixels,
            chunk: pixels.div_ceil(k).max(1),
        });
        i = j;
    }
    out
}

/// Maps the spill file for reading back (`None` if it is empty).
fn map_spill(file: &File, len: u64) -> Result<Option<memmap2::Mmap>, LogError> {
    if len == 0 {
        return Ok(None);
    }
    // SAFETY: the spill file is private to this writer: it was created with `create_new`
    // under a name unique to this process and writer, only this writer writes it, and no
    // write happens while it is mapped (`finish` owns the writer). Another process
    // truncating it meanwhile could still fault this one, as with any memory map.
    #[allow(unsafe_code)]
    let map = unsafe { memmap2::Mmap::map(file) }.map_err(|e| LogError::io(&e, 0))?;
    if (map.len() as u64) < len {
        return Err(LogError::inconsistent(
            format!("the spill file has {} bytes, {len} were written", map.len()),
            0,
        ));
    }
    Ok(Some(map))
}

/// One final block, encoded, waiting to be written in order.
struct OutBlock {
    bytes: Vec<u8>,
    sizes: SegmentSizes,
    first_pixel: u32,
    last_pixel: u32,
    n_pixels: u32,
    n_entries: u64,
}

/// The pixel spans of a cluster's spill blocks in pixel order: (view, span) pairs, by a
/// k-way merge over the views' (sorted) pixel lists.
fn merged_order(views: &[BlockView<'_>]) -> Vec<(u32, u32)> {
    let mut heap = BinaryHeap::with_capacity(views.len());
    let mut next = vec![0usize; views.len()];
    let total: usize = views.iter().map(|v| v.pixels.len()).sum();
    let mut order = Vec::with_capacity(total);
    for (i, v) in views.iter().enumerate() {
        if let Some(s) = v.pixels.first() {
            heap.push(Reverse((s.pixel.0, i)));
        }
    }
    while let Some(Reverse((_, i))) = heap.pop() {
        order.push((i as u32, next[i] as u32));
        next[i] += 1;
        if let Some(s) = views[i].pixels.get(next[i]) {
            heap.push(Reverse((s.pixel.0, i)));
        }
    }
    order
}

/// What is wrong with an entry of a pixel, found while encoding the final blocks.
#[derive(Debug, Clone, Copy)]
enum BadEntry {
    /// Its builder id has no final id (never made).
    Unmade { pixel: u32, node: u32 },
    /// Two entries' different builder ids are one path (made by two trie handles).
    Twice { pixel: u32, node: u32, other: u32 },
    /// Its (final) node is not a complete path.
    Incomplete { pixel: u32, node: u32 },
}

/// The shape of each final trie node's event string ([`SHAPE_COMPLETE`] and the other
/// `SHAPE_*` of the trie module), in one pass over the preorder (a parent's id is below its
/// child's), or the first node (in id order) that is no prefix of a complete path, and why.
fn node_shapes(trie: &FinishedTrie) -> Result<Vec<u8>, (usize, &'static str)> {
    // The distinct events' types, looked up per node by rank (a small table).
    let types: Vec<crate::event::EventType> = trie.events.iter().map(|e| e.ty).collect();
    let mut shape = vec![SHAPE_ROOT; trie.parents.len()];
    for i in 1..shape.len() {
        let parent = shape[trie.parents[i] as usize];
        shape[i] = shape_step(parent, types[trie.ranks[i] as usize]).map_err(|why| (i, why))?;
    }
    Ok(shape)
}

/// Encodes final block number `number`: the pixels `spans` (in pixel order) of `views`,
/// renumbered with `perm` (builder id → final id) and re-sorted.
fn encode_out_block(
    views: &[BlockView<'_>],
    spans: &[(u32, u32)],
    perm: &[u32],
    shapes: &[u8],
    opts: &WriterOptions,
    n_nodes: u32,
    number: u32,
) -> Result<OutBlock, BadEntry> {
    let colours: Vec<Cow<'_, [[f32; 3]]>> = views.iter().map(|v| v.colours_f32()).collect();
    let total: usize = spans
        .iter()
        .map(|&(i, k)| views[i as usize].pixels[k as usize].len as usize)
        .sum();
    let samples_mode = opts.mode == LogMode::Samples;
    let mut pixels = Vec::with_capacity(spans.len());
    let mut nodes = Vec::with_capacity(total);
    let mut rgb = Vec::with_capacity(total);
    let mut samples = Vec::with_capacity(if samples_mode { total } else { 0 });
    // Per pixel, its entries' (final node, [sample,] position) sorted: the position makes
    // the sort stable, so entries equal in (node, sample) keep the order they were added in
    // (aggregated pixels have one entry per node: the renumbering is a bijection).
    let mut by_node: Vec<u64> = Vec::new();
    let mut by_node_sample: Vec<(u32, u32, u32)> = Vec::new();
    for &(i, k) in spans {
        let v = &views[i as usize];
        let c = &colours[i as usize];
        let span = v.pixels[k as usize];
        pixels.push((span.pixel.0, span.samples, span.len));
        let range = span.start..span.start + span.len;
        let pixel = span.pixel.0;
        let unmade = |k: u32| BadEntry::Unmade {
            pixel,
            node: v.node(k as usize),
        };
        // Equal final ids in one pixel must be one builder id (see `LocalTrie`).
        let twice = |a: u32, b: u32| {
            let (a, b) = (v.node(a as usize), v.node(b as usize));
            (a != b).then_some(BadEntry::Twice {
                pixel,
                node: a,
                other: b,
            })
        };
        let incomplete = |node: u32| BadEntry::Incomplete { pixel, node };
        if samples_mode {
            by_node_sample.clear();
            for k in range {
                let node = perm[v.node(k as usize) as usize];
                if node == u32::MAX {
                    return Err(unmade(k));
                }
                if shapes[node as usize] != SHAPE_COMPLETE {
                    return Err(incomplete(node));
                }
                by_node_sample.push((node, v.sample(k as usize), k));
            }
            by_node_sample.sort_unstable();
            for (i, &(node, sample, k)) in by_node_sample.iter().enumerate() {
                if i > 0 && by_node_sample[i - 1].0 == node {
                    if let Some(bad) = twice(by_node_sample[i - 1].2, k) {
                        return Err(bad);
                    }
                }
                nodes.push(node);
                samples.push(sample);
                rgb.push(c[k as usize]);
            }
        } else {
            by_node.clear();
            for k in range {
                let node = perm[v.node(k as usize) as usize];
                if node == u32::MAX {
                    return Err(unmade(k));
                }
                if shapes[node as usize] != SHAPE_COMPLETE {
                    return Err(incomplete(node));
                }
                by_node.push(u64::from(node) << 32 | u64::from(k));
            }
            by_node.sort_unstable();
            for (i, &key) in by_node.iter().enumerate() {
                if i > 0 && by_node[i - 1] >> 32 == key >> 32 {
                    if let Some(bad) = twice(by_node[i - 1] as u32, key as u32) {
                        return Err(bad);
                    }
                }
                nodes.push((key >> 32) as u32);
                rgb.push(c[key as u32 as usize]);
            }
        }
    }
    let cols = Columns {
        pixels: &pixels,
        nodes: &nodes,
        rgb: &rgb,
        samples: &samples,
    };
    let (bytes, sizes) = encode_columns(number, &cols, opts.mode, opts.colour, opts.codec, n_nodes);
    Ok(OutBlock {
        bytes,
        sizes,
        first_pixel: pixels[0].0,
        last_pixel: pixels[pixels.len() - 1].0,
        n_pixels: pixels.len() as u32,
        n_entries: total as u64,
    })
}

/// Bytes written between two requests to start writing the file back to disk.
const WRITEBACK_BYTES: u64 = 4 << 20;

/// Asks the kernel to start writing `[from, to)` of `file` back to disk, without waiting
/// (Linux; elsewhere nothing): the final fsync then waits only for the tail.
#[cfg(target_os = "linux")]
fn start_writeback(file: &File, from: u64, to: u64) {
    use std::os::fd::AsRawFd;
    let (Ok(offset), Ok(len)) = (i64::try_from(from), i64::try_from(to - from)) else {
        return;
    };
    // SAFETY: sync_file_range takes integers only (the descriptor is open: `file` is
    // borrowed for the call); a failure only means the fsync does all the work.
    #[allow(unsafe_code)]
    unsafe {
        libc::sync_file_range(file.as_raw_fd(), offset, len, libc::SYNC_FILE_RANGE_WRITE);
    }
}

#[cfg(not(target_os = "linux"))]
fn start_writeback(_file: &File, _from: u64, _to: u64) {}

/// Marks a [`Stream`] failed and wakes its waiting workers if dropped by a panic.
struct WakeOnPanic<'a, 'p>(&'a Mutex<Stream<'p>>, &'a Condvar);

impl Drop for WakeOnPanic<'_, '_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            let mut st = lock(self.0);
            if st.failed.is_none() {
                let at = st.out.as_ref().map_or(0, |o| o.pos);
                st.failed = Some(LogError::inconsistent(
                    "a worker encoding the log's blocks panicked",
                    at,
                ));
            }
            self.1.notify_all();
        }
    }
}

/// The finish's block writing, shared by its workers (see `write_final`).
struct Stream<'p> {
    /// The file, once the trie section is in it (blocks follow it, so none is written
    /// before: encoded blocks wait in `done`).
    out: Option<Out<'p>>,
    /// Bytes already handed to [`start_writeback`].
    synced: u64,
    /// The next block number to encode, and to write.
    next_take: usize,
    next_write: usize,
    /// Entries of the blocks taken and not yet written.
    in_flight: u64,
    /// Encoded blocks waiting for their turn (with their entry counts).
    done: BTreeMap<usize, (Result<OutBlock, LogError>, u64)>,
    index: Vec<BlockIndexEntry>,
    sizes: SegmentSizes,
    /// The first error in file order; workers stop taking blocks.
    failed: Option<LogError>,
}

impl Stream<'_> {
    /// Writes the finished blocks that are next in order (none before the trie section).
    fn write_ready(&mut self) {
        while self.failed.is_none()
            && let Some(out) = self.out.as_mut()
            && let Some((block, entries)) = self.done.remove(&self.next_write)
        {
            self.next_write += 1;
            self.in_flight -= entries;
            let written = block.and_then(|b| {
                add_sizes(&mut self.sizes, &b.sizes);
                self.index.push(BlockIndexEntry {
                    offset: out.pos,
                    len: b.bytes.len() as u64,
                    first_pixel: b.first_pixel,
                    last_pixel: b.last_pixel,
                    n_pixels: b.n_pixels,
                    n_entries: b.n_entries,
                });
                out.write(&b.bytes)?;
                out.pad()?;
                if out.pos - self.synced >= WRITEBACK_BYTES {
                    out.w.flush().map_err(|e| out.err(&e))?;
                    start_writeback(out.w.get_ref(), self.synced, out.pos);
                    self.synced = out.pos;
                }
                Ok(())
            });
            if let Err(e) = written {
                self.failed = Some(e);
            }
        }
    }
}

/// Final blocks encoded but not yet written hold at most about this many entries per worker
/// thread, so memory stays bounded whatever the log's size.
const BATCH_ENTRIES_PER_THREAD: u64 = 1 << 20;

impl LogWriter {
    /// Starts a log to be finished at `path`.
    ///
    /// Checks `info` (a non-empty image of fewer than 2^32 pixels, `sample_range.0 <=
    /// sample_range.1`, a non-empty crop window inside the image) and the zstd level, and
    /// creates the spill file `<path>.spill-<pid>-<n>` in `path`'s folder, which must exist
    /// (named as [`crate::tempfile`] names it: the first `n` free).
    /// Nothing is created under `path` itself until [`finish`](LogWriter::finish). The
    /// alphabet is copied: its tables, in id order, become the log's label tables, and every
    /// event in the trie must fit them. Every label must be nameable in LPE syntax: not
    /// empty and without `'` (which ends a quoted label).
    ///
    /// # What may be at `path`
    /// Nothing, or a regular file: `finish` replaces it (renders are re-run over their
    /// outputs). Anything else — a folder, a symbolic link (the rename would replace the
    /// link itself, not the file it points to: give the target's own path), a FIFO, a
    /// socket, a device node — is refused here, and again just before `finish` renames the
    /// log into place. Two writers on one path do not see each other: each finishes into
    /// place in turn, and the last `finish` wins.
    ///
    /// # Errors
    /// [`LogErrorKind::Usage`] for invalid settings
    /// (among them a sample range ending beyond `info.spp`, a label that is empty or holds
    /// `'`, naming it and its table), a missing folder (naming it) or something other than
    /// a regular file at `path`; [`LogErrorKind::Io`] if the
    /// spill file cannot be created.
    pub fn create(
        path: impl AsRef<Path>,
        info: RenderInfo,
        alphabet: &Alphabet,
        opts: WriterOptions,
    ) -> Result<LogWriter, LogError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        validate_info(&info).map_err(|e| e.with_path(shown.clone()))?;
        check_labels(alphabet).map_err(|e| e.with_path(shown.clone()))?;
        if let BlockCodec::Zstd(level) = opts.codec {
            let range = zstd::compression_level_range();
            if !range.contains(&level) {
                return Err(LogError::usage(format!(
                    "zstd level {level} is outside {}..={}",
                    range.start(),
                    range.end()
                ))
                .with_path(shown));
            }
        }
        let Some(file_name) = path.file_name() else {
            return Err(LogError::usage("the log's path has no file name").with_path(shown));
        };
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !dir.is_dir() {
            return Err(LogError::usage(format!(
                "the folder {} does not exist (the log is written there)",
                dir.display()
            ))
            .with_path(shown));
        }
        check_target(path)?;
        let (spill_temp, file) = Temporary::create(
            &dir.join(file_name),
            "spill",
            OpenOptions::new().read(true).write(true),
        )
        .map_err(|e| LogError::io(&e, 0).with_path(shown.clone()))?;
        let spill_path = spill_temp.path().to_path_buf();
        let n_pixels = u64::from(info.width) * u64::from(info.height);
        Ok(LogWriter {
            final_path: path.to_path_buf(),
            spill_path,
            spill_temp,
            info,
            alphabet: alphabet.clone(),
            opts,
            trie: TrieBuilder::new(),
            n_pixels,
            seen: PixelSet::new(n_pixels),
            next_spill_index: AtomicU32::new(0),
            spill: Mutex::new(Spill {
                file: Some(file),
                ..Spill::default()
            }),
            finished: false,
            batch_entries: None,
        })
    }

    /// The shared path trie: extend paths with [`TrieBuilder::child`] (thread-safe) and
    /// give the node of a contribution's whole event string to [`BlockBuilder::add`].
    /// Builder ids are provisional; `finish` renumbers them in preorder.
    pub fn trie(&self) -> &TrieBuilder {
        &self.trie
    }

    /// An empty block with the writer's mode and value policy, to fill on one thread and
    /// give to [`submit`](LogWriter::submit).
    pub fn new_block(&self) -> BlockBuilder {
        BlockBuilder::new(self.opts.mode, self.opts.policy)
    }

    /// Encodes `block` and appends it to the spill file. Thread-safe; blocks may arrive in
    /// any order. An empty block only adds its value counts. The block's pixel data is not
    /// kept in memory after this returns.
    ///
    /// # Errors
    /// A usage error, and nothing is stored, if the block was made for another mode or value
    /// policy, a pixel's sample count passed `u32::MAX` or exceeds the sample range's length
    /// (`sample_range.1 - sample_range.0`), in samples mode an entry's sample index is
    /// outside `sample_range`, a pixel id is outside the image, an entry is on [`NodeId::ROOT`] (the empty path), a
    /// node id is beyond the ids [`trie`](LogWriter::trie)
    /// has handed out (one inside them that was never made is refused by `finish`, which
    /// also refuses a pixel holding one path under two trie handles' ids), or a pixel was
    /// already submitted in another block. An I/O error writing the spill file is returned
    /// here and by every later `submit` and `finish`.
    pub fn submit(&self, mut block: BlockBuilder) -> Result<(), LogError> {
        self.submit_and_clear(&mut block)
    }

    /// [`submit`](LogWriter::submit) for a block the caller keeps: it is empty afterwards
    /// (whether or not the submission succeeded) and keeps its memory, so a render thread
    /// that fills one block per tile allocates nothing once warm.
    ///
    /// # Errors
    /// As [`submit`](LogWriter::submit).
    pub fn submit_and_clear(&self, block: &mut BlockBuilder) -> Result<(), LogError> {
        let result = self.submit_columns(block);
        block.clear();
        result
    }

    fn submit_columns(&self, block: &mut BlockBuilder) -> Result<(), LogError> {
        if block.mode() != self.opts.mode {
            return Err(LogError::usage(format!(
                "a block built for {:?} mode was submitted to a {:?}-mode log \
                 (make blocks with LogWriter::new_block)",
                block.mode(),
                self.opts.mode
            )));
        }
        if block.policy() != self.opts.policy {
            return Err(LogError::usage(format!(
                "a block built for value policy {:?} was submitted to a log with policy {:?} \
                 (make blocks with LogWriter::new_block)",
                block.policy(),
                self.opts.policy
            )));
        }
        if let Some(pixel) = block.samples_overflow() {
            let (x, y) = pixel.xy(self.info.width);
            return Err(LogError::usage(format!(
                "pixel ({x}, {y}) (id {}): its sample count (add_samples) passes 2^32 - 1",
                pixel.0
            )));
        }
        if let Some(e) = &lock(&self.spill).failed {
            return Err(e.clone());
        }
        let mut cols = std::mem::take(&mut block.scratch);
        block.columns(&mut cols);
        // After `columns`, which counts aggregated sums that overflow f32.
        let counts = block.counts();
        let result = self.spill_columns(&cols, &counts);
        block.scratch = cols;
        result
    }

    /// Checks a block's columns and appends them to the spill file, each pixel's entries
    /// in the order they were added (`finish` sorts them by final node id).
    fn spill_columns(&self, cols: &ColumnScratch, counts: &ValueCounts) -> Result<(), LogError> {
        if cols.pixels.is_empty() {
            lock(&self.spill).counts.add(counts);
            return Ok(());
        }
        for &(pixel, _, _) in &cols.pixels {
            if u64::from(pixel) >= self.n_pixels {
                return Err(LogError::usage(format!(
                    "pixel id {pixel} is outside the {} × {} image",
                    self.info.width, self.info.height
                )));
            }
            if let Some((x0, y0, x1, y1)) = self.info.crop {
                let (x, y) = (pixel % self.info.width, pixel / self.info.width);
                if x < x0 || x >= x1 || y < y0 || y >= y1 {
                    return Err(LogError::usage(format!(
                        "pixel ({x}, {y}) is outside the crop window ({x0}, {y0})–({x1}, {y1})"
                    )));
                }
            }
        }
        let (s0, s1) = self.info.sample_range;
        let most = s1 - s0;
        if let Some(&(pixel, n, _)) = cols.pixels.iter().find(|p| p.1 > most) {
            let (x, y) = (pixel % self.info.width, pixel / self.info.width);
            return Err(LogError::usage(format!(
                "pixel ({x}, {y}) (id {pixel}) has {n} samples (add_samples), more than the \
                 {most} of the log's sample range [{s0}, {s1}) (RenderInfo::sample_range)"
            )));
        }
        if !cols.samples.iter().all(|s| (s0..s1).contains(s)) {
            let mut at = 0usize;
            for &(pixel, _, n) in &cols.pixels {
                let range = at..at + n as usize;
                at = range.end;
                if let Some(&s) = cols.samples[range].iter().find(|s| !(s0..s1).contains(*s)) {
                    let (x, y) = (pixel % self.info.width, pixel / self.info.width);
                    return Err(LogError::usage(format!(
                        "pixel ({x}, {y}) (id {pixel}): an entry of sample index {s}, outside \
                         the log's sample range [{s0}, {s1}) (RenderInfo::sample_range)"
                    )));
                }
            }
        }
        let ids = self.trie.ids();
        // Node 0 is the root, the empty path: no contribution can travel it.
        let usable = |v: u32| v != NodeId::ROOT.0 && ids.contains(v);
        if !cols.nodes.iter().all(|&v| usable(v)) {
            // The first pixel holding a bad id, for the message.
            let mut at = 0usize;
            for &(pixel, _, n) in &cols.pixels {
                let range = at..at + n as usize;
                at = range.end;
                if let Some(&node) = cols.nodes[range].iter().find(|&&v| !usable(v)) {
                    return Err(LogError::usage(if node == NodeId::ROOT.0 {
                        format!(
                            "pixel id {pixel}: an entry on the trie's root (NodeId::ROOT, the \
                             empty path); a contribution needs the node of its whole event \
                             string, from TrieBuilder::child"
                        )
                    } else {
                        let handed = match ids.bound() {
                            0 | 1 => "it has handed out no ids yet".to_string(),
                            b => format!("it has handed out ids below {b} only"),
                        };
                        format!(
                            "pixel id {pixel}: node id {node} was not made by this writer's \
                             trie ({handed}; node ids are only meaningful for the writer \
                             whose trie made them)"
                        )
                    }));
                }
            }
        }
        for (k, &(pixel, _, _)) in cols.pixels.iter().enumerate() {
            if !self.seen.insert(pixel) {
                for &(q, _, _) in &cols.pixels[..k] {
                    self.seen.remove(q);
                }
                let (x, y) = (pixel % self.info.width, pixel / self.info.width);
                return Err(LogError::usage(format!(
                    "pixel ({x}, {y}) (id {pixel}) was already submitted in another block; \
                     every pixel belongs to exactly one block"
                )));
            }
        }
        let index = self.next_spill_index.fetch_add(1, Ordering::Relaxed);
        let columns = Columns {
            pixels: &cols.pixels,
            nodes: &cols.nodes,
            rgb: &cols.rgb,
            samples: &cols.samples,
        };
        let (mut bytes, _) = encode_columns(
            index,
            &columns,
            self.opts.mode,
            ColourCodec::F32,
            BlockCodec::Raw,
            u32::MAX,
        );
        let meta = SpillBlock {
            offset: 0,
            len: bytes.len() as u64,
            first_pixel: cols.pixels[0].0,
            last_pixel: cols.pixels[cols.pixels.len() - 1].0,
            n_pixels: cols.pixels.len() as u32,
            n_entries: cols.nodes.len() as u64,
        };
        let samples: u64 = cols.pixels.iter().map(|p| u64::from(p.1)).sum();
        // Spill blocks start 64-aligned, so their columns are read in place from the map.
        bytes.resize(align_up(bytes.len() as u64) as usize, 0);

        let mut spill = lock(&self.spill);
        if let Some(e) = &spill.failed {
            return Err(e.clone());
        }
        let offset = spill.len;
        let result = match spill.file.as_mut() {
            Some(f) => f.write_all(&bytes),
            None => Err(std::io::Error::other("the spill file is closed")),
        };
        if let Err(e) = result {
            let err = LogError::io(&e, offset).with_path(self.spill_path.display().to_string());
            spill.failed = Some(err.clone());
            return Err(err);
        }
        spill.len += bytes.len() as u64;
        spill.blocks.push(SpillBlock { offset, ..meta });
        spill.counts.add(counts);
        spill.samples += samples;
        Ok(())
    }

    /// Writes the log and renames it to its final name.
    ///
    /// Renumbers the trie in depth-first preorder and checks every event against the event
    /// model and the alphabet; writes the preamble, header, trie, the blocks in order of
    /// their first pixel (node ids renumbered, entries re-sorted, the final colour codec and
    /// block codec applied; overlapping tiles regrouped into disjoint row ranges, see the
    /// [module documentation](self)), the index and the footer to `<path>.tmp-<pid>-<n>`;
    /// removes the spill file (its memory is released on a thread of its own meanwhile),
    /// fsyncs the log, renames it to `path` and fsyncs the folder.
    ///
    /// A regular file at `path` is replaced (atomically: a reader sees the old file or the
    /// new one). If something else has appeared there since [`create`](LogWriter::create)
    /// (a folder, a symbolic link, a FIFO, a socket, a device node), `finish` refuses to
    /// replace it, with a usage error. Of two writers finishing at one path, the last one's
    /// log is what remains.
    ///
    /// # Errors
    /// A usage error naming the node and its event string if an event is invalid or uses a
    /// label id outside the alphabet, or a node is no prefix of a complete path (`C` not
    /// first, or anything after a terminator); naming the pixel if an entry's node id was
    /// never made, one path has two handles' ids in a pixel, or an entry's node is not a
    /// complete path (`C`, scattering events, one terminator: the bare `C` node, say); if
    /// nodes are not reachable from the root; if something other than a regular file is at
    /// `path`; the first I/O error. Either way the temporary files are removed and nothing appears
    /// under `path`.
    pub fn finish(self) -> Result<LogSummary, LogError> {
        self.finish_or_cancel(&AtomicBool::new(false))
    }

    /// [`finish`](LogWriter::finish), stopping as soon as it sees `cancel` set (checked
    /// between blocks and before the rename; a Ctrl-C handler sets it): then it returns a
    /// [`LogErrorKind::Cancelled`] error and, as on
    /// any error, removes its temporary files, leaving nothing under `path`.
    ///
    /// # Errors
    /// As [`finish`](LogWriter::finish), and `Cancelled`.
    pub fn finish_or_cancel(mut self, cancel: &AtomicBool) -> Result<LogSummary, LogError> {
        let summary = self.write_final(cancel)?;
        self.finished = true;
        Ok(summary)
    }

    /// Sets how many entries the blocks [`finish`](LogWriter::finish) has encoded (in
    /// parallel on the current rayon pool) but not yet written (in order) may hold: the bound
    /// on its memory beyond the memory-mapped spill file (the block being written next is
    /// always encoded, whatever its size). The default is 2^20 per worker thread (~16–40 MB);
    /// the file is the same whatever the setting and the thread count.
    pub fn set_finish_batch(&mut self, entries: u64) {
        self.batch_entries = Some(entries.max(1));
    }

    /// Discards the log: removes the spill file and any temporary file. Dropping an
    /// unfinished writer does the same.
    pub fn abort(self) {
        drop(self);
    }

    fn write_final(&mut self, cancel: &AtomicBool) -> Result<LogSummary, LogError> {
        let cancelled = || {
            cancel.load(Ordering::Relaxed).then(|| {
                LogError::new(LogErrorKind::Cancelled, 0)
                    .with_path(self.final_path.display().to_string())
            })
        };
        let start = Instant::now();
        let mut spill = std::mem::take(&mut *lock(&self.spill));
        if let Some(e) = spill.failed.take() {
            return Err(e);
        }
        let spill_shown = self.spill_path.display().to_string();
        let spill_file = spill.file.take().ok_or_else(|| {
            LogError::usage("the spill file is already closed").with_path(spill_shown.clone())
        })?;

        // The output blocks: spill blocks in order of first pixel, grouped into clusters of
        // overlapping pixel ranges (see `clusters`).
        spill.blocks.sort_by_key(|b| b.first_pixel);
        let clusters = clusters(&spill.blocks);

        // (1) The trie, in preorder, checked against the alphabet; meanwhile the spill blocks
        // are decoded and each cluster's pixels put in order.
        let map =
            map_spill(&spill_file, spill.len).map_err(|e| e.with_path(spill_shown.clone()))?;
        let spill_bytes: &[u8] = map.as_deref().unwrap_or(&[]);
        let n_pixels = u32::try_from(self.n_pixels).unwrap_or(u32::MAX);
        // Node ids of the spill are builder ids, all handed out (checked by `submit`).
        let builder_ids = self.trie.ids().bound();
        let builder = std::mem::take(&mut self.trie);
        let (finished, prepared) = rayon::join(
            || builder.finish_checked(),
            || -> Result<_, LogError> {
                let views = spill
                    .blocks
                    .par_iter()
                    .map(|b| {
                        let bytes = &spill_bytes[b.offset as usize..(b.offset + b.len) as usize];
                        BlockView::decode(bytes, b.offset, n_pixels, builder_ids)
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                // Every final block as (cluster, range of the cluster's merged pixel order);
                // block numbers follow this order, so the file does not depend on the
                // thread count.
                let orders: Vec<Vec<(u32, u32)>> = clusters
                    .par_iter()
                    .map(|c| merged_order(&views[c.blocks.clone()]))
                    .collect();
                Ok((views, orders))
            },
        );
        let mut trie = finished;
        let perm = std::mem::take(&mut trie.perm);
        let unreachable = trie.unreachable;
        if unreachable > 0 {
            return Err(LogError::usage(format!(
                "{unreachable} trie node(s) are not reachable from the root: a child was made \
                 of a node id this writer's trie never made"
            ))
            .with_path(self.final_path.display().to_string()));
        }
        let shapes = self.check_trie(&trie)?;
        if let Some(e) = cancelled() {
            return Err(e);
        }
        let trie_done = Instant::now();
        let (views, orders) = prepared.map_err(|e| e.with_path(spill_shown.clone()))?;
        let n_out_blocks: u64 = clusters.iter().map(|c| c.out_blocks()).sum();
        let c = &spill.counts;
        let counts = LogCounts {
            pixels: spill.blocks.iter().map(|b| u64::from(b.n_pixels)).sum(),
            entries: spill.blocks.iter().map(|b| b.n_entries).sum(),
            contributions: c.contributions,
            samples: spill.samples,
            trie_nodes: trie.len() as u64,
            distinct_paths: trie.terminals as u64,
            blocks: n_out_blocks,
            nonfinite: c.nonfinite,
            negative: c.negative,
            dropped: c.dropped,
        };
        let header = LogHeader {
            info: self.info.clone(),
            labels: LabelTables {
                objects: self.alphabet.objects.names().to_vec(),
                materials: self.alphabet.materials.names().to_vec(),
                lights: self.alphabet.lights.names().to_vec(),
            },
            mode: self.opts.mode,
            colour: self.opts.colour,
            codec: self.opts.codec,
            policy: self.opts.policy,
            counts,
        };

        // (2) The final file, under its temporary name (removed on every early return).
        let (tmp, file) =
            Temporary::create(&self.final_path, "tmp", OpenOptions::new().write(true)).map_err(
                |e| LogError::io(&e, 0).with_path(self.final_path.display().to_string()),
            )?;
        let tmp_shown = tmp.path().display().to_string();
        let mut out = Out {
            // Small: a block (larger than this) goes from its encoded buffer to the file
            // directly instead of through a copy; frames and padding are buffered.
            w: BufWriter::with_capacity(1 << 16, file),
            pos: 0,
            path: tmp.path(),
        };
        let mut preamble = [0u8; 16];
        preamble[0..8].copy_from_slice(&MAGIC);
        preamble[8..12].copy_from_slice(&VERSION.to_le_bytes());
        out.write(&preamble)?;
        out.pad()?;

        let header_bytes = header.encode();
        let header_offset = out.section(SECTION_HEADER, 0, &header_bytes, header_bytes.len())?;

        let n_nodes = trie.len() as u32;
        let mut plan: Vec<(usize, Range<usize>, u64)> = Vec::with_capacity(n_out_blocks as usize);
        for (ci, c) in clusters.iter().enumerate() {
            let cluster_views = &views[c.blocks.clone()];
            let order = &orders[ci];
            let mut s = 0;
            while s < order.len() {
                let e = (s + c.chunk as usize).min(order.len());
                let entries = order[s..e]
                    .iter()
                    .map(|&(i, k)| u64::from(cluster_views[i as usize].pixels[k as usize].len))
                    .sum();
                plan.push((ci, s..e, entries));
                s = e;
            }
        }
        if plan.len() as u64 != n_out_blocks {
            return Err(LogError::inconsistent(
                format!(
                    "planned {} blocks, expected {n_out_blocks} (a writer bug)",
                    plan.len()
                ),
                out.pos,
            )
            .with_path(tmp_shown.clone()));
        }
        let opts = self.opts;
        let (width, final_shown) = (self.info.width, self.final_path.display().to_string());
        let alphabet = &self.alphabet;
        let trie_ref = &trie;
        let bad_entry = |bad: BadEntry| {
            let (pixel, why) = match bad {
                BadEntry::Unmade { pixel, node } => (
                    pixel,
                    format!(
                        "node id {node} was not made by this writer's trie (node ids are only \
                         meaningful for the writer whose trie made them)"
                    ),
                ),
                BadEntry::Twice { pixel, node, other } => (
                    pixel,
                    format!(
                        "node ids {node} and {other} are one path, made by two trie handles \
                         (a pixel's paths must come from one LocalTrie)"
                    ),
                ),
                BadEntry::Incomplete { pixel, node } => (
                    pixel,
                    format!(
                        "an entry on the node of {}, which is not a complete path (C, \
                         scattering events, then one terminator: L, O or B); a contribution \
                         needs the node of its whole event string",
                        trie_ref.event_string(NodeId(node)).display(alphabet)
                    ),
                ),
            };
            let (x, y) = (pixel % width, pixel / width);
            LogError::usage(format!("pixel ({x}, {y}) (id {pixel}): {why}"))
                .with_path(final_shown.clone())
        };
        let budget = self
            .batch_entries
            .unwrap_or(BATCH_ENTRIES_PER_THREAD * rayon::current_num_threads().max(1) as u64);

        // Then the trie section and the blocks. The trie section (compressed in parallel
        // frames when the blocks are, else raw, as the blocks) is encoded by one worker while
        // the others start on the blocks; blocks are encoded in parallel and written in
        // order, after the trie section, as soon as each one and all before it are done:
        // workers take block numbers in order, and whoever finishes the next one to write
        // writes it and any finished after it. A worker waits before taking a block while
        // the blocks taken but not written hold more than `budget` entries (unless it is the
        // next to write), so memory stays bounded.
        let stream = Mutex::new(Stream {
            synced: 0,
            out: None,
            next_take: 0,
            next_write: 0,
            in_flight: 0,
            done: BTreeMap::new(),
            index: Vec::with_capacity(n_out_blocks as usize),
            sizes: SegmentSizes::default(),
            failed: None,
        });
        let turn = Condvar::new();
        // Writes the trie section, then hands the file to the block writers.
        let mut trie_offset = None;
        let trie_section = || {
            let _wake = WakeOnPanic(&stream, &turn);
            let mut out = out;
            let written = match opts.codec {
                // Raw: straight from the trie's columns, without a copy of the section.
                BlockCodec::Raw => out.section_emitted(SECTION_TRIE, |w| trie.emit_encoded(w)),
                BlockCodec::Zstd(_) => {
                    let raw = trie.encode();
                    match compress_frames(&raw, TRIE_ZSTD_LEVEL) {
                        Ok(z) => out.section(SECTION_TRIE, 1, &z, raw.len()),
                        Err(e) => Err(LogError::io(&e, out.pos).with_path(tmp_shown.clone())),
                    }
                }
            };
            let mut st = lock(&stream);
            match written {
                Ok(at) => {
                    trie_offset = Some(at);
                    st.out = Some(out);
                    st.write_ready();
                }
                Err(e) => {
                    st.failed.get_or_insert(e);
                }
            }
            turn.notify_all();
        };
        // (`encode_out_block` uses no rayon: a worker waiting on `turn` holds up no block.)
        let worker = || {
            // A panic while encoding would leave the other workers waiting for a block that
            // never comes: unwinding marks the stream failed and wakes them (rayon's scope
            // then re-raises the panic).
            let _wake = WakeOnPanic(&stream, &turn);
            loop {
                let (j, (ci, range, entries)) = {
                    let mut st = lock(&stream);
                    loop {
                        if st.failed.is_none()
                            && let Some(e) = cancelled()
                        {
                            st.failed = Some(e);
                            turn.notify_all();
                        }
                        if st.failed.is_some() || st.next_take >= plan.len() {
                            return;
                        }
                        let j = st.next_take;
                        if j == st.next_write || st.in_flight + plan[j].2 <= budget {
                            break;
                        }
                        st = turn.wait(st).unwrap_or_else(|e| e.into_inner());
                    }
                    let j = st.next_take;
                    st.next_take += 1;
                    st.in_flight += plan[j].2;
                    (j, plan[j].clone())
                };
                let c = &clusters[ci];
                let block = encode_out_block(
                    &views[c.blocks.clone()],
                    &orders[ci][range],
                    &perm,
                    &shapes,
                    &opts,
                    n_nodes,
                    j as u32,
                )
                .map_err(&bad_entry);
                let mut st = lock(&stream);
                st.done.insert(j, (block, entries));
                // Only the next block in order unblocks writing (and the waiting workers).
                if j == st.next_write {
                    st.write_ready();
                    turn.notify_all();
                }
            }
        };
        rayon::scope(|s| {
            for _ in 1..rayon::current_num_threads().max(1) {
                s.spawn(|_| worker());
            }
            trie_section();
            worker();
        });
        let Stream {
            out,
            index,
            sizes,
            failed,
            ..
        } = stream.into_inner().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = failed {
            return Err(e);
        }
        let (Some(mut out), Some(trie_offset)) = (out, trie_offset) else {
            return Err(LogError::inconsistent(
                "the trie section was not written (a writer bug)",
                0,
            )
            .with_path(tmp_shown.clone()));
        };
        drop(views);
        // The spill is read: removed now, and its memory released (the map and the file's
        // cached pages: ~1.5 ms for 17 MB on Linux) on a thread of its own while the log is
        // synced and renamed. If no thread can be started, it is released here.
        let _ = self.spill_temp.remove();
        let release = std::thread::Builder::new()
            .name("pathlog-spill-release".into())
            .spawn(move || {
                drop(map);
                drop(spill_file);
            });

        let index_bytes = bincode::serde::encode_to_vec(&index, bincode::config::standard())
            .expect("a block index always encodes");
        let first_block_offset = index.first().map_or(out.pos, |b| b.offset);
        let index_offset = out.section(SECTION_INDEX, 0, &index_bytes, index_bytes.len())?;
        let footer = Footer {
            header_offset,
            trie_offset,
            first_block_offset,
            index_offset,
            n_blocks: index.len() as u64,
            file_len: out.pos + crate::log::format::FOOTER_LEN as u64,
        };
        out.write(&footer.to_bytes())?;
        let file_len = out.pos;
        debug_assert_eq!(file_len, footer.file_len);
        let written = Instant::now();

        // (3) Durably in place under the final name (the last moment to cancel).
        if let Some(e) = cancelled() {
            return Err(e);
        }
        let pos = out.pos;
        let file = out
            .w
            .into_inner()
            .map_err(|e| LogError::io(e.error(), pos).with_path(tmp_shown.clone()))?;
        file.sync_all()
            .map_err(|e| LogError::io(&e, pos).with_path(tmp_shown.clone()))?;
        drop(file);
        // Again: something may have appeared under the name since `create`. Then the
        // rename, and the folder's fsync that makes it durable.
        check_target(&self.final_path)?;
        tmp.persist(&self.final_path)
            .map_err(|e| LogError::io(&e, 0).with_path(self.final_path.display().to_string()))?;
        if let Ok(t) = release {
            let _ = t.join();
        }
        // Where an open file cannot be removed (Windows), it can be now.
        let _ = self.spill_temp.remove();
        let end = Instant::now();
        Ok(LogSummary {
            path: self.final_path.clone(),
            header,
            file_len,
            sizes,
            times: FinishTimes {
                trie: (trie_done - start).as_secs_f64(),
                write: (written - trie_done).as_secs_f64(),
                sync: (end - written).as_secs_f64(),
            },
        })
    }

    /// Checks every event against the event model and the alphabet, and that every node is
    /// a prefix of a complete path; returns each node's shape (see [`node_shapes`]).
    fn check_trie(&self, trie: &FinishedTrie) -> Result<Vec<u8>, LogError> {
        // Each distinct event once; a bad one is named at its first node in preorder.
        let bad: Vec<Option<String>> = trie
            .events
            .iter()
            .map(|e| check_event(e, &self.alphabet).err())
            .collect();
        if bad.iter().all(Option::is_none) {
            return self.shapes(trie);
        }
        let first = trie
            .ranks
            .par_iter()
            .enumerate()
            .skip(1)
            .find_first(|&(_, &r)| bad[r as usize].is_some());
        if let Some((i, &r)) = first {
            let msg = bad[r as usize].as_deref().unwrap_or_default();
            return Err(LogError::usage(format!(
                "trie node {i} ({}): {msg}",
                trie.event_string(NodeId(i as u32)).display(&self.alphabet)
            ))
            .with_path(self.final_path.display().to_string()));
        }
        self.shapes(trie)
    }

    /// [`node_shapes`], its error naming the node.
    fn shapes(&self, trie: &FinishedTrie) -> Result<Vec<u8>, LogError> {
        node_shapes(trie).map_err(|(i, why)| {
            LogError::usage(format!(
                "trie node {i} ({}): {why}",
                trie.event_string(NodeId(i as u32)).display(&self.alphabet)
            ))
            .with_path(self.final_path.display().to_string())
        })
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        if self.finished {
            return;
        }
        // Close the spill before removing it (required on some platforms); the final
        // file's temporary, if any, was removed when `finish` returned.
        lock(&self.spill).file = None;
        let _ = self.spill_temp.remove();
    }
}
