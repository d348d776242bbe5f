//! Constants and fixed structures of the v1 file layout (see `docs/log-format.md`).
//!
//! ```text
//! offset 0   Preamble   16 bytes: magic "PATHLOG\0", version u32 = 1, reserved u32 = 0
//! 64         Section    header  (frame + bincode 2.0.1 `standard()` LogHeader)
//! 64-aligned Section    trie    (frame + columns, usually zstd)
//! 64-aligned Block*     (64-byte BlockHeader + payload), in order of first pixel
//! 64-aligned Section    index   (frame + bincode Vec<BlockIndexEntry>)
//! end - 64   Footer     64 bytes: offsets of the sections, block count, file length, CRC
//! ```
//! Every integer is little-endian; every section and block starts at a multiple of 64 bytes,
//! so raw block columns can be used in place from a memory map.

use serde::{Deserialize, Serialize};

use crate::log::error::{LogError, LogErrorKind};

/// The first 8 bytes of every log.
pub const MAGIC: [u8; 8] = *b"PATHLOG\0";
/// The last 8 bytes' start: the footer's magic.
pub const FOOTER_MAGIC: [u8; 8] = *b"PLOGEND\0";
/// The format version this code writes and reads.
pub const VERSION: u32 = 1;
/// Alignment of every section and block.
pub const ALIGN: u64 = 64;
/// Size of the preamble before padding.
pub const PREAMBLE_LEN: usize = 16;
/// Size of a section frame.
pub const FRAME_LEN: usize = 32;
/// Size of a block header.
pub const BLOCK_HEADER_LEN: usize = 64;
/// Size of the footer.
pub const FOOTER_LEN: usize = 64;

/// Section kinds (the frame's magic).
pub const SECTION_HEADER: [u8; 4] = *b"PLHD";
pub const SECTION_TRIE: [u8; 4] = *b"PLTR";
pub const SECTION_INDEX: [u8; 4] = *b"PLIX";
/// A block header's magic.
pub const BLOCK_MAGIC: [u8; 4] = *b"PLBK";

/// Rounds `n` up to a multiple of [`ALIGN`].
pub fn align_up(n: u64) -> u64 {
    n.div_ceil(ALIGN) * ALIGN
}

/// CRC-32 (IEEE) of `bytes`.
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// Writes the CRC of a fixed structure's bytes `0..len-4` into its last 4 bytes.
fn seal(b: &mut [u8]) {
    let n = b.len() - 4;
    let c = crc32(&b[..n]);
    b[n..].copy_from_slice(&c.to_le_bytes());
}

/// Checks the CRC that [`seal`] wrote into a fixed structure of `len` bytes at the start of
/// `b` (the caller has checked that `b` holds `len` bytes).
fn check_seal(b: &[u8], len: usize, offset: u64) -> Result<(), LogError> {
    let stored = u32_at(b, len - 4);
    let computed = crc32(&b[..len - 4]);
    if stored != computed {
        return Err(LogError::new(
            LogErrorKind::BadCrc { stored, computed },
            offset,
        ));
    }
    Ok(())
}

/// What is stored per pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum LogMode {
    /// Per pixel, one entry per distinct path: the sum of its contributions (lossless for
    /// every LPE).
    #[default]
    Aggregated,
    /// Every contribution with its sample index.
    Samples,
}

/// How colours are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum ColourCodec {
    /// Exact f32 (default, lossless).
    #[default]
    F32,
    /// IEEE half floats; values f16 cannot hold within its relative precision (non-finite,
    /// negative, above 65504, below the smallest normal 6.1e-5 but not 0) are stored exactly
    /// as f32 in an escape list.
    F16,
}

/// How block payloads are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BlockCodec {
    /// Stored as is: readable in place from a memory map.
    Raw,
    /// zstd at this level, after byte-plane shuffling of the fixed-width columns.
    Zstd(i32),
}

/// The default is [`BlockCodec::Raw`]: measured in `benches/log.rs`, raw blocks read and
/// decode 8.3× faster than zstd level 1 for 1.3× the bytes (see docs/log-format.md §8), and
/// re-querying a finished render is what logs are for.
impl Default for BlockCodec {
    fn default() -> Self {
        BlockCodec::Raw
    }
}

impl BlockCodec {
    pub fn tag(self) -> u8 {
        match self {
            BlockCodec::Raw => 0,
            BlockCodec::Zstd(_) => 1,
        }
    }
}

/// What the writer does with non-finite and negative contributions. They are counted either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum ValuePolicy {
    /// Store them as they are (a NaN poisons its path's sum in that pixel, visibly).
    #[default]
    Keep,
    /// Leave them out of the log.
    DropAndCount,
}

/// Render settings and provenance, given by the renderer when it creates a log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct RenderInfo {
    pub width: u32,
    pub height: u32,
    /// Samples per pixel of the full render.
    pub spp: u32,
    /// The sample indices rendered into this log: `[start, end)`.
    pub sample_range: (u32, u32),
    /// The scene file, as given to the renderer.
    pub scene_path: String,
    /// A content hash of the scene (hex), so a log can be matched to its scene.
    pub scene_hash: String,
    /// Mitsuba meaning: 1 = emitters seen directly, 2 = direct lighting, -1 = unbounded.
    pub max_depth: i32,
    pub seed: u64,
    /// The pixel filter, e.g. `box`.
    pub filter: String,
    /// `(x0, y0, x1, y1)`, exclusive ends, if only part of the image was rendered.
    pub crop: Option<(u32, u32, u32, u32)>,
    /// Other settings, by name (sorted, so the header is deterministic).
    pub extra: std::collections::BTreeMap<String, String>,
    /// The writing software, e.g. `pathlog 0.1.0`.
    pub software: String,
}

/// The label tables of the log, in id order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct LabelTables {
    pub objects: Vec<String>,
    pub materials: Vec<String>,
    pub lights: Vec<String>,
}

/// Counts over the whole log, known when it is finished.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct LogCounts {
    /// Pixels with at least one entry or a sample count.
    pub pixels: u64,
    /// Stored entries (aggregated: distinct (pixel, path) pairs; samples: contributions).
    pub entries: u64,
    /// Contributions given to the writer (before aggregation and dropping).
    pub contributions: u64,
    /// Samples rendered (sum of per-pixel sample counts).
    pub samples: u64,
    pub trie_nodes: u64,
    /// Nodes that end a path (L, O or B).
    pub distinct_paths: u64,
    pub blocks: u64,
    /// Contributions with a NaN or infinite channel.
    pub nonfinite: u64,
    /// Contributions with a negative channel (and finite).
    pub negative: u64,
    /// Contributions left out by [`ValuePolicy::DropAndCount`].
    pub dropped: u64,
}

/// The log header (bincode 2.0.1, `config::standard()`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogHeader {
    pub info: RenderInfo,
    pub labels: LabelTables,
    pub mode: LogMode,
    pub colour: ColourCodec,
    pub codec: BlockCodec,
    pub policy: ValuePolicy,
    pub counts: LogCounts,
}

impl LogHeader {
    pub fn encode(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard())
            .expect("a header always encodes")
    }

    /// Decodes a header section's bytes (at file offset `offset`, for errors). Allocation
    /// is bounded by a small multiple of `bytes.len()`: a forged length cannot make it
    /// allocate gigabytes.
    pub fn decode(bytes: &[u8], offset: u64) -> Result<LogHeader, LogError> {
        crate::log::reader::decode_header(bytes, offset)
    }
}

/// The 32-byte frame before each section's bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SectionFrame {
    pub kind: [u8; 4],
    /// 0 raw, 1 zstd.
    pub codec: u8,
    pub stored_len: u64,
    pub raw_len: u64,
    /// CRC-32 of the stored bytes.
    pub crc: u32,
}

impl SectionFrame {
    pub fn to_bytes(&self) -> [u8; FRAME_LEN] {
        let mut b = [0u8; FRAME_LEN];
        b[0..4].copy_from_slice(&self.kind);
        b[4] = self.codec;
        b[8..16].copy_from_slice(&self.stored_len.to_le_bytes());
        b[16..24].copy_from_slice(&self.raw_len.to_le_bytes());
        b[24..28].copy_from_slice(&self.crc.to_le_bytes());
        seal(&mut b);
        b
    }

    pub fn from_bytes(b: &[u8], kind: [u8; 4], offset: u64) -> Result<SectionFrame, LogError> {
        if b.len() < FRAME_LEN {
            return Err(LogError::new(
                LogErrorKind::Truncated {
                    needed: FRAME_LEN as u64,
                    available: b.len() as u64,
                },
                offset,
            ));
        }
        check_seal(b, FRAME_LEN, offset)?;
        if b[0..4] != kind {
            return Err(LogError::inconsistent(
                format!(
                    "expected section {:?}, found {:?}",
                    String::from_utf8_lossy(&kind),
                    String::from_utf8_lossy(&b[0..4])
                ),
                offset,
            ));
        }
        Ok(SectionFrame {
            kind,
            codec: b[4],
            stored_len: u64_at(b, 8),
            raw_len: u64_at(b, 16),
            crc: u32_at(b, 24),
        })
    }
}

/// The 64-byte header of each block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockHeader {
    pub index: u32,
    /// 0 raw, 1 zstd.
    pub codec: u8,
    /// 0 f32, 1 f16.
    pub colour: u8,
    /// 0 aggregated, 1 samples.
    pub mode: u8,
    /// Bytes per node id: 2 or 4.
    pub node_width: u8,
    pub n_pixels: u32,
    pub n_entries: u64,
    pub first_pixel: u32,
    pub last_pixel: u32,
    /// Payload bytes as stored (after the header).
    pub stored_len: u64,
    /// Payload bytes decoded.
    pub raw_len: u64,
    pub n_escapes: u32,
    /// Bytes of the varint pixel column.
    pub pixel_col_len: u32,
    /// CRC-32 of the stored payload.
    pub payload_crc: u32,
}

impl BlockHeader {
    pub fn to_bytes(&self) -> [u8; BLOCK_HEADER_LEN] {
        let mut b = [0u8; BLOCK_HEADER_LEN];
        b[0..4].copy_from_slice(&BLOCK_MAGIC);
        b[4..8].copy_from_slice(&self.index.to_le_bytes());
        b[8] = self.codec;
        b[9] = self.colour;
        b[10] = self.mode;
        b[11] = self.node_width;
        b[12..16].copy_from_slice(&self.n_pixels.to_le_bytes());
        b[16..24].copy_from_slice(&self.n_entries.to_le_bytes());
        b[24..28].copy_from_slice(&self.first_pixel.to_le_bytes());
        b[28..32].copy_from_slice(&self.last_pixel.to_le_bytes());
        b[32..40].copy_from_slice(&self.stored_len.to_le_bytes());
        b[40..48].copy_from_slice(&self.raw_len.to_le_bytes());
        b[48..52].copy_from_slice(&self.n_escapes.to_le_bytes());
        b[52..56].copy_from_slice(&self.pixel_col_len.to_le_bytes());
        b[56..60].copy_from_slice(&self.payload_crc.to_le_bytes());
        seal(&mut b);
        b
    }

    /// Parses and checks a block header (magic, CRC, field ranges). `offset` is its file
    /// offset, for errors.
    pub fn from_bytes(b: &[u8], offset: u64) -> Result<BlockHeader, LogError> {
        if b.len() < BLOCK_HEADER_LEN {
            return Err(LogError::new(
                LogErrorKind::Truncated {
                    needed: BLOCK_HEADER_LEN as u64,
                    available: b.len() as u64,
                },
                offset,
            ));
        }
        if b[0..4] != BLOCK_MAGIC {
            return Err(LogError::inconsistent(
                "no block header here (bad block magic)",
                offset,
            ));
        }
        check_seal(b, BLOCK_HEADER_LEN, offset)?;
        let h = BlockHeader {
            index: u32_at(b, 4),
            codec: b[8],
            colour: b[9],
            mode: b[10],
            node_width: b[11],
            n_pixels: u32_at(b, 12),
            n_entries: u64_at(b, 16),
            first_pixel: u32_at(b, 24),
            last_pixel: u32_at(b, 28),
            stored_len: u64_at(b, 32),
            raw_len: u64_at(b, 40),
            n_escapes: u32_at(b, 48),
            pixel_col_len: u32_at(b, 52),
            payload_crc: u32_at(b, 56),
        };
        let bad = |m: &str| Err(LogError::inconsistent(m.to_string(), offset).in_block(h.index));
        if h.codec > 1 || h.colour > 1 || h.mode > 1 || !matches!(h.node_width, 2 | 4) {
            return bad("unknown codec, colour, mode or node width in block header");
        }
        if h.first_pixel > h.last_pixel && h.n_pixels > 0 {
            return bad("first pixel after last pixel");
        }
        if u64::from(h.n_escapes) > h.n_entries {
            return bad("more escapes than entries");
        }
        Ok(h)
    }
}

/// The 64-byte footer at the end of a finished log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footer {
    pub header_offset: u64,
    pub trie_offset: u64,
    pub first_block_offset: u64,
    pub index_offset: u64,
    pub n_blocks: u64,
    pub file_len: u64,
}

impl Footer {
    pub fn to_bytes(&self) -> [u8; FOOTER_LEN] {
        let mut b = [0u8; FOOTER_LEN];
        b[0..8].copy_from_slice(&FOOTER_MAGIC);
        b[8..16].copy_from_slice(&self.header_offset.to_le_bytes());
        b[16..24].copy_from_slice(&self.trie_offset.to_le_bytes());
        b[24..32].copy_from_slice(&self.first_block_offset.to_le_bytes());
        b[32..40].copy_from_slice(&self.index_offset.to_le_bytes());
        b[40..48].copy_from_slice(&self.n_blocks.to_le_bytes());
        b[48..56].copy_from_slice(&self.file_len.to_le_bytes());
        b[56..60].copy_from_slice(&VERSION.to_le_bytes());
        seal(&mut b);
        b
    }

    pub fn from_bytes(b: &[u8], offset: u64) -> Result<Footer, LogError> {
        if b.len() < FOOTER_LEN || b[0..8] != FOOTER_MAGIC {
            return Err(LogError::inconsistent(
                "no footer: the log is truncated or was not finished",
                offset,
            ));
        }
        check_seal(b, FOOTER_LEN, offset)?;
        let version = u32_at(b, 56);
        if version != VERSION {
            return Err(LogError::new(LogErrorKind::UnknownVersion(version), offset));
        }
        Ok(Footer {
            header_offset: u64_at(b, 8),
            trie_offset: u64_at(b, 16),
            first_block_offset: u64_at(b, 24),
            index_offset: u64_at(b, 32),
            n_blocks: u64_at(b, 40),
            file_len: u64_at(b, 48),
        })
    }
}

/// One block in the trailing index.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BlockIndexEntry {
    /// File offset of the block header.
    pub offset: u64,
    /// Block header + stored payload, in bytes (without alignment padding).
    pub len: u64,
    pub first_pixel: u32,
    pub last_pixel: u32,
    pub n_pixels: u32,
    pub n_entries: u64,
}

pub fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

pub fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// Appends `v` as an unsigned LEB128 varint.
pub fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Reads an unsigned LEB128 varint at `*pos`, advancing it; `None` if malformed or cut off.
pub fn get_varint(b: &[u8], pos: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..70).step_by(7) {
        let byte = *b.get(*pos)?;
        *pos += 1;
        if shift == 63 && byte > 1 {
            return None;
        }
        v |= u64::from(byte & 0x7f) << shift;
        if byte & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_round_trip_and_reject_garbage() {
        let mut out = Vec::new();
        let vals = [0u64, 1, 127, 128, 300, u32::MAX as u64, u64::MAX];
        for &v in &vals {
            put_varint(&mut out, v);
        }
        let mut pos = 0;
        for &v in &vals {
            assert_eq!(get_varint(&out, &mut pos), Some(v));
        }
        assert_eq!(pos, out.len());
        assert_eq!(get_varint(&[0x80, 0x80], &mut 0), None);
        assert_eq!(get_varint(&[0xff; 11], &mut 0), None);
    }

    #[test]
    fn frames_detect_corruption() {
        let f = SectionFrame {
            kind: SECTION_TRIE,
            codec: 1,
            stored_len: 10,
            raw_len: 20,
            crc: 7,
        };
        let mut b = f.to_bytes();
        assert_eq!(SectionFrame::from_bytes(&b, SECTION_TRIE, 0).unwrap(), f);
        b[9] ^= 1;
        assert!(matches!(
            SectionFrame::from_bytes(&b, SECTION_TRIE, 0)
                .unwrap_err()
                .kind,
            LogErrorKind::BadCrc { .. }
        ));
    }

    #[test]
    fn header_round_trips() {
        let h = LogHeader {
            info: RenderInfo {
                width: 4,
                height: 3,
                spp: 16,
                sample_range: (0, 16),
                scene_path: "cbox.xml".into(),
                ..RenderInfo::default()
            },
            labels: LabelTables {
                objects: vec!["floor".into()],
                materials: vec![],
                lights: vec!["key".into()],
            },
            mode: LogMode::Aggregated,
            colour: ColourCodec::F32,
            codec: BlockCodec::Zstd(3),
            policy: ValuePolicy::Keep,
            counts: LogCounts::default(),
        };
        let bytes = h.encode();
        assert_eq!(LogHeader::decode(&bytes, 0).unwrap(), h);
        assert!(LogHeader::decode(&bytes[..bytes.len() - 1], 0).is_err());
    }
}
