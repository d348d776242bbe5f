//! The block-level EXR writer (`pathlog::image::write_exr`) against the expected pixels and
//! against the high-level exr writer it replaced (`exr_high_level`): decoded channels,
//! attributes, headers and the decompressed blocks of both files, for f32 and f16, every
//! compression, one layer, a plain layer, many layers, and sizes whose height is not a
//! multiple of the ZIP (16) or PIZ (32) block height.

mod exr_high_level;

use std::path::{Path, PathBuf};

use exr::block::UncompressedBlock;
use exr::meta::MetaData;
use exr::prelude::f16;
use pathlog::image::{self, Compression, ExrContents, ExrOptions, Layer};

const COMPRESSIONS: [Compression; 4] = [
    Compression::None,
    Compression::Rle,
    Compression::Zip,
    Compression::Piz,
];

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p =
            std::env::temp_dir().join(format!("pathlog-exr-blocks-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Pixels of layer `seed`: flat runs (so RLE and ZIP have something to do), noise over many
/// magnitudes and signs, and the awkward values: zeros of both signs, f32 and f16
/// subnormals, values above f16's range, infinities and a NaN.
fn pixels(w: u32, h: u32, seed: u64) -> Vec<[f32; 3]> {
    let special = [
        0.0,
        -0.0,
        1.0e-40,
        3.0e-6,
        65504.0,
        65520.0,
        1.0e6,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        -2.5,
        0.1,
    ];
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let mut p = [0.0f32; 3];
            for (c, v) in p.iter_mut().enumerate() {
                let r = exr_high_level::mix(seed * 1_000_003 + u64::from(i) * 3 + c as u64);
                *v = if (x / 5 + y / 3 + c as u32).is_multiple_of(3) {
                    0.25 * c as f32
                } else if r.is_multiple_of(17) {
                    special[(r >> 8) as usize % special.len()]
                } else {
                    let m = ((r >> 16) & 0xffff) as f32 / 65536.0;
                    let e = ((r >> 40) % 24) as i32 - 12;
                    let s = if r & 1 == 0 { 1.0 } else { -1.0 };
                    s * m * 2f32.powi(e)
                };
            }
            p
        })
        .collect()
}

/// What reading a channel back gives: the value itself, or its f16 rounding.
fn expected(v: f32, half: bool) -> u32 {
    if half {
        f16::from_f32(v).to_f32().to_bits()
    } else {
        v.to_bits()
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Every decompressed block of the file, in file order, through exr's block reader.
fn blocks(path: &Path) -> Vec<UncompressedBlock> {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let reader = exr::block::read(file, true).unwrap();
    let meta = reader.meta_data().clone();
    reader
        .all_chunks(true)
        .unwrap()
        .map(|chunk| UncompressedBlock::decompress_chunk(chunk.unwrap(), &meta, true).unwrap())
        .collect()
}

fn check_contents(
    back: &ExrContents,
    w: u32,
    h: u32,
    layers: &[(Option<&str>, Vec<[f32; 3]>)],
    attrs: &[(String, String)],
    half: bool,
    what: &str,
) {
    assert_eq!((back.width, back.height), (w, h), "{what}");
    assert_eq!(back.half, half, "{what}");
    assert_eq!(back.channels.len(), layers.len() * 3, "{what}");
    for (name, px) in layers {
        for (c, suffix) in ["R", "G", "B"].iter().enumerate() {
            let ch = match name {
                Some(n) => format!("{n}.{suffix}"),
                None => (*suffix).to_string(),
            };
            let want: Vec<u32> = px.iter().map(|p| expected(p[c], half)).collect();
            assert!(bits(&back.channels[&ch]) == want, "{what}: channel {ch}");
        }
    }
    assert_eq!(back.attributes.len(), attrs.len(), "{what}");
    for (k, v) in attrs {
        assert_eq!(&back.attributes[k], v, "{what}: attribute {k}");
    }
}

/// Writes `layers` with both writers under every compression and precision and checks the
/// new file against the expected pixels and against the old file.
fn compare_writers(tag: &str, w: u32, h: u32, names: &[Option<&str>], attrs: &[(String, String)]) {
    let dir = TempDir::new(tag);
    let layers: Vec<(Option<&str>, Vec<[f32; 3]>)> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (*n, pixels(w, h, i as u64 + 1)))
        .collect();
    let refs: Vec<Layer<'_>> = layers
        .iter()
        .map(|(name, px)| Layer {
            name: *name,
            pixels: px,
        })
        .collect();
    for half in [false, true] {
        for compression in COMPRESSIONS {
            let what = format!("{tag} {w}×{h} {compression:?} half={half}");
            let opts = ExrOptions { half, compression };
            let new = dir.path(&format!("new-{compression:?}-{half}.exr"));
            let old = dir.path(&format!("old-{compression:?}-{half}.exr"));
            image::write_exr(&new, w, h, &refs, attrs, &opts).unwrap();
            exr_high_level::write_exr_high_level(&old, w, h, &refs, attrs, &opts).unwrap();

            let back = image::read_exr(&new).unwrap();
            check_contents(&back, w, h, &layers, attrs, half, &what);
            let back_old = image::read_exr(&old).unwrap();
            assert!(
                back.channels
                    .iter()
                    .zip(&back_old.channels)
                    .all(|(a, b)| a.0 == b.0 && bits(a.1) == bits(b.1)),
                "{what}: channels differ from the old writer's"
            );
            assert_eq!(back.attributes, back_old.attributes, "{what}");

            // The headers as exr parses them (pedantically): channels with their types and
            // flags, compression, blocks, line order, chunk count, both attribute sets.
            let meta_new = MetaData::read_from_file(&new, true).unwrap();
            let meta_old = MetaData::read_from_file(&old, true).unwrap();
            assert_eq!(meta_new.headers, meta_old.headers, "{what}");
            assert_eq!(meta_new.requirements, meta_old.requirements, "{what}");
            assert_eq!(meta_new.headers.len(), 1, "{what}");
            // (A reader cannot tell image from layer attributes in a single-part file: exr
            // reads the strings back as layer attributes, from both files alike.)
            let h = &meta_new.headers[0];
            assert_eq!(
                h.shared_attributes.other.len() + h.own_attributes.other.len(),
                attrs.len(),
                "{what}"
            );
            assert_eq!(
                blocks(&new),
                blocks(&old),
                "{what}: decompressed blocks differ"
            );

            // The attributes are written in HashMap order, so only files with at most one
            // attribute can be compared byte for byte; then they must be equal.
            if attrs.len() <= 1 {
                let (a, b) = (std::fs::read(&new).unwrap(), std::fs::read(&old).unwrap());
                assert!(
                    a == b,
                    "{what}: files differ ({} and {} bytes)",
                    a.len(),
                    b.len()
                );
            }
        }
    }
}

fn attrs(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

#[test]
fn one_named_layer_matches_the_old_writer() {
    let a = attrs(&[("pathlog.log", "/x/y.plog")]);
    compare_writers("one", 37, 23, &[Some("diffuse")], &a);
    compare_writers("one-tall", 19, 50, &[Some("diffuse")], &a);
    compare_writers("one-pixel", 1, 1, &[Some("d")], &[]);
}

#[test]
fn plain_layer_matches_the_old_writer() {
    compare_writers("plain", 37, 23, &[None], &[]);
    compare_writers("plain-tall", 3, 97, &[None], &attrs(&[("a", "ö")]));
}

#[test]
fn many_layers_match_the_old_writer() {
    let names: Vec<String> = (0..24).map(|i| format!("layer_{i:02}-x")).collect();
    let mut layers: Vec<Option<&str>> = names.iter().map(|n| Some(n.as_str())).collect();
    // Out of order, with names that sort around the plain channels and each other.
    layers.insert(5, None);
    layers.push(Some("A"));
    layers.push(Some("Z"));
    layers.push(Some("b"));
    let a = attrs(&[
        ("pathlog.layer.diffuse.expr", "C<RD'flöor'>L"),
        ("pathlog.log", "/x/y.plog"),
        ("pathlog.spp", "16"),
    ]);
    compare_writers("many", 37, 23, &layers, &a);
    compare_writers("many-wide", 130, 35, &layers[..9], &a[..1]);
}

/// The same image is the same bytes, whatever order its string attributes come in and
/// whichever run writes it (exr itself writes them in a per-process random `HashMap` order):
/// they are in name order in the header, which exr still reads pedantically.
#[test]
fn string_attributes_are_written_in_name_order() {
    let dir = TempDir::new("attr-order");
    let px = pixels(21, 9, 3);
    let layers = [
        Layer {
            name: None,
            pixels: &px,
        },
        Layer {
            name: Some("direct"),
            pixels: &px,
        },
    ];
    let names: Vec<String> = (0..12)
        .map(|i| format!("pathlog.n{:02}", (i * 7) % 12))
        .collect();
    let forward: Vec<(String, String)> = names
        .iter()
        .enumerate()
        .map(|(i, k)| (k.clone(), "v".repeat(i + 1)))
        .collect();
    let mut backward = forward.clone();
    backward.reverse();
    for compression in COMPRESSIONS {
        let opts = ExrOptions {
            half: false,
            compression,
        };
        let mut files = Vec::new();
        for (i, a) in [&forward, &backward, &forward].into_iter().enumerate() {
            let p = dir.path(&format!("{compression:?}-{i}.exr"));
            image::write_exr(&p, 21, 9, &layers, a, &opts).unwrap();
            files.push(std::fs::read(&p).unwrap());
            let meta = MetaData::read_from_file(&p, true).unwrap();
            let h = &meta.headers[0];
            assert_eq!(
                h.shared_attributes.other.len() + h.own_attributes.other.len(),
                names.len()
            );
            let back = image::read_exr(&p).unwrap();
            assert_eq!(back.attributes.len(), names.len(), "{compression:?}");
            for (k, v) in &forward {
                assert_eq!(back.attributes.get(k), Some(v), "{compression:?} {k}");
            }
        }
        assert!(
            files[0] == files[1] && files[1] == files[2],
            "{compression:?}"
        );
        let at = |k: &str| {
            let needle = format!("{k}\0string\0");
            files[0]
                .windows(needle.len())
                .position(|w| w == needle.as_bytes())
                .unwrap_or_else(|| panic!("{k} not in the header"))
        };
        let mut sorted = names.clone();
        sorted.sort();
        let positions: Vec<usize> = sorted.iter().map(|k| at(k)).collect();
        assert!(positions.windows(2).all(|w| w[0] < w[1]), "{positions:?}");
    }
}
