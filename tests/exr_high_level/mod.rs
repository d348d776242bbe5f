//! The EXR writer as it was before `pathlog::image::write_exr` moved to exr's block API: a
//! copy of every layer into one `FlatSamples` vector per channel, then exr's high-level
//! image writer. Kept only so tests can check the block writer against it file for file and
//! `examples/exr_write_speed.rs` can time both in one run (and [`mix`] makes their pixels). Input validation is left out (the
//! callers pass valid layers); the file is written in place, not through a temporary name.
//!
//! Use with `mod exr_high_level;` (tests) or `#[path = ".../tests/exr_high_level/mod.rs"]`.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::Path;

use exr::prelude::{
    AnyChannel, AnyChannels, AttributeValue, Encoding, FlatSamples, Image, ImageAttributes,
    IntegerBounds, Layer as ExrLayer, LayerAttributes, Text, WritableImage, f16,
};
use pathlog::image::{Compression, ExrOptions, Layer};
use smallvec::SmallVec;

/// A 64-bit mix (MurmurHash3's fmix64, as `benches/common`'s `hash`) for the pixels of the
/// tests and the example.
pub fn mix(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51_afd7_ed55_8ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    x ^ (x >> 33)
}

fn text(s: &str) -> Text {
    Text::from_slice_unchecked(s.as_bytes())
}

/// Writes `layers` and `attributes` to `path` the old way; the error is exr's message.
pub fn write_exr_high_level(
    path: &Path,
    width: u32,
    height: u32,
    layers: &[Layer<'_>],
    attributes: &[(String, String)],
    opts: &ExrOptions,
) -> Result<(), String> {
    let mut other: HashMap<Text, AttributeValue> = HashMap::new();
    for (k, v) in attributes {
        other.insert(text(k), AttributeValue::Text(text(v)));
    }
    let mut channels: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    for l in layers {
        for (c, suffix) in ["R", "G", "B"].iter().enumerate() {
            let name = match l.name {
                Some(n) => format!("{n}.{suffix}"),
                None => (*suffix).to_string(),
            };
            let samples = if opts.half {
                FlatSamples::F16(l.pixels.iter().map(|p| f16::from_f32(p[c])).collect())
            } else {
                FlatSamples::F32(l.pixels.iter().map(|p| p[c]).collect())
            };
            channels.push(AnyChannel::new(text(&name), samples));
        }
    }
    let encoding = Encoding {
        compression: match opts.compression {
            Compression::None => exr::compression::Compression::Uncompressed,
            Compression::Rle => exr::compression::Compression::RLE,
            Compression::Zip => exr::compression::Compression::ZIP16,
            Compression::Piz => exr::compression::Compression::PIZ,
        },
        blocks: exr::image::Blocks::ScanLines,
        line_order: exr::meta::attribute::LineOrder::Increasing,
    };
    let size = (width as usize, height as usize);
    let layer = ExrLayer::new(
        size,
        LayerAttributes::default(),
        encoding,
        AnyChannels::sort(channels),
    );
    let mut image_attributes = ImageAttributes::new(IntegerBounds::from_dimensions(size));
    image_attributes.other = other;
    let image = Image::new(image_attributes, layer);
    image.write().to_file(path).map_err(|e| e.to_string())
}
