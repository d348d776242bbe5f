//! Multi-layer EXR output shared by the evaluator and the tracer's beauty image.
//!
//! One single-part scan-line file (increasing line order) whose channels are `R`, `G`, `B` for a plain (unnamed)
//! layer and `name.R`, `name.G`, `name.B` for each named layer — the layout OpenEXR and
//! OpenImageIO read as layers. String attributes go into the header. The file is written
//! under a temporary name in the same folder ([`crate::tempfile`]), synced and renamed, so a
//! failed or interrupted write never leaves a partial image under the final name.
//!
//! Writing goes through exr's block API: each scan-line block is filled straight from the
//! layers' pixels when the compressor asks for it, so memory stays at the few blocks in
//! flight instead of a per-channel copy of every layer (800 MB for 32 layers of 1920 × 1080,
//! whose page faults alone cost about as much as the compression).

use std::collections::{BTreeMap, HashMap};
use std::fs::OpenOptions;
use std::io::BufWriter;
use std::path::Path;

use exr::block::writer::ChunksWriter;
use exr::block::{BlockIndex, UncompressedBlock};
use exr::meta::attribute::{ChannelDescription, ChannelList, LineOrder, SampleType};
use exr::meta::header::Header;
use exr::meta::{BlockDescription, compute_chunk_count};
use exr::prelude::{
    AttributeValue, FlatSamples, ImageAttributes, IntegerBounds, LayerAttributes, ReadChannels,
    ReadLayers, Text, Vec2, f16, read,
};
use smallvec::{SmallVec, smallvec};

use crate::tempfile::Temporary;

/// One RGB layer to write.
#[derive(Debug, Clone, Copy)]
pub struct Layer<'a> {
    /// `None`: the plain `R`, `G`, `B` channels (at most one such layer); otherwise the
    /// channels `name.R`, `name.G`, `name.B`.
    pub name: Option<&'a str>,
    /// `width × height` pixels, row-major, top row first.
    pub pixels: &'a [[f32; 3]],
}

/// EXR compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    None,
    /// Run-length (lossless, after OpenEXR's byte split and delta predictor): about 4× faster
    /// to write than ZIP or PIZ with the `exr` crate, files within about 1.3× of ZIP's on
    /// renders (README, "Evaluator"). The default.
    #[default]
    Rle,
    /// ZIP over blocks of 16 scan lines (lossless, smallest, slow to write).
    Zip,
    /// PIZ wavelet (lossless; the usual choice for noisy renders, slow to write here).
    Piz,
}

/// How the file is written.
#[derive(Debug, Clone, Copy, Default)]
pub struct ExrOptions {
    /// Half-float channels instead of f32 (values above 65504 become infinite). Default:
    /// false.
    pub half: bool,
    /// Default: [`Compression::Rle`].
    pub compression: Compression,
}

/// Why an image could not be written or read. Every variant names the file.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ImageError {
    #[error("{path}: {detail}")]
    Invalid { path: String, detail: String },
    #[error("{path}: cannot write the EXR image: {detail}")]
    Write { path: String, detail: String },
    #[error("{path}: cannot read the EXR image: {detail}")]
    Read { path: String, detail: String },
}

/// Whether `name` may prefix EXR channels here: ASCII letters, digits, `_`, `-`; not empty.
fn layer_name_ok(name: &str) -> bool {
    !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

fn text(s: &str) -> Text {
    // EXR strings are byte strings; UTF-8 is what OpenEXR and OpenImageIO expect in them.
    Text::from_slice_unchecked(s.as_bytes())
}

/// Writes `layers` (each `width × height` pixels) and the string `attributes` to `path`.
///
/// # Errors
/// [`ImageError::Invalid`] for an empty image, a pixel buffer of the wrong size, a bad or
/// repeated layer name, more than one plain layer, no layers, or an attribute name that is
/// not printable ASCII; [`ImageError::Write`] if the file cannot be written.
pub fn write_exr(
    path: &Path,
    width: u32,
    height: u32,
    layers: &[Layer<'_>],
    attributes: &[(String, String)],
    opts: &ExrOptions,
) -> Result<(), ImageError> {
    let shown = path.display().to_string();
    let invalid = |detail: String| ImageError::Invalid {
        path: shown.clone(),
        detail,
    };
    if width == 0 || height == 0 {
        return Err(invalid(format!("the image is empty ({width} × {height})")));
    }
    if layers.is_empty() {
        return Err(invalid("no layers to write".into()));
    }
    let n = width as usize * height as usize;
    let mut seen: Vec<Option<&str>> = Vec::new();
    for l in layers {
        if let Some(name) = l.name
            && !layer_name_ok(name)
        {
            return Err(invalid(format!(
                "layer name `{name}` may only contain ASCII letters, digits, `_` and `-`"
            )));
        }
        if seen.contains(&l.name) {
            return Err(invalid(match l.name {
                Some(name) => format!("layer `{name}` is given twice"),
                None => "more than one plain (unnamed) R,G,B layer".into(),
            }));
        }
        seen.push(l.name);
        if l.pixels.len() != n {
            return Err(invalid(format!(
                "layer `{}` has {} pixels, the image {width} × {height} needs {n}",
                l.name.unwrap_or("(plain)"),
                l.pixels.len()
            )));
        }
    }
    let mut other: HashMap<Text, AttributeValue> = HashMap::new();
    for (k, v) in attributes {
        if k.is_empty() || !k.chars().all(|c| c.is_ascii_graphic()) {
            return Err(invalid(format!(
                "attribute name `{k}` must be non-empty printable ASCII"
            )));
        }
        other.insert(text(k), AttributeValue::Text(text(v)));
    }

    // The header's channel order is exr's (`AnyChannels::sort`: by name, byte-wise), so
    // readers see the same list as from exr's own image writer. Names are unique (checked
    // above), so the sort needs no tie-break.
    let mut channels: Vec<ChannelSource<'_>> = Vec::with_capacity(layers.len() * 3);
    for l in layers {
        for (component, suffix) in ["R", "G", "B"].iter().enumerate() {
            let name = match l.name {
                Some(n) => format!("{n}.{suffix}"),
                None => (*suffix).to_string(),
            };
            channels.push(ChannelSource {
                name: text(&name),
                pixels: l.pixels,
                component,
            });
        }
    }
    channels.sort_unstable_by(|a, b| a.name.cmp(&b.name));
    let sample_type = if opts.half {
        SampleType::F16
    } else {
        SampleType::F32
    };
    let descriptions: SmallVec<[ChannelDescription; 5]> = channels
        .iter()
        .map(|c| ChannelDescription {
            name: c.name.clone(),
            sample_type,
            // What `AnyChannel::new` picks, so lossy codecs (none used here) and readers
            // see the same flags as before.
            quantize_linearly: ChannelDescription::guess_quantization_linearity(&c.name),
            sampling: Vec2(1, 1),
        })
        .collect();
    let compression = match opts.compression {
        Compression::None => exr::compression::Compression::Uncompressed,
        Compression::Rle => exr::compression::Compression::RLE,
        Compression::Zip => exr::compression::Compression::ZIP16,
        Compression::Piz => exr::compression::Compression::PIZ,
    };
    let size = Vec2(width as usize, height as usize);
    // Scan lines top to bottom: what compositing packages expect of a flat image.
    let blocks = BlockDescription::ScanLines;
    let mut shared_attributes = ImageAttributes::new(IntegerBounds::from_dimensions(size));
    // The strings stay image (shared) attributes, where the high-level writer put them.
    shared_attributes.other = other;
    let header = Header {
        channels: ChannelList::new(descriptions),
        compression,
        blocks,
        chunk_count: compute_chunk_count(compression, size, blocks),
        line_order: LineOrder::Increasing,
        layer_size: size,
        shared_attributes,
        own_attributes: LayerAttributes::default(),
        deep: false,
        deep_data_version: None,
        max_samples_per_pixel: None,
    };

    let write_error = |detail: String| ImageError::Write {
        path: shown.clone(),
        detail,
    };
    // Removed on every early return (dropped), and by a signal handler's `remove_all`.
    let (tmp, file) = Temporary::create(path, "tmp", OpenOptions::new().read(true).write(true))
        .map_err(|e| write_error(e.to_string()))?;
    let mut out = BufWriter::new(file);
    exr::block::write(&mut out, smallvec![header], true, |meta, writer| {
        // Lazily, one block per step: the compressor keeps only a few blocks in flight,
        // so memory stays at a few blocks instead of a copy of the image.
        let blocks =
            meta.enumerate_ordered_header_block_indices()
                .map(|(index_in_header, index)| {
                    let data = block_bytes(&channels, width as usize, opts.half, index);
                    (index_in_header, UncompressedBlock { index, data })
                });
        match writer.parallel_blocks_compressor(&meta) {
            Some(mut compressor) => {
                for (i, block) in blocks {
                    compressor.add_block_to_compression_queue(i, block)?;
                }
            }
            // No thread pool, or uncompressed (nothing to do in parallel).
            None => {
                let mut compressor = writer.sequential_blocks_compressor(&meta);
                for (i, block) in blocks {
                    compressor.compress_block(i, block)?;
                }
            }
        }
        Ok(())
    })
    .map_err(|e| write_error(e.to_string()))?;
    // Flushed and synced before the rename: a crash leaves the old image or the new one.
    let mut file = out
        .into_inner()
        .map_err(|e| write_error(e.error().to_string()))?;
    sort_header_attributes(&mut file, attributes).map_err(|e| write_error(e.to_string()))?;
    file.sync_all().map_err(|e| write_error(e.to_string()))?;
    drop(file);
    tmp.persist(path).map_err(|e| write_error(e.to_string()))
}

/// Puts the string attributes of `attributes` into name order in the header of the
/// single-part EXR `file` just written, so the same image is the same bytes on every run:
/// exr writes them in the order of a `HashMap` (random per process), after its own
/// attributes. The header keeps its length (the attributes trade places), so the offset
/// table after it stays valid.
fn sort_header_attributes(
    file: &mut std::fs::File,
    attributes: &[(String, String)],
) -> std::io::Result<()> {
    use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
    let bad = |what: &str| std::io::Error::other(format!("header as written: {what}"));
    file.seek(SeekFrom::Start(0))?;
    let mut r = BufReader::new(&mut *file);
    let mut magic = [0u8; 8];
    r.read_exact(&mut magic)?;
    let mut pos = 8u64;
    // (start, bytes) of each of our attributes, in file order.
    let mut ours: Vec<(u64, Vec<u8>)> = Vec::new();
    loop {
        let mut attr = Vec::new();
        r.read_until(0, &mut attr)?;
        if attr.last() != Some(&0) {
            return Err(bad("ends inside an attribute name"));
        }
        if attr.len() == 1 {
            break; // the empty name that ends the header
        }
        let name_len = attr.len() - 1;
        r.read_until(0, &mut attr)?;
        let mut size = [0u8; 4];
        r.read_exact(&mut size)?;
        attr.extend_from_slice(&size);
        let size = usize::try_from(i32::from_le_bytes(size)).map_err(|_| bad("negative size"))?;
        let at = attr.len();
        attr.resize(at + size, 0);
        r.read_exact(&mut attr[at..])?;
        let name = &attr[..name_len];
        let len = attr.len() as u64;
        if attributes.iter().any(|(k, _)| k.as_bytes() == name) {
            ours.push((pos, attr));
        }
        pos += len;
    }
    drop(r);
    let Some(&(start, _)) = ours.first() else {
        return Ok(());
    };
    let contiguous = ours
        .windows(2)
        .all(|w| w[0].0 + w[0].1.len() as u64 == w[1].0);
    if !contiguous {
        return Err(bad("the string attributes are not written together"));
    }
    let name_of = |a: &[u8]| a.split(|&b| b == 0).next().unwrap_or(&[]).to_vec();
    ours.sort_by_key(|(_, a)| name_of(a));
    let bytes: Vec<u8> = ours.into_iter().flat_map(|(_, a)| a).collect();
    file.seek(SeekFrom::Start(start))?;
    file.write_all(&bytes)?;
    file.flush()
}

/// One EXR channel: component `component` of every pixel of a layer.
struct ChannelSource<'a> {
    name: Text,
    pixels: &'a [[f32; 3]],
    component: usize,
}

/// The uncompressed bytes of one scan-line block, as exr lays them out: for each line, for
/// each channel in header order, the line's samples (native-endian; exr converts to
/// little-endian when compressing).
fn block_bytes(
    channels: &[ChannelSource<'_>],
    width: usize,
    half: bool,
    index: BlockIndex,
) -> Vec<u8> {
    let sample_bytes = if half { 2 } else { 4 };
    let (x0, y0) = (index.pixel_position.x(), index.pixel_position.y());
    let (w, h) = (index.pixel_size.width(), index.pixel_size.height());
    let line_bytes = w * sample_bytes;
    let mut data = vec![0_u8; line_bytes * channels.len() * h];
    let mut out = data.chunks_exact_mut(line_bytes);
    for y in y0..y0 + h {
        // In bounds: the header's size is `width × height` and every layer was checked to
        // hold that many pixels.
        let start = y * width + x0;
        for (c, dst) in channels.iter().zip(&mut out) {
            let row = &c.pixels[start..start + w];
            let k = c.component;
            if half {
                for (d, p) in dst.chunks_exact_mut(2).zip(row) {
                    d.copy_from_slice(&f16::from_f32(p[k]).to_ne_bytes());
                }
            } else {
                for (d, p) in dst.chunks_exact_mut(4).zip(row) {
                    d.copy_from_slice(&p[k].to_ne_bytes());
                }
            }
        }
    }
    data
}

/// An EXR file read back: every channel as f32 and the string attributes.
#[derive(Debug, Clone, Default)]
pub struct ExrContents {
    pub width: u32,
    pub height: u32,
    /// Channel name → `width × height` values.
    pub channels: BTreeMap<String, Vec<f32>>,
    /// String attributes of the header (other attribute types are left out).
    pub attributes: BTreeMap<String, String>,
    /// Whether the channels are half floats (the first channel's type).
    pub half: bool,
}

/// The string attributes of an EXR file's headers, read without its pixels.
///
/// # Errors
/// [`ImageError::Read`] if the file cannot be opened or is not an EXR image.
pub fn read_exr_attributes(path: &Path) -> Result<BTreeMap<String, String>, ImageError> {
    let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|e| ImageError::Read {
        path: path.display().to_string(),
        detail: e.to_string(),
    })?;
    let mut out = BTreeMap::new();
    for h in &meta.headers {
        for (k, v) in h
            .shared_attributes
            .other
            .iter()
            .chain(&h.own_attributes.other)
        {
            if let AttributeValue::Text(t) = v {
                out.insert(
                    String::from_utf8_lossy(k.as_slice()).into_owned(),
                    String::from_utf8_lossy(t.as_slice()).into_owned(),
                );
            }
        }
    }
    Ok(out)
}

/// Reads every channel of the first part of an EXR file (for tests and tools).
pub fn read_exr(path: &Path) -> Result<ExrContents, ImageError> {
    let shown = path.display().to_string();
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| ImageError::Read {
            path: shown,
            detail: e.to_string(),
        })?;
    let layer = &image.layer_data;
    let mut out = ExrContents {
        width: layer.size.0 as u32,
        height: layer.size.1 as u32,
        ..ExrContents::default()
    };
    for (i, c) in layer.channel_data.list.iter().enumerate() {
        if i == 0 {
            out.half = matches!(c.sample_data, FlatSamples::F16(_));
        }
        out.channels
            .insert(c.name.to_string(), c.sample_data.values_as_f32().collect());
    }
    let string_of = |v: &AttributeValue| match v {
        AttributeValue::Text(t) => Some(String::from_utf8_lossy(t.as_slice()).into_owned()),
        _ => None,
    };
    for (k, v) in image
        .attributes
        .other
        .iter()
        .chain(layer.attributes.other.iter())
    {
        if let Some(s) = string_of(v) {
            out.attributes
                .insert(String::from_utf8_lossy(k.as_slice()).into_owned(), s);
        }
    }
    Ok(out)
}
