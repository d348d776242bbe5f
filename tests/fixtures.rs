//! The scene fixtures in `fixtures/*.xml`: each loads, holds the shapes, bsdfs, emitters and
//! labels its comment describes, and every bsdf in it is one the tracer implements
//! (`Bsdf::from_desc` accepts it).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use glam::Vec3;
use pathlog::trace::bsdf::Bsdf;
use pathlog::trace::scene::{
    BsdfKind, Distribution, EmitterKind, SceneDesc, ShapeDesc, ShapeKind, load_scene,
};

fn fixtures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn load_with(name: &str, defines: &[(&str, &str)]) -> SceneDesc {
    let defines: Vec<(String, String)> = defines
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let path = fixtures_dir().join(name);
    load_scene(&path, &defines).unwrap_or_else(|e| panic!("{name} should load: {e}"))
}

fn load(name: &str) -> SceneDesc {
    load_with(name, &[])
}

fn close(a: Vec3, b: Vec3) -> bool {
    (a - b).abs().max_element() < 1e-5
}

fn shape<'a>(s: &'a SceneDesc, id: &str) -> &'a ShapeDesc {
    s.shapes
        .iter()
        .find(|sh| sh.id.as_deref() == Some(id))
        .unwrap_or_else(|| panic!("no shape with id {id}"))
}

/// The bsdf kind of a shape (following a `twosided` to its nested bsdf).
fn shape_bsdf<'a>(s: &'a SceneDesc, id: &str) -> (&'a str, &'a BsdfKind) {
    let sh = shape(s, id);
    let index = sh
        .bsdf
        .unwrap_or_else(|| panic!("shape {id} should have a bsdf"));
    let b = &s.bsdfs[index];
    (&b.label, &b.kind)
}

/// Every top-level `fixtures/*.xml` (not the error scenes under `fixtures/scenes/`).
fn fixture_files() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(fixtures_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "xml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_fixture_loads_and_the_tracer_accepts_its_bsdfs() {
    let files = fixture_files();
    let names: BTreeSet<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for expected in ["cbox.xml", "furnace.xml", "glossy.xml"] {
        assert!(
            names.contains(expected),
            "missing fixture {expected}: {names:?}"
        );
    }
    for path in &files {
        let s =
            load_scene(path, &[]).unwrap_or_else(|e| panic!("{} should load: {e}", path.display()));
        assert!(!s.shapes.is_empty(), "{}: no shapes", path.display());
        for (i, b) in s.bsdfs.iter().enumerate() {
            if let Err(e) = Bsdf::from_desc(i, &s.bsdfs) {
                panic!("{}: bsdf {i} ({}) rejected: {e}", path.display(), b.label);
            }
        }
        // Every shape's bsdf index is valid, labels are non-empty and unique per kind.
        let mut shape_labels = BTreeSet::new();
        for sh in &s.shapes {
            if let Some(i) = sh.bsdf {
                assert!(
                    i < s.bsdfs.len(),
                    "{}: shape {} bsdf {i}",
                    path.display(),
                    sh.label
                );
            }
            assert!(!sh.label.is_empty() && !sh.label.contains('\''));
            assert!(
                shape_labels.insert(sh.label.clone()),
                "duplicate shape label {}",
                sh.label
            );
        }
        let mut light_names = BTreeSet::new();
        let lights = s
            .emitters
            .iter()
            .chain(s.shapes.iter().filter_map(|sh| sh.emitter.as_ref()));
        for e in lights {
            assert!(!e.label.is_empty() && !e.label.contains('\''));
            assert!(
                light_names.insert(e.label.clone()),
                "duplicate light {}",
                e.label
            );
        }
        assert!(!light_names.is_empty(), "{}: no light", path.display());
    }
}

#[test]
fn furnace_fixture() {
    let s = load("furnace.xml");
    assert_eq!(s.shapes.len(), 1);
    let sh = &s.shapes[0];
    assert_eq!(sh.label, "furnace");
    assert!(sh.flip_normals, "emits and reflects inwards");
    assert_eq!(
        sh.kind,
        ShapeKind::Sphere {
            center: Vec3::ZERO,
            radius: 10.0
        }
    );
    let (label, kind) = shape_bsdf(&s, "furnace");
    assert_eq!(label, "furnace-grey");
    assert_eq!(
        *kind,
        BsdfKind::Diffuse {
            reflectance: Vec3::splat(0.5)
        }
    );
    let e = sh.emitter.as_ref().expect("the sphere is the emitter");
    assert_eq!(e.label, "furnace-glow");
    assert_eq!(
        e.kind,
        EmitterKind::Area {
            radiance: Vec3::ONE
        }
    );
    assert!(s.emitters.is_empty());
    assert_eq!(s.integrator.max_depth, -1);
    assert_eq!(s.integrator.rr_depth, 5);
    assert!(!s.integrator.hide_emitters);
    assert_eq!((s.sensor.film.width, s.sensor.film.height), (32, 32));
    assert_eq!(s.sensor.sample_count, 64);
    // The camera sits at the centre of the sphere.
    let origin = s.sensor.to_world.transform_point3(Vec3::ZERO);
    assert!(close(origin, Vec3::ZERO), "{origin}");
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);

    // The parameters the furnace tests vary.
    let s = load_with(
        "furnace.xml",
        &[("max_depth", "3"), ("albedo", "0.8"), ("radiance", "2")],
    );
    assert_eq!(s.integrator.max_depth, 3);
    let (_, kind) = shape_bsdf(&s, "furnace");
    assert_eq!(
        *kind,
        BsdfKind::Diffuse {
            reflectance: Vec3::splat(0.8)
        }
    );
    assert_eq!(
        s.shapes[0].emitter.as_ref().unwrap().kind,
        EmitterKind::Area {
            radiance: Vec3::splat(2.0)
        }
    );
}

#[test]
fn glossy_fixture() {
    let s = load("glossy.xml");
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    let labels: Vec<&str> = s.shapes.iter().map(|sh| sh.label.as_str()).collect();
    assert_eq!(
        labels,
        [
            "lamp",
            "floor",
            "ceiling",
            "back",
            "green-wall",
            "red-wall",
            "mirror-ball",
            "gold-ball",
            "crystal",
            "plastic-box",
            "plastic-ball"
        ]
    );
    // Every shape and every bsdf has an id; only the glass ball's label is overridden.
    for sh in &s.shapes {
        let id = sh.id.as_deref().expect("every shape has an id");
        if id == "glass-ball" {
            assert_eq!(sh.label, "crystal", "lpe_label overrides the id");
        } else {
            assert_eq!(sh.label, id);
        }
        assert!(sh.bsdf.is_some(), "{id} has a bsdf");
    }
    for b in &s.bsdfs {
        assert_eq!(Some(b.label.as_str()), b.id.as_deref());
    }
    let bsdf_labels: BTreeSet<&str> = s.bsdfs.iter().map(|b| b.label.as_str()).collect();
    assert_eq!(
        bsdf_labels,
        BTreeSet::from([
            "white",
            "green",
            "red",
            "mirror",
            "rough-gold",
            "glass",
            "blue-plastic",
            "orange-plastic"
        ])
    );

    for id in ["floor", "ceiling", "back", "lamp"] {
        assert_eq!(shape_bsdf(&s, id).0, "white", "{id}");
    }
    assert_eq!(shape_bsdf(&s, "green-wall").0, "green");
    assert_eq!(shape_bsdf(&s, "red-wall").0, "red");

    let (label, kind) = shape_bsdf(&s, "mirror-ball");
    assert_eq!(label, "mirror");
    assert_eq!(
        *kind,
        BsdfKind::Conductor {
            eta: Vec3::ZERO,
            k: Vec3::ONE,
            specular_reflectance: Vec3::ONE
        },
        "a perfect mirror (material none)"
    );

    let (label, kind) = shape_bsdf(&s, "gold-ball");
    assert_eq!(label, "rough-gold");
    match kind {
        BsdfKind::RoughConductor {
            alpha_u,
            alpha_v,
            distribution,
            eta,
            k,
            ..
        } => {
            assert_eq!(*distribution, Distribution::Ggx);
            assert_eq!((*alpha_u, *alpha_v), (0.2, 0.2));
            assert!(close(*eta, Vec3::new(0.143119, 0.374957, 1.44248)));
            assert!(close(*k, Vec3::new(3.98316, 2.38572, 1.60322)));
        }
        other => panic!("gold-ball: {other:?}"),
    }

    let (label, kind) = shape_bsdf(&s, "glass-ball");
    assert_eq!(label, "glass");
    match kind {
        BsdfKind::Dielectric {
            int_ior, ext_ior, ..
        } => {
            assert!((int_ior - 1.5046).abs() < 1e-6, "bk7");
            assert!((ext_ior - 1.000277).abs() < 1e-6, "air");
        }
        other => panic!("glass-ball: {other:?}"),
    }
    assert!(matches!(
        shape(&s, "glass-ball").kind,
        ShapeKind::Sphere { radius: 0.3, .. }
    ));

    let (label, kind) = shape_bsdf(&s, "plastic-box");
    assert_eq!(label, "blue-plastic");
    assert_eq!(shape(&s, "plastic-box").kind, ShapeKind::Cube);
    match kind {
        BsdfKind::RoughPlastic {
            alpha,
            distribution,
            diffuse_reflectance,
            int_ior,
            ..
        } => {
            assert_eq!(*distribution, Distribution::Ggx);
            assert_eq!(*alpha, 0.15);
            assert!(close(*diffuse_reflectance, Vec3::new(0.1, 0.25, 0.7)));
            assert_eq!(*int_ior, 1.49);
        }
        other => panic!("plastic-box: {other:?}"),
    }

    let (label, kind) = shape_bsdf(&s, "plastic-ball");
    assert_eq!(label, "orange-plastic");
    match kind {
        BsdfKind::Plastic {
            diffuse_reflectance,
            specular_reflectance,
            int_ior,
            nonlinear,
            ..
        } => {
            assert!(close(*diffuse_reflectance, Vec3::new(0.8, 0.35, 0.05)));
            assert_eq!(*specular_reflectance, Vec3::ONE);
            assert_eq!(*int_ior, 1.49, "polypropylene");
            assert!(!nonlinear);
        }
        other => panic!("plastic-ball: {other:?}"),
    }

    // Lights: the ceiling lamp (area, named by its emitter id) and the point bulb.
    let lamp = shape(&s, "lamp").emitter.as_ref().expect("lamp emits");
    assert_eq!(lamp.label, "lamp-glow");
    assert_eq!(
        lamp.kind,
        EmitterKind::Area {
            radiance: Vec3::new(18.387, 13.9873, 6.75357)
        }
    );
    assert_eq!(s.shapes.iter().filter(|sh| sh.emitter.is_some()).count(), 1);
    assert_eq!(s.emitters.len(), 1);
    assert_eq!(s.emitters[0].label, "bulb");
    assert_eq!(
        s.emitters[0].kind,
        EmitterKind::Point {
            position: Vec3::new(-0.6, 0.7, 0.6),
            intensity: Vec3::new(0.6, 0.7, 0.9)
        }
    );

    assert_eq!(s.integrator.max_depth, 8);
    assert_eq!((s.sensor.film.width, s.sensor.film.height), (128, 128));
    assert_eq!(s.sensor.sample_count, 64);
}
