//! Post-hoc == in-render: every preset and a set of label, boolean and light-select
//! expressions, evaluated from the log by `eval`, equal the tracer's in-render reference
//! accumulation of the same render within 1e-6 relative per pixel (f32 log) — evaluated
//! from the log alone and from its path-space index.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use pathlog::eval::{
    EvalOptions, Evaluation, NodeMatches, compile_for, evaluate, evaluate_indexed,
};
use pathlog::log::index::{DEFAULT_DEPTH, IndexReader, build_index, sidecar_path};
use pathlog::log::{LogReader, RenderInfo, WriterOptions};
use pathlog::lpe::{Dialect, LpeSpec, presets};
use pathlog::trace::render::{RenderOptions, compile_reference, render};
use pathlog::trace::scene::load_scene;
use pathlog::trace::world::World;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
}

/// (name, expression, light select) of every preset (parameterised ones with labels of
/// `objects`/`materials`) and of hand-written expressions.
fn expressions(objects: &[&str], materials: &[&str], lights: &[&str]) -> Vec<LpeSpec> {
    let mut out = Vec::new();
    let mut add = |name: String, text: &str, lights: Option<Vec<String>>| {
        let expr = pathlog::lpe::parse::parse(text, Dialect::VRay)
            .unwrap_or_else(|e| panic!("{text}: {e}"))
            .expr;
        out.push(LpeSpec { name, expr, lights });
    };
    for p in presets::all() {
        let args: Vec<String> = p
            .params
            .iter()
            .enumerate()
            .map(|(i, _)| {
                if p.template.contains("'m{") {
                    materials[i % materials.len()].to_string()
                } else {
                    objects[i % objects.len()].to_string()
                }
            })
            .collect();
        let spec = if args.is_empty() {
            p.name.to_string()
        } else {
            format!("{}:{}", p.name, args.join(","))
        };
        let r = presets::resolve(&spec).unwrap();
        add(format!("preset_{}", p.name), &r.expr, None);
    }
    let o = objects[0];
    let m = materials[0];
    for (i, text) in [
        "C<RD>L".to_string(),
        "C<R[GS]>.+L".to_string(),
        format!("C<RD'{o}'>.*L"),
        format!("C.*'m{m}'.*L"),
        format!("C.[^'{o}'].*L"),
        "C<RD>(.+L|.*[OB])-(C<RD>.*B)".to_string(),
        "C<RD>.*L & C.*<RD><L>".to_string(),
        "C.*L & ^(C<RD>.*L)".to_string(),
        "C<RD>{2,4}L".to_string(),
        "C(<RD>|<RG>)*<RS>*L".to_string(),
    ]
    .iter()
    .enumerate()
    {
        add(format!("expr{i}"), text, None);
    }
    for (i, l) in lights.iter().enumerate() {
        add(format!("light{i}"), "C.*L", Some(vec![l.to_string()]));
        add(
            format!("light_gi{i}"),
            "C<RD>.+L",
            Some(vec![l.to_string()]),
        );
    }
    out
}

fn check_scene(
    scene: &str,
    objects: &[&str],
    materials: &[&str],
    lights: &[&str],
    w: u32,
    h: u32,
    spp: u32,
) {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("exactness");
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join(format!("{scene}.plog"));
    let desc = load_scene(&fixture(scene), &[]).unwrap();
    let world = World::build(&desc, w, h).unwrap();
    let specs = expressions(objects, materials, lights);
    let set = compile_reference(&world, &specs).unwrap().unwrap().set;
    let opts = RenderOptions {
        spp,
        sample_range: (0, spp),
        seed: 3,
        threads: 2,
        log: Some((log.clone(), WriterOptions::default())),
        info: RenderInfo {
            scene_path: scene.into(),
            max_depth: desc.integrator.max_depth,
            software: "test".into(),
            ..Default::default()
        },
    };
    let out = render(&world, &opts, Some(&set), &|_| {}, &AtomicBool::new(false)).unwrap();

    let reader = LogReader::open(&log).unwrap();
    let prepared = compile_for(&specs, reader.alphabet(), "log").unwrap();
    let ev = evaluate(&reader, &prepared.set, &EvalOptions::default()).unwrap();
    check_against_render(scene, "log", &specs, &ev, &out.reference, &out.beauty);
    // From the path-space index, at several depths: the same oracle, for the whole set at
    // once and for each expression alone (where most are decided and come from the index).
    let matches = NodeMatches::build(&prepared.set, reader.trie());
    for depth in [1, DEFAULT_DEPTH, 4] {
        let ix_path = sidecar_path(&log);
        build_index(&reader, depth, &ix_path, &|_| {}).unwrap();
        let ix = IndexReader::open(&ix_path, &reader).unwrap();
        let how = format!("index depth {depth}");
        let evi = evaluate_indexed(
            &reader,
            &ix,
            &prepared.set,
            &matches,
            &EvalOptions::default(),
        )
        .unwrap();
        check_against_render(scene, &how, &specs, &evi, &out.reference, &out.beauty);
        for (a, b) in ev.layers.iter().zip(&evi.layers) {
            assert_eq!(a.stats.entries, b.stats.entries, "{scene}: {}", a.name);
        }
        let mut from_index = 0;
        for (k, spec) in specs.iter().enumerate() {
            let one = compile_for(std::slice::from_ref(spec), reader.alphabet(), "log").unwrap();
            let m = NodeMatches::build(&one.set, reader.trie());
            let e1 = evaluate_indexed(&reader, &ix, &one.set, &m, &EvalOptions::default()).unwrap();
            let u = e1.index.as_ref().unwrap();
            from_index += usize::from(u.pixels_from_index > 0);
            let reference = std::slice::from_ref(&out.reference[k]);
            check_layers(
                scene,
                &format!("{how}, alone"),
                std::slice::from_ref(spec),
                &e1,
                reference,
            );
        }
        // Measured: 42 of 43 (cbox) and 42 of 45 (glossy) at depth 2; depth 1 merges every
        // path into its terminator, so few expressions are decided there.
        let wanted = if depth >= DEFAULT_DEPTH {
            specs.len() * 9 / 10
        } else {
            1
        };
        assert!(
            from_index >= wanted,
            "{scene}: depth {depth}: only {from_index} of {} expressions read the index",
            specs.len()
        );
    }
}

/// Every layer of `ev` equals its in-render reference within 1e-6 relative per pixel;
/// returns how many layers caught light.
fn check_layers(
    scene: &str,
    how: &str,
    specs: &[LpeSpec],
    ev: &Evaluation,
    reference: &[Vec<[f32; 3]>],
) -> usize {
    assert_eq!(ev.layers.len(), specs.len());
    let mut nonzero_layers = 0;
    for (k, spec) in specs.iter().enumerate() {
        let post = &ev.layers[k].pixels;
        let inrender = &reference[k];
        let mut any = false;
        for (i, (a, b)) in post.iter().zip(inrender).enumerate() {
            for c in 0..3 {
                let (a, b) = (f64::from(a[c]), f64::from(b[c]));
                let tol = 1e-6 * a.abs().max(b.abs()) + 1e-30;
                assert!(
                    (a - b).abs() <= tol,
                    "{scene} ({how}), {} ({:?}): pixel {i} channel {c}: eval {a}, in-render {b}",
                    spec.name,
                    spec.lights
                );
                any |= b != 0.0;
            }
        }
        nonzero_layers += usize::from(any);
    }
    nonzero_layers
}

fn check_against_render(
    scene: &str,
    how: &str,
    specs: &[LpeSpec],
    ev: &Evaluation,
    reference: &[Vec<[f32; 3]>],
    beauty: &[[f32; 3]],
) {
    let nonzero_layers = check_layers(scene, how, specs, ev, reference);
    // The comparison means something only if most layers caught light.
    assert!(
        nonzero_layers * 2 > specs.len(),
        "{scene}: only {nonzero_layers} of {} layers are non-zero",
        specs.len()
    );
    // And the beauty is the same image as the render's.
    for (a, b) in ev.beauty.pixels.iter().zip(beauty) {
        for c in 0..3 {
            let (a, b) = (f64::from(a[c]), f64::from(b[c]));
            assert!((a - b).abs() <= 1e-6 * a.abs().max(b.abs()) + 1e-30);
        }
    }
}

#[test]
fn post_hoc_equals_in_render_on_the_cornell_box() {
    check_scene(
        "cbox.xml",
        &["floor", "small-box", "large-box", "red-wall"],
        &["white", "red", "green"],
        &["light"],
        32,
        32,
        8,
    );
}

#[test]
fn post_hoc_equals_in_render_on_the_glossy_scene() {
    check_scene(
        "glossy.xml",
        &["floor", "mirror-ball", "crystal", "plastic-box"],
        &["white", "glass", "rough-gold", "blue-plastic"],
        &["lamp-glow", "bulb"],
        32,
        32,
        8,
    );
}
