//! Golden v1 logs: files written by this version of pathlog, kept in `tests/data/log/`, that
//! every later reader must still open and read to the same contents.
//!
//! The contents are regenerated here from a deterministic recipe and compared entry by entry
//! with what the golden file decodes to. To re-create the files after a deliberate format
//! change (which needs a new format version), run with `PATHLOG_BLESS=1`.

use std::path::{Path, PathBuf};

use pathlog::event::{Alphabet, Event, EventType, LightId, MaterialId, ObjectId, Scatter};
use pathlog::log::block::PixelData;
use pathlog::log::reader::LogReader;
use pathlog::log::writer::{LogWriter, WriterOptions};
use pathlog::log::{BlockCodec, ColourCodec, LogMode, NodeId, PixelId, RenderInfo, ValuePolicy};

const W: u32 = 12;
const H: u32 = 8;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/log")
}

fn mix(mut x: u64) -> u64 {
    x ^= x >> 31;
    x = x.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    x ^ (x >> 29)
}

/// Writes the recipe's log to `path` with `opts`.
fn write_recipe(path: &Path, opts: WriterOptions) {
    let mut a = Alphabet::new();
    for o in ["floor", "mirror", "glass"] {
        a.objects.intern(o);
    }
    for m in ["white", "coat"] {
        a.materials.intern(m);
    }
    for l in ["key", "fill"] {
        a.lights.intern(l);
    }
    let info = RenderInfo {
        width: W,
        height: H,
        spp: 4,
        sample_range: (0, 4),
        scene_path: "golden-recipe".into(),
        scene_hash: "0".into(),
        max_depth: 5,
        seed: 7,
        filter: "box".into(),
        software: "pathlog golden v1".into(),
        ..RenderInfo::default()
    };
    let w = LogWriter::create(path, info, &a, opts).expect("create");
    for ty in 0..H / 4 {
        for tx in 0..W / 4 {
            let mut b = w.new_block();
            for y in ty * 4..ty * 4 + 4 {
                for x in tx * 4..tx * 4 + 4 {
                    let p = PixelId::new(x, y, W);
                    for s in 0..4u32 {
                        let r = mix(u64::from(p.0) * 16 + u64::from(s));
                        let mut node = w.trie().child(NodeId::ROOT, Event::camera());
                        for k in 0..(r % 3) {
                            let rk = mix(r + k);
                            let (ty, sc) = match rk % 4 {
                                0 => (EventType::Reflect, Scatter::Diffuse),
                                1 => (EventType::Reflect, Scatter::Singular),
                                2 => (EventType::Transmit, Scatter::Singular),
                                _ => (EventType::Reflect, Scatter::Glossy),
                            };
                            let mut e = Event::new(ty, sc);
                            e.object = Some(ObjectId((rk >> 8) as u32 % 3));
                            e.material = Some(MaterialId(0));
                            if rk.is_multiple_of(7) {
                                e.lobe = Some(MaterialId(1));
                            }
                            node = w.trie().child(node, e);
                        }
                        let term = match r % 5 {
                            0 => Event::background(),
                            1 => Event::light(Some(LightId(1))),
                            _ => Event::light(Some(LightId(0))),
                        };
                        let leaf = w.trie().child(node, term);
                        let v = (r >> 40) as f32 / (1u64 << 24) as f32;
                        // Hard values on purpose: tiny, huge, negative, NaN.
                        let rgb = match r % 97 {
                            0 => [1e-8, 1e8, 0.5],
                            1 => [-0.25, v, v],
                            2 => [f32::NAN, v, v],
                            _ => [v, v * 0.5, v * 0.25],
                        };
                        b.add(p, leaf, s, rgb);
                    }
                    b.add_samples(p, 4);
                }
            }
            w.submit(b).expect("submit");
        }
    }
    w.finish().expect("finish");
}

/// Every pixel's data with each entry's node replaced by its event string, so logs whose
/// node numbering differed would still compare by meaning.
fn contents(r: &LogReader) -> Vec<(PixelData, Vec<String>)> {
    let mut out = Vec::new();
    for i in 0..r.blocks().len() {
        let v = r.block(i).expect("block decodes");
        for p in v.to_pixels() {
            let names = p
                .entries
                .iter()
                .map(|e| {
                    r.trie()
                        .event_string(NodeId(e.node))
                        .display(r.alphabet())
                        .to_string()
                })
                .collect();
            out.push((p, names));
        }
    }
    out
}

fn same_bits(a: &[(PixelData, Vec<String>)], b: &[(PixelData, Vec<String>)]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|((p, n), (q, m))| {
            p.pixel == q.pixel
                && p.samples == q.samples
                && n == m
                && p.entries.len() == q.entries.len()
                && p.entries.iter().zip(&q.entries).all(|(e, f)| {
                    e.sample == f.sample
                        && e.rgb
                            .iter()
                            .zip(f.rgb)
                            .all(|(x, y)| x.to_bits() == y.to_bits())
                })
        })
}

fn check(name: &str, opts: WriterOptions) {
    let golden = golden_dir().join(name);
    if std::env::var_os("PATHLOG_BLESS").is_some() {
        std::fs::create_dir_all(golden_dir()).expect("golden dir");
        write_recipe(&golden, opts);
    }
    let old = LogReader::open(&golden)
        .unwrap_or_else(|e| panic!("the golden v1 log {name} no longer opens: {e}"));
    let report = old.verify();
    assert!(report.ok, "{name}: {:?}", report.problems);
    let dir = std::env::temp_dir().join(format!("pathlog-golden-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let fresh_path = dir.join(name);
    write_recipe(&fresh_path, opts);
    let fresh = LogReader::open(&fresh_path).expect("fresh log opens");
    assert_eq!(old.header(), fresh.header(), "{name}: header");
    assert!(
        same_bits(&contents(&old), &contents(&fresh)),
        "{name}: the golden log decodes to different contents"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn golden_aggregated_f32_zstd() {
    check(
        "golden-v1-aggregated-f32-zstd1.plog",
        WriterOptions {
            mode: LogMode::Aggregated,
            colour: ColourCodec::F32,
            codec: BlockCodec::Zstd(1),
            policy: ValuePolicy::Keep,
        },
    );
}

#[test]
fn golden_samples_f16_raw() {
    check(
        "golden-v1-samples-f16-raw.plog",
        WriterOptions {
            mode: LogMode::Samples,
            colour: ColourCodec::F16,
            codec: BlockCodec::Raw,
            policy: ValuePolicy::DropAndCount,
        },
    );
}
