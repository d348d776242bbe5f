//! The tracer end to end: renders of the fixtures through the library API, checked against
//! the log, analytic values and themselves (thread counts, sample slices).

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use pathlog::event::{EventType, Scatter};
use pathlog::log::block::PixelData;
use pathlog::log::{LogReader, RenderInfo, WriterOptions};
use pathlog::lpe::{Dialect, LpeSpec};
use pathlog::trace::render::{RenderError, RenderOptions, RenderOutput, compile_reference, render};
use pathlog::trace::scene::load_scene;
use pathlog::trace::world::World;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
}

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("render-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

struct Job<'a> {
    scene: &'a str,
    width: u32,
    height: u32,
    spp: u32,
    range: Option<(u32, u32)>,
    max_depth: Option<i32>,
    threads: usize,
    log: Option<PathBuf>,
    reference: Vec<(&'a str, &'a str)>,
    defines: Vec<(String, String)>,
}

impl<'a> Job<'a> {
    fn new(scene: &'a str, width: u32, height: u32, spp: u32) -> Job<'a> {
        Job {
            scene,
            width,
            height,
            spp,
            range: None,
            max_depth: None,
            threads: 2,
            log: None,
            reference: Vec::new(),
            defines: Vec::new(),
        }
    }

    fn run(&self) -> Result<RenderOutput, RenderError> {
        let mut desc = load_scene(&fixture(self.scene), &self.defines).unwrap();
        if let Some(d) = self.max_depth {
            desc.integrator.max_depth = d;
        }
        let world = World::build(&desc, self.width, self.height).unwrap();
        let specs: Vec<LpeSpec> = self
            .reference
            .iter()
            .map(|(name, e)| LpeSpec {
                name: name.to_string(),
                expr: pathlog::lpe::parse::parse(e, Dialect::VRay).unwrap().expr,
                lights: None,
            })
            .collect();
        let set = compile_reference(&world, &specs).unwrap().map(|c| c.set);
        let opts = RenderOptions {
            spp: self.spp,
            sample_range: self.range.unwrap_or((0, self.spp)),
            seed: 7,
            threads: self.threads,
            log: self.log.clone().map(|p| (p, WriterOptions::default())),
            info: RenderInfo {
                scene_path: self.scene.into(),
                max_depth: desc.integrator.max_depth,
                software: "test".into(),
                ..Default::default()
            },
        };
        render(
            &world,
            &opts,
            set.as_ref(),
            &|_| {},
            &AtomicBool::new(false),
        )
    }
}

fn all_pixels(r: &LogReader) -> Vec<PixelData> {
    let mut v = Vec::new();
    for i in 0..r.blocks().len() {
        v.extend(r.block(i).unwrap().to_pixels());
    }
    v.sort_by_key(|p| p.pixel);
    v
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-12)
}

#[test]
fn logged_contributions_sum_to_the_beauty_per_pixel() {
    let path = tmp("sum.plog");
    let mut job = Job::new("cbox.xml", 24, 24, 8);
    job.log = Some(path.clone());
    let out = job.run().unwrap();
    let r = LogReader::open(&path).unwrap();
    let pixels = all_pixels(&r);
    assert_eq!(pixels.len(), 24 * 24);
    let mut nonzero = 0;
    for p in &pixels {
        assert_eq!(p.samples, 8);
        let mut sum = [0f64; 3];
        for e in &p.entries {
            for (s, v) in sum.iter_mut().zip(e.rgb) {
                *s += f64::from(v);
            }
        }
        let b = out.beauty[p.pixel as usize];
        for c in 0..3 {
            let mean = sum[c] / 8.0;
            assert!(
                rel(mean, f64::from(b[c])) < 1e-5,
                "pixel {} channel {c}: log {mean} beauty {}",
                p.pixel,
                b[c]
            );
            if b[c] > 0.0 {
                nonzero += 1;
            }
        }
    }
    assert!(nonzero > 24 * 24, "the image is mostly black");
    assert_eq!(r.header().counts.samples, 24 * 24 * 8);
}

#[test]
fn logs_and_images_are_identical_across_thread_counts() {
    let mut bytes = Vec::new();
    let mut images = Vec::new();
    for threads in [1, 2, 3] {
        let path = tmp(&format!("threads{threads}.plog"));
        let mut job = Job::new("glossy.xml", 40, 24, 4);
        job.threads = threads;
        job.log = Some(path.clone());
        let out = job.run().unwrap();
        bytes.push(std::fs::read(&path).unwrap());
        images.push(out.beauty);
    }
    assert!(
        bytes[0] == bytes[1] && bytes[1] == bytes[2],
        "log bytes differ"
    );
    assert!(
        images[0] == images[1] && images[1] == images[2],
        "images differ"
    );
}

#[test]
fn sample_slices_are_slices_of_the_full_render() {
    let full = Job::new("cbox.xml", 16, 16, 8).run().unwrap();
    let mut a = Job::new("cbox.xml", 16, 16, 8);
    a.range = Some((0, 3));
    let mut b = Job::new("cbox.xml", 16, 16, 8);
    b.range = Some((3, 8));
    let (a, b) = (a.run().unwrap(), b.run().unwrap());
    assert_eq!(a.samples + b.samples, full.samples);
    for i in 0..full.beauty.len() {
        for c in 0..3 {
            let merged = (f64::from(a.beauty[i][c]) * 3.0 + f64::from(b.beauty[i][c]) * 5.0) / 8.0;
            let f = f64::from(full.beauty[i][c]);
            assert!(
                (merged - f).abs() <= 1e-5 * f.abs().max(1e-3),
                "pixel {i} channel {c}: slices {merged}, full {f}"
            );
        }
    }
    // A different seed or sample range really changes the numbers.
    assert_ne!(a.beauty, b.beauty);
}

/// The analytic furnace: the k-bounce term `C<RD>{k}L` is E·a^k in every pixel.
#[test]
fn furnace_bounce_terms_are_e_times_a_to_the_k() {
    let mut job = Job::new("furnace.xml", 16, 16, 16);
    job.defines = vec![
        ("albedo".into(), "0.6".into()),
        ("radiance".into(), "2".into()),
    ];
    job.reference = vec![
        ("k0", "CL"),
        ("k1", "C<RD>L"),
        ("k2", "C<RD>{2}L"),
        ("k3", "C<RD>{3}L"),
        ("k4", "C<RD>{4}L"),
        ("all", "C<RD>*L"),
    ];
    let out = job.run().unwrap();
    let n = out.beauty.len() as f64;
    let mean = |img: &[[f32; 3]]| img.iter().map(|p| f64::from(p[1])).sum::<f64>() / n;
    for k in 0..5 {
        let want = 2.0 * 0.6f64.powi(k);
        let got = mean(&out.reference[k as usize]);
        assert!(rel(got, want) < 0.01, "k = {k}: {got}, want {want}");
    }
    // The whole series, E / (1 - a), within the noise of Russian roulette.
    let all = mean(&out.reference[5]);
    assert!(rel(all, 5.0) < 0.02, "all bounces: {all}, want 5");
    assert!(
        rel(mean(&out.beauty), all) < 1e-6,
        "beauty != sum of every path"
    );
}

#[test]
fn images_do_not_depend_on_the_scene_s_scale() {
    // fixtures/grazing-lamp.xml at scale 1, then every length times 1e-3 … 1e3: the same
    // random numbers give the same paths, so the images agree but for float rounding. A
    // shadow ray blocked by its own grazing light (small scales) or a floor shadowing its
    // sky light (large ones) made them differ by 9–93 %.
    let mean = |scale: f64| {
        let mut job = Job::new("grazing-lamp.xml", 32, 32, 64);
        job.defines = [
            ("oy", 1.5),
            ("oz", 4.0),
            ("ty", 0.3),
            ("fs", 3.0),
            ("ls", 0.5),
            ("ly", 0.1),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), format!("{:e}", v * scale)))
        .collect();
        job.reference = vec![("sky", "C<RD'floor'>B"), ("lamp", "C<RD'floor'><L'lamp'>")];
        let out = job.run().unwrap();
        // Every floor point is below the lamp, which faces down: each pixel that sees the
        // floor is lit by the lamp too. (Of a pixel all floor, the sky gives 0.7 · 0.3 in R;
        // over 0.1, most of its 64 samples are on the floor, and next-event estimation picks
        // the lamp for half of them.)
        let (sky, lamp) = (&out.reference[0], &out.reference[1]);
        let dark = (0..sky.len())
            .filter(|&i| sky[i][0] > 0.1 && lamp[i][0] <= 0.0)
            .count();
        assert_eq!(dark, 0, "scale {scale}: floor pixels without lamp light");
        let n = out.beauty.len() as f64;
        let m: [f64; 3] =
            std::array::from_fn(|c| out.beauty.iter().map(|p| f64::from(p[c])).sum::<f64>() / n);
        m
    };
    let want = mean(1.0);
    for scale in [1e-3, 1e-2, 1e3] {
        let got = mean(scale);
        for c in 0..3 {
            assert!(
                rel(got[c], want[c]) < 1e-3,
                "scale {scale}: mean {got:?}, at scale 1 {want:?}"
            );
        }
    }
}

#[test]
fn max_depth_has_mitsubas_meaning() {
    for (depth, want) in [(1, 1.0), (2, 1.5), (3, 1.75)] {
        let path = tmp(&format!("depth{depth}.plog"));
        let mut job = Job::new("furnace.xml", 8, 8, 8);
        job.max_depth = Some(depth);
        job.log = Some(path.clone());
        let out = job.run().unwrap();
        let m = out.beauty.iter().map(|p| f64::from(p[0])).sum::<f64>() / 64.0;
        assert!(
            rel(m, want) < 0.01,
            "max_depth {depth}: mean {m}, want {want}"
        );
        let r = LogReader::open(&path).unwrap();
        let trie = r.trie();
        let longest = (0..trie.len() as u32)
            .map(|n| trie.event_string(pathlog::log::NodeId(n)).len())
            .max()
            .unwrap();
        // C, then depth-1 scattering events, then the terminator.
        assert_eq!(longest, depth as usize + 1, "max_depth {depth}");
    }
}

#[test]
fn glossy_scene_logs_every_event_kind_and_label() {
    let path = tmp("glossy.plog");
    let mut job = Job::new("glossy.xml", 48, 48, 8);
    job.log = Some(path.clone());
    job.run().unwrap();
    let r = LogReader::open(&path).unwrap();
    let a = r.alphabet();
    let events = r.trie().events();
    let has = |ty: EventType, sc: Scatter| events.iter().any(|e| e.ty == ty && e.scatter == sc);
    assert!(has(EventType::Reflect, Scatter::Diffuse), "no RD");
    assert!(has(EventType::Reflect, Scatter::Glossy), "no RG");
    assert!(has(EventType::Reflect, Scatter::Singular), "no RS");
    assert!(has(EventType::Transmit, Scatter::Singular), "no TS");
    for obj in [
        "floor",
        "mirror-ball",
        "gold-ball",
        "crystal",
        "plastic-box",
        "plastic-ball",
    ] {
        let id = a
            .objects
            .get(obj)
            .unwrap_or_else(|| panic!("no object {obj}"));
        assert!(
            events.iter().any(|e| e.object.map(|o| o.0) == Some(id)),
            "no event on {obj}"
        );
    }
    assert!(
        a.objects.get("glass-ball").is_none(),
        "lpe_label did not override the id"
    );
    for light in ["lamp-glow", "bulb"] {
        let id = a
            .lights
            .get(light)
            .unwrap_or_else(|| panic!("no light {light}"));
        assert!(
            events
                .iter()
                .any(|e| e.ty == EventType::Light && e.light.map(|l| l.0) == Some(id)),
            "no contribution of {light}"
        );
    }
    // The glass sphere's paths go in and out: TS TS.
    let n = r.trie().len() as u32;
    let double_ts = (0..n).any(|i| {
        let s = r.trie().event_string(pathlog::log::NodeId(i));
        s.events()
            .windows(2)
            .any(|w| w.iter().all(|e| e.ty == EventType::Transmit))
    });
    assert!(double_ts, "no path through the glass");
}

#[test]
fn cancelled_render_leaves_no_file() {
    let path = tmp("cancelled.plog");
    let _ = std::fs::remove_file(&path);
    let desc = load_scene(&fixture("cbox.xml"), &[]).unwrap();
    let world = World::build(&desc, 32, 32).unwrap();
    let opts = RenderOptions {
        spp: 4,
        sample_range: (0, 4),
        seed: 0,
        threads: 1,
        log: Some((path.clone(), WriterOptions::default())),
        info: RenderInfo {
            scene_path: String::new(),
            max_depth: -1,
            software: "test".into(),
            ..Default::default()
        },
    };
    let cancel = AtomicBool::new(false);
    // Cancel after the first tile.
    let r = render(
        &world,
        &opts,
        None,
        &|_| cancel.store(true, std::sync::atomic::Ordering::SeqCst),
        &cancel,
    );
    assert!(matches!(r, Err(RenderError::Cancelled)), "{r:?}");
    assert!(!path.exists());
    let dir = path.parent().unwrap();
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("cancelled.plog")
        })
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

/// Writes `body` as a scene (camera at `eye` looking at the origin, 16×16) into the test
/// folder and returns its path.
fn normals_scene(name: &str, eye: &str, body: &str) -> String {
    let p = tmp(name);
    std::fs::write(
        &p,
        format!(
            r#"<scene version="3.0.0"><integrator type="path"><integer name="max_depth" value="3"/></integrator>
<sensor type="perspective"><float name="fov" value="30"/><transform name="to_world"><lookat origin="{eye}" target="0,0,0" up="0,1,0"/></transform>
<film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/><rfilter type="box"/></film></sensor>
{body}
</scene>"#
        ),
    )
    .unwrap();
    p.to_str().unwrap().to_string()
}

#[test]
fn meshes_are_shaded_and_emit_on_their_vertex_normals_side_as_mitsuba() {
    // inverted_normals.obj: a quad in z = 0 wound towards +z with vertex normals -z. As in
    // Mitsuba 3, only the vertex normals count for shading and emission, so it renders as the
    // same quad wound towards -z; the winding only decides which side rays start on.
    let mesh_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mesh");
    let inverted = mesh_dir.join("inverted_normals.obj");
    let text = std::fs::read_to_string(&inverted).unwrap();
    let rewound = tmp("rewound_normals.obj");
    let swapped: String = text
        .lines()
        .map(|l| match l.strip_prefix("f ") {
            Some(f) => {
                let c: Vec<&str> = f.split_whitespace().collect();
                format!("f {} {} {}\n", c[0], c[2], c[1])
            }
            None => format!("{l}\n"),
        })
        .collect();
    std::fs::write(&rewound, swapped).unwrap();
    let lit = |mesh: &Path, name: &str| {
        let scene = normals_scene(
            name,
            "0.6, 0.9, -3",
            &format!(
                r#"<emitter type="point"><point name="position" x="1" y="1.5" z="-2"/><rgb name="intensity" value="5,5,5"/></emitter>
<shape type="obj"><string name="filename" value="{}"/><bsdf type="diffuse"><rgb name="reflectance" value="0.8,0.6,0.4"/></bsdf></shape>"#,
                mesh.display()
            ),
        );
        Job::new(&scene, 16, 16, 16).run().unwrap().beauty
    };
    let a = lit(&inverted, "inverted-lit.xml");
    let b = lit(&rewound, "rewound-lit.xml");
    let mean =
        |img: &[[f32; 3]]| img.iter().map(|p| f64::from(p[0])).sum::<f64>() / img.len() as f64;
    // Seen and lit from -z, its vertex normals' side: lit (the old rule, vertex normals
    // turned towards the winding, made it black from here).
    assert!(mean(&a) > 0.01, "mean {}", mean(&a));
    for (pa, pb) in a.iter().zip(&b) {
        for c in 0..3 {
            assert!(
                rel(f64::from(pa[c]), f64::from(pb[c])) < 1e-4,
                "{pa:?} != {pb:?}"
            );
        }
    }
    // As an area light: radiance 2 towards -z, nothing towards +z.
    for (eye, want) in [("0, 0, -3", 2.0f32), ("0, 0, 3", 0.0)] {
        let scene = normals_scene(
            &format!("inverted-lamp-{want}.xml"),
            eye,
            &format!(
                r#"<shape type="obj"><string name="filename" value="{}"/><emitter type="area"><rgb name="radiance" value="2,2,2"/></emitter></shape>"#,
                inverted.display()
            ),
        );
        let img = Job::new(&scene, 16, 16, 4).run().unwrap().beauty;
        // The centre pixels see the quad (it spans ±18° of the 30° view at distance 3).
        let centre = img[8 * 16 + 8];
        assert_eq!(centre, [want; 3], "camera at {eye}");
    }
}
