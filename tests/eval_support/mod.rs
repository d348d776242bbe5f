//! Hand-made logs for the evaluator tests, written through the public `LogWriter` API.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use pathlog::event::{
    Alphabet, Event, EventString, EventType, LightId, MaterialId, ObjectId, Scatter,
};
use pathlog::log::{LogReader, LogWriter, PixelId, RenderInfo, WriterOptions};
use pathlog::lpe::{CompileOptions, Dialect, LpeSet, LpeSpec};

/// A named V-Ray-dialect expression with an optional light set.
pub fn spec(name: &str, expr: &str, lights: Option<&[&str]>) -> LpeSpec {
    LpeSpec {
        name: name.into(),
        expr: pathlog::lpe::parse::parse(expr, Dialect::VRay)
            .expect("a valid test expression")
            .expr,
        lights: lights.map(|l| l.iter().map(|s| s.to_string()).collect()),
    }
}

/// `specs` compiled against the log's labels.
pub fn compile(reader: &LogReader, specs: &[LpeSpec]) -> LpeSet {
    LpeSet::compile(specs, reader.alphabet(), &CompileOptions::default())
        .expect("compiles")
        .set
}

/// A fresh folder, removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        static N: AtomicU64 = AtomicU64::new(0);
        let dir = std::env::temp_dir().join(format!(
            "pathlog-eval-{name}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// One contribution: pixel (x, y), its path, its colour.
#[derive(Debug, Clone)]
pub struct Contrib {
    pub x: u32,
    pub y: u32,
    pub path: Vec<Event>,
    pub rgb: [f32; 3],
}

/// A log to write: size, samples per pixel, label tables, contributions.
pub struct TestLog {
    pub width: u32,
    pub height: u32,
    /// Samples added to every pixel (0: none).
    pub spp: u32,
    pub alphabet: Alphabet,
    pub contribs: Vec<Contrib>,
    pub opts: WriterOptions,
}

impl TestLog {
    pub fn new(width: u32, height: u32, spp: u32) -> TestLog {
        TestLog {
            width,
            height,
            spp,
            alphabet: Alphabet::new(),
            contribs: Vec::new(),
            opts: WriterOptions::default(),
        }
    }

    /// Adds a contribution whose path is written in LPE notation (labels are interned).
    pub fn add(&mut self, x: u32, y: u32, path: &str, rgb: [f32; 3]) -> &mut TestLog {
        let p = EventString::parse(path, &mut self.alphabet).expect("a valid test path");
        self.contribs.push(Contrib {
            x,
            y,
            path: p.0,
            rgb,
        });
        self
    }

    /// Writes the log: one block per image row (so a log has several blocks).
    pub fn write(&self, path: &Path) {
        let info = RenderInfo {
            width: self.width,
            height: self.height,
            spp: self.spp.max(1),
            sample_range: (0, self.spp.max(1)),
            scene_path: "hand-made".into(),
            software: "pathlog eval tests".into(),
            ..RenderInfo::default()
        };
        let w = LogWriter::create(path, info, &self.alphabet, self.opts).expect("create");
        for y in 0..self.height {
            let mut b = w.new_block();
            for c in self.contribs.iter().filter(|c| c.y == y) {
                let node = w.trie().path(&c.path);
                b.add(PixelId::new(c.x, c.y, self.width), node, 0, c.rgb);
            }
            if self.spp > 0 {
                for x in 0..self.width {
                    b.add_samples(PixelId::new(x, y, self.width), self.spp);
                }
            }
            w.submit(b).expect("submit");
        }
        w.finish().expect("finish");
    }
}

fn hash(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A log of pseudo-random complete paths: objects floor/wall/box, materials white/red,
/// lights key/fill/rim, R/T/V events of every valid scattering type, terminators L (a
/// light, sometimes unnamed), O and B. Colours are multiples of 1/64 so sums are exact.
pub fn random_log(width: u32, height: u32, per_pixel: u32, seed: u64) -> TestLog {
    let mut t = TestLog::new(width, height, 1);
    let a = &mut t.alphabet;
    let objects: Vec<ObjectId> = ["floor", "wall", "box"]
        .iter()
        .map(|n| ObjectId(a.objects.intern(n)))
        .collect();
    let materials: Vec<MaterialId> = ["white", "red"]
        .iter()
        .map(|n| MaterialId(a.materials.intern(n)))
        .collect();
    let lights: Vec<LightId> = ["key", "fill", "rim"]
        .iter()
        .map(|n| LightId(a.lights.intern(n)))
        .collect();
    let kinds = [
        (EventType::Reflect, Scatter::Diffuse),
        (EventType::Reflect, Scatter::Glossy),
        (EventType::Reflect, Scatter::Singular),
        (EventType::Transmit, Scatter::Diffuse),
        (EventType::Transmit, Scatter::Singular),
        (EventType::Transmit, Scatter::Straight),
        (EventType::Volume, Scatter::Diffuse),
    ];
    for y in 0..height {
        for x in 0..width {
            for k in 0..per_pixel {
                let mut r = hash(seed ^ (u64::from(y * width + x) << 20) ^ u64::from(k));
                let mut next = |m: u64| {
                    r = hash(r);
                    (r % m) as usize
                };
                let mut path = vec![Event::camera()];
                for _ in 0..next(4) {
                    let (ty, sc) = kinds[next(kinds.len() as u64)];
                    let mut e = Event::new(ty, sc);
                    e.object = Some(objects[next(3)]);
                    e.material = Some(materials[next(2)]);
                    path.push(e);
                }
                let term = match next(10) {
                    0 => Event::background(),
                    1 => {
                        let mut e = Event::new(EventType::Emissive, Scatter::None);
                        e.object = Some(objects[next(3)]);
                        e
                    }
                    2 => Event::light(None),
                    _ => Event::light(Some(lights[next(3)])),
                };
                path.push(term);
                let v = |n: usize| (n + 1) as f32 / 64.0;
                let rgb = [v(next(64)), v(next(64)), v(next(64))];
                t.contribs.push(Contrib { x, y, path, rgb });
            }
        }
    }
    t
}
