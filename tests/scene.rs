//! Scene loader tests: the Cornell box fixture, parameters, includes, transforms, every
//! element of the subset, and one test per error class (file, line and message).

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};
use pathlog::trace::scene::{
    BsdfKind, Distribution, EmitterKind, FovAxis, SceneDesc, SceneError, ShapeKind, load_scene,
};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(rel)
}

fn load(rel: &str) -> SceneDesc {
    let path = fixture(rel);
    load_scene(&path, &[]).unwrap_or_else(|e| panic!("{rel} should load: {e}"))
}

fn load_err(rel: &str) -> SceneError {
    match load_scene(&fixture(rel), &[]) {
        Ok(_) => panic!("{rel} should fail to load"),
        Err(e) => e,
    }
}

/// A scene written to a fresh temporary directory (for small inline cases), loaded; the
/// directory is removed again.
fn load_str(name: &str, xml: &str) -> Result<SceneDesc, SceneError> {
    let dir =
        std::env::temp_dir().join(format!("pathlog-scene-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scene.xml");
    std::fs::write(&path, xml).unwrap();
    let loaded = load_scene(&path, &[]);
    std::fs::remove_dir_all(&dir).unwrap();
    loaded
}

fn close(a: Vec3, b: Vec3) -> bool {
    (a - b).abs().max_element() < 1e-5
}

#[track_caller]
fn assert_close(a: Vec3, b: Vec3) {
    assert!(close(a, b), "{a} != {b}");
}

fn shape<'a>(s: &'a SceneDesc, id: &str) -> &'a pathlog::trace::scene::ShapeDesc {
    s.shapes
        .iter()
        .find(|x| x.id.as_deref() == Some(id))
        .unwrap_or_else(|| panic!("no shape {id}"))
}

fn bsdf_kind<'a>(s: &'a SceneDesc, id: &str) -> &'a BsdfKind {
    &s.bsdfs
        .iter()
        .find(|x| x.id.as_deref() == Some(id))
        .unwrap_or_else(|| panic!("no bsdf {id}"))
        .kind
}

// ---------------------------------------------------------------------------------------
// The Cornell box

#[test]
fn cbox_counts_ids_and_labels() {
    let s = load("cbox.xml");
    assert_eq!(s.bsdfs.len(), 3);
    assert_eq!(s.shapes.len(), 8);
    assert!(
        s.emitters.is_empty(),
        "the light is an area emitter on a shape"
    );
    let ids: Vec<&str> = s.shapes.iter().map(|x| x.id.as_deref().unwrap()).collect();
    assert_eq!(
        ids,
        [
            "light",
            "floor",
            "ceiling",
            "back",
            "green-wall",
            "red-wall",
            "small-box",
            "large-box"
        ]
    );
    for sh in &s.shapes {
        assert_eq!(Some(sh.label.as_str()), sh.id.as_deref());
        assert!(!sh.flip_normals);
        let expected = if sh.label.ends_with("-box") {
            ShapeKind::Cube
        } else {
            ShapeKind::Rectangle
        };
        assert_eq!(sh.kind, expected, "{}", sh.label);
    }
    let labels: Vec<&str> = s.bsdfs.iter().map(|b| b.label.as_str()).collect();
    assert_eq!(labels, ["white", "green", "red"]);
    let bsdf_of = |id: &str| s.bsdfs[shape(&s, id).bsdf.unwrap()].label.as_str();
    assert_eq!(bsdf_of("green-wall"), "green");
    assert_eq!(bsdf_of("red-wall"), "red");
    for id in [
        "light",
        "floor",
        "ceiling",
        "back",
        "small-box",
        "large-box",
    ] {
        assert_eq!(bsdf_of(id), "white");
    }
    assert_eq!(shape(&s, "small-box").kind, ShapeKind::Cube);
    assert_eq!(shape(&s, "floor").kind, ShapeKind::Rectangle);
}

#[test]
fn cbox_colours_and_light() {
    let s = load("cbox.xml");
    let diffuse = |id: &str| match bsdf_kind(&s, id) {
        BsdfKind::Diffuse { reflectance } => *reflectance,
        k => panic!("{id}: {k:?}"),
    };
    assert_close(diffuse("white"), Vec3::new(0.885809, 0.698859, 0.666422));
    assert_close(diffuse("green"), Vec3::new(0.105421, 0.37798, 0.076425));
    assert_close(diffuse("red"), Vec3::new(0.570068, 0.0430135, 0.0443706));
    let light = shape(&s, "light");
    let e = light.emitter.as_ref().expect("light has an area emitter");
    assert_eq!(
        e.label, "light",
        "an anonymous area emitter takes its shape's label"
    );
    assert_eq!(
        e.kind,
        EmitterKind::Area {
            radiance: Vec3::new(18.387, 13.9873, 6.75357)
        }
    );
    assert_eq!(s.shapes.iter().filter(|x| x.emitter.is_some()).count(), 1);
}

#[test]
fn cbox_camera_and_integrator() {
    let s = load("cbox.xml");
    let c = &s.sensor;
    assert_eq!(c.fov, 39.3077);
    assert_eq!(c.fov_axis, FovAxis::Smaller);
    assert_eq!((c.near_clip, c.far_clip), (0.001, 100.0));
    assert_eq!(
        (c.film.width, c.film.height, c.sample_count),
        (256, 256, 64)
    );
    // Square film: the smaller axis is x, so x_fov = fov (Mitsuba prints x_fov = 39.3077).
    assert!((c.x_fov() - 39.3077).abs() < 1e-4);
    // lookat origin (0,0,3.9), target 0, up +y → columns left, up, dir, origin.
    let expected = Mat4::from_cols_array_2d(&[
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, 0.0],
        [0.0, 0.0, 3.9, 1.0],
    ]);
    assert!(c.to_world.abs_diff_eq(expected, 1e-6), "{}", c.to_world);
    assert_eq!(s.integrator.max_depth, 8);
    assert_eq!(s.integrator.rr_depth, 5);
    assert!(!s.integrator.hide_emitters);
    // pixel_format and component_format are ignored with a warning; nothing else warns.
    assert_eq!(s.warnings.len(), 2, "{:?}", s.warnings);
    assert!(s.warnings[0].contains("pixel_format"), "{:?}", s.warnings);
    assert!(s.warnings[0].contains("cbox.xml:40:"), "{:?}", s.warnings);
}

#[test]
fn cbox_transforms() {
    let s = load("cbox.xml");
    let p = |id: &str, v: Vec3| shape(&s, id).to_world.transform_point3(v);
    let n = |id: &str| {
        shape(&s, id)
            .to_world
            .transform_vector3(Vec3::Z)
            .normalize()
    };
    // Floor: translate(0,-1,0)·rotate(x,-90): corners (±1, -1, ±1), normal +y.
    assert_close(
        p("floor", Vec3::new(1.0, 1.0, 0.0)),
        Vec3::new(1.0, -1.0, -1.0),
    );
    assert_close(
        p("floor", Vec3::new(-1.0, -1.0, 0.0)),
        Vec3::new(-1.0, -1.0, 1.0),
    );
    assert_close(
        p("floor", Vec3::new(1.0, -1.0, 0.0)),
        Vec3::new(1.0, -1.0, 1.0),
    );
    assert_close(n("floor"), Vec3::Y);
    assert_close(n("ceiling"), -Vec3::Y);
    assert_close(n("back"), Vec3::Z);
    assert_close(n("green-wall"), -Vec3::X);
    assert_close(n("red-wall"), Vec3::X);
    // Light: translate(0,0.99,0.01)·rotate(x,90)·scale(0.23,0.19,0.19), facing down.
    assert_close(
        p("light", Vec3::new(1.0, 1.0, 0.0)),
        Vec3::new(0.23, 0.99, 0.2),
    );
    assert_close(
        p("light", Vec3::new(-1.0, -1.0, 0.0)),
        Vec3::new(-0.23, 0.99, -0.18),
    );
    assert_close(n("light"), -Vec3::Y);
    // Small box: the cube's centre goes to the translation; a corner is scaled then rotated.
    assert_close(p("small-box", Vec3::ZERO), Vec3::new(0.335, -0.7, 0.38));
    let a = (-17.0f32).to_radians();
    let corner = Vec3::new(
        0.3 * a.cos() + 0.3 * a.sin(),
        0.3,
        -0.3 * a.sin() + 0.3 * a.cos(),
    );
    assert_close(
        p("small-box", Vec3::ONE),
        corner + Vec3::new(0.335, -0.7, 0.38),
    );
    // Large box: anisotropic scale.
    assert_close(
        p("large-box", Vec3::new(0.0, 1.0, 0.0)),
        Vec3::new(-0.33, 0.21, -0.28),
    );
}

#[test]
fn cbox_defines_override_defaults() {
    let defines = [
        ("spp".to_string(), "7".to_string()),
        ("max_depth".to_string(), "2".to_string()),
    ];
    let s = load_scene(&fixture("cbox.xml"), &defines).unwrap();
    assert_eq!(s.sensor.sample_count, 7);
    assert_eq!(s.integrator.max_depth, 2);
    assert_eq!(s.sensor.film.width, 256, "other defaults unchanged");
    assert_eq!(
        s.warnings.len(),
        2,
        "used -D's do not warn: {:?}",
        s.warnings
    );
    // A -D the scene never uses (a typo) is reported.
    let s = load_scene(&fixture("cbox.xml"), &[("sp".to_string(), "7".to_string())]).unwrap();
    assert_eq!(s.sensor.sample_count, 64);
    assert!(
        s.warnings
            .iter()
            .any(|w| w.ends_with("-D sp=7: the scene never uses $sp")),
        "{:?}",
        s.warnings
    );
}

// ---------------------------------------------------------------------------------------
// Parameters, includes, refs

#[test]
fn include_shares_parameters_and_resolves_paths_against_the_included_file() {
    let s = load("scenes/include_main.xml");
    assert_eq!(s.shapes.len(), 2);
    let tri = shape(&s, "tri");
    match &tri.kind {
        ShapeKind::Obj { path } => {
            assert!(path.ends_with("parts/../meshes/triangle.obj") && path.is_file())
        }
        k => panic!("{k:?}"),
    }
    assert_close(tri.to_world.transform_point3(Vec3::ONE), Vec3::splat(2.0));
    let ball = shape(&s, "ball");
    assert_eq!(
        ball.kind,
        ShapeKind::Sphere {
            center: Vec3::ZERO,
            radius: 2.0
        }
    );
    assert_eq!(s.bsdfs[ball.bsdf.unwrap()].label, "shiny");
    // -D beats <default>, also inside the included file.
    let s = load_scene(
        &fixture("scenes/include_main.xml"),
        &[("radius".into(), "0.5".into())],
    )
    .unwrap();
    assert_eq!(
        shape(&s, "ball").kind,
        ShapeKind::Sphere {
            center: Vec3::ZERO,
            radius: 0.5
        }
    );
    assert_close(
        shape(&s, "tri").to_world.transform_point3(Vec3::ONE),
        Vec3::splat(0.5),
    );
}

#[test]
fn param_substitution_inside_values_and_forward_refs() {
    let s = load_str(
        "params",
        r#"<scene version="3.0.0">
            <default name="g" value="0.25"/>
            <default name="g2" value="0.75"/>
            <sensor type="perspective"/>
            <shape type="cube" id="c"><ref id="later"/></shape>
            <bsdf type="diffuse" id="later"><rgb name="reflectance" value="$g, $g2, $g"/></bsdf>
        </scene>"#,
    )
    .unwrap();
    let c = shape(&s, "c");
    assert_eq!(
        s.bsdfs[c.bsdf.unwrap()].kind,
        BsdfKind::Diffuse {
            reflectance: Vec3::new(0.25, 0.75, 0.25)
        }
    );
}

#[test]
fn defaults_when_everything_is_left_out() {
    let s = load_str(
        "defaults",
        r#"<scene version="3.0.0"><sensor type="perspective"/><shape type="sphere"/></scene>"#,
    )
    .unwrap();
    let c = &s.sensor;
    assert_eq!((c.film.width, c.film.height, c.sample_count), (768, 576, 4));
    assert_eq!((c.near_clip, c.far_clip), (0.01, 10000.0));
    assert_eq!(
        c.fov_axis,
        FovAxis::Diagonal,
        "fov from the default 50mm focal length"
    );
    // Mitsuba 3.9 prints x_fov = 38.1848 for the default perspective sensor.
    assert!((c.x_fov() - 38.1848).abs() < 1e-3, "{}", c.x_fov());
    assert_eq!(s.integrator.max_depth, -1);
    assert_eq!(s.integrator.rr_depth, 5);
    assert_eq!(
        s.shapes[0].bsdf, None,
        "default bsdf: Mitsuba's diffuse 0.5"
    );
    assert_eq!(s.shapes[0].label, "sphere_0");
    assert!(
        s.warnings.iter().any(|w| w.contains("no <film>")),
        "{:?}",
        s.warnings
    );
}

// ---------------------------------------------------------------------------------------
// Transforms compose in Mitsuba's order

#[test]
fn translate_then_rotate_applies_the_rotation_last() {
    let s = load_str(
        "order",
        r#"<scene version="3.0.0"><sensor type="perspective"/>
            <shape type="rectangle"><transform name="to_world">
                <translate x="1"/>
                <rotate y="1" angle="90"/>
            </transform></shape></scene>"#,
    )
    .unwrap();
    let m = s.shapes[0].to_world;
    // (0,0,0) → translate → (1,0,0) → rotate 90° about +y → (0,0,-1) (Mitsuba 3.9 agrees).
    assert_close(m.transform_point3(Vec3::ZERO), Vec3::new(0.0, 0.0, -1.0));
    // (0,1,0) stays on the axis of rotation: (1,1,0) → (0,1,-1).
    assert_close(m.transform_point3(Vec3::Y), Vec3::new(0.0, 1.0, -1.0));
}

#[test]
fn matrix_is_row_major_and_lookat_without_up() {
    let s = load_str(
        "matrix",
        r#"<scene version="3.0.0">
            <sensor type="perspective"><transform name="to_world">
                <lookat origin="0 0 1" target="0 0 0"/></transform></sensor>
            <shape type="rectangle"><transform name="to_world">
                <matrix value="1 0 0 1  0 1 0 2  0 0 1 3  0 0 0 1"/>
            </transform></shape></scene>"#,
    )
    .unwrap();
    assert_close(
        s.shapes[0].to_world.transform_point3(Vec3::ZERO),
        Vec3::new(1.0, 2.0, 3.0),
    );
    // Mitsuba 3.9: columns (0,1,0), (1,0,0), (0,0,-1), origin (0,0,1).
    let m = s.sensor.to_world;
    assert_close(m.x_axis.truncate(), Vec3::Y);
    assert_close(m.y_axis.truncate(), Vec3::X);
    assert_close(m.z_axis.truncate(), -Vec3::Z);
    assert_close(m.w_axis.truncate(), Vec3::Z);
}

// ---------------------------------------------------------------------------------------
// Every supported element

#[test]
fn all_elements_scene() {
    let s = load("scenes/all_elements.xml");
    assert_eq!(s.integrator.max_depth, 6);
    assert_eq!(s.integrator.rr_depth, 3);
    assert!(s.integrator.hide_emitters);
    let c = &s.sensor;
    assert_eq!(
        (c.fov, c.fov_axis, c.near_clip, c.far_clip),
        (45.0, FovAxis::Y, 0.1, 500.0)
    );
    assert_eq!(
        (c.film.width, c.film.height, c.sample_count),
        (320, 240, 16)
    );
    assert_close(
        c.to_world.transform_point3(Vec3::ZERO),
        Vec3::new(0.0, 1.0, 5.0),
    );
    assert!(
        s.warnings.iter().any(|w| w.contains("gaussian")),
        "{:?}",
        s.warnings
    );
    assert!(
        s.warnings.iter().any(|w| w.contains("\"seed\"")),
        "{:?}",
        s.warnings
    );

    let matte = s
        .bsdfs
        .iter()
        .find(|b| b.id.as_deref() == Some("matte"))
        .unwrap();
    assert_eq!(matte.label, "paper", "lpe_label overrides the id");
    assert_eq!(
        *bsdf_kind(&s, "grey"),
        BsdfKind::Diffuse {
            reflectance: Vec3::splat(0.25)
        }
    );
    assert_eq!(
        *bsdf_kind(&s, "mirror"),
        BsdfKind::Conductor {
            eta: Vec3::ZERO,
            k: Vec3::ONE,
            specular_reflectance: Vec3::ONE
        }
    );
    assert_eq!(
        *bsdf_kind(&s, "copperish"),
        BsdfKind::Conductor {
            eta: Vec3::new(0.2, 0.9, 1.1),
            k: Vec3::new(3.9, 2.4, 2.2),
            specular_reflectance: Vec3::splat(0.9)
        }
    );
    match bsdf_kind(&s, "brushed") {
        BsdfKind::RoughConductor {
            alpha_u,
            alpha_v,
            distribution,
            ..
        } => {
            assert_eq!(
                (*alpha_u, *alpha_v, *distribution),
                (0.05, 0.3, Distribution::Ggx)
            );
        }
        k => panic!("{k:?}"),
    }
    assert_eq!(
        *bsdf_kind(&s, "glass"),
        BsdfKind::Dielectric {
            int_ior: 1.5046,
            ext_ior: 1.000277,
            specular_reflectance: Vec3::ONE,
            specular_transmittance: Vec3::ONE
        }
    );
    match bsdf_kind(&s, "frosted") {
        BsdfKind::RoughDielectric {
            alpha_u,
            alpha_v,
            distribution,
            int_ior,
            ext_ior,
            specular_transmittance,
            ..
        } => {
            assert_eq!(
                (*alpha_u, *alpha_v, *distribution),
                (0.2, 0.2, Distribution::Beckmann)
            );
            assert_eq!((*int_ior, *ext_ior), (1.33, 1.000277));
            assert_close(*specular_transmittance, Vec3::new(0.9, 1.0, 0.9));
        }
        k => panic!("{k:?}"),
    }
    assert_eq!(
        *bsdf_kind(&s, "toy"),
        BsdfKind::Plastic {
            diffuse_reflectance: Vec3::new(0.8, 0.1, 0.1),
            specular_reflectance: Vec3::ONE,
            int_ior: 1.49,
            ext_ior: 1.000277,
            nonlinear: true
        }
    );
    match bsdf_kind(&s, "satin") {
        BsdfKind::RoughPlastic {
            alpha,
            distribution,
            int_ior,
            diffuse_reflectance,
            nonlinear,
            ..
        } => {
            assert_eq!(
                (*alpha, *distribution, *int_ior, *nonlinear),
                (0.15, Distribution::Ggx, 1.333, false)
            );
            assert_close(*diffuse_reflectance, Vec3::splat(0.5));
        }
        k => panic!("{k:?}"),
    }
    match bsdf_kind(&s, "leaf") {
        BsdfKind::TwoSided { inner } => {
            assert_eq!(
                s.bsdfs[*inner].label, "leaf",
                "an anonymous inner bsdf takes the twosided's label"
            );
            assert_eq!(
                s.bsdfs[*inner].kind,
                BsdfKind::Diffuse {
                    reflectance: Vec3::new(0.1, 0.5, 0.1)
                }
            );
        }
        k => panic!("{k:?}"),
    }
    match bsdf_kind(&s, "matte-2s") {
        BsdfKind::TwoSided { inner } => assert_eq!(s.bsdfs[*inner].id.as_deref(), Some("matte")),
        k => panic!("{k:?}"),
    }

    let floor = shape(&s, "floor");
    assert_eq!(s.bsdfs[floor.bsdf.unwrap()].id.as_deref(), Some("leaf"));
    assert_close(
        floor.to_world.transform_point3(Vec3::new(1.0, 1.0, 0.0)),
        Vec3::new(10.0, 0.0, -10.0),
    );
    let bx = shape(&s, "box");
    assert_close(
        bx.to_world.transform_point3(Vec3::ONE),
        Vec3::new(1.5, 2.0, 0.5),
    );
    let ball = shape(&s, "ball");
    assert_eq!(
        ball.kind,
        ShapeKind::Sphere {
            center: Vec3::new(-1.0, 1.0, 0.0),
            radius: 0.5
        }
    );
    let inline = &s.bsdfs[ball.bsdf.unwrap()];
    assert_eq!(inline.id, None);
    assert!(inline.label.starts_with("dielectric_"), "{}", inline.label);
    let lamp = shape(&s, "lamp");
    assert_eq!(lamp.kind, ShapeKind::Disk);
    assert_eq!(lamp.label, "lamp-shape");
    assert!(lamp.flip_normals);
    assert_close(
        lamp.to_world.transform_point3(Vec3::ZERO),
        Vec3::new(0.0, 3.0, 0.0),
    );
    let le = lamp.emitter.as_ref().unwrap();
    assert_eq!(le.label, "lamp-light", "the emitter's id names the light");
    assert_eq!(
        le.kind,
        EmitterKind::Area {
            radiance: Vec3::new(10.0, 9.0, 8.0)
        }
    );
    assert!(matches!(&shape(&s, "tri-obj").kind, ShapeKind::Obj { path } if path.is_file()));
    let ply = shape(&s, "tri-ply");
    assert!(matches!(&ply.kind, ShapeKind::Ply { path } if path.is_file()));
    assert_eq!(ply.emitter.as_ref().unwrap().label, "tri-ply");
    assert_eq!(
        ply.emitter.as_ref().unwrap().kind,
        EmitterKind::Area {
            radiance: Vec3::ONE
        }
    );
    let anon = s.shapes.last().unwrap();
    assert_eq!(anon.id, None);
    assert_eq!(anon.label, format!("rectangle_{}", s.shapes.len() - 1));
    match &s.bsdfs[anon.bsdf.unwrap()].kind {
        BsdfKind::RoughConductor {
            alpha_u,
            distribution,
            ..
        } => {
            assert_eq!(
                (*alpha_u, *distribution),
                (0.1, Distribution::Beckmann),
                "Mitsuba's defaults"
            );
        }
        k => panic!("{k:?}"),
    }

    assert_eq!(s.emitters.len(), 3);
    assert_eq!(s.emitters[0].label, "key");
    assert_eq!(
        s.emitters[0].kind,
        EmitterKind::Point {
            position: Vec3::new(0.0, 4.0, 2.0),
            intensity: Vec3::splat(50.0)
        }
    );
    assert_eq!(s.emitters[1].label, "point_1");
    assert_eq!(
        s.emitters[1].kind,
        EmitterKind::Point {
            position: Vec3::new(2.0, 3.0, 4.0),
            intensity: Vec3::ONE
        }
    );
    assert_eq!(s.emitters[2].label, "sky");
    assert_eq!(
        s.emitters[2].kind,
        EmitterKind::Constant {
            radiance: Vec3::new(0.1, 0.2, 0.3)
        }
    );
}

// ---------------------------------------------------------------------------------------
// Errors: file, line and a useful message

#[track_caller]
fn check_err(e: &SceneError, file_suffix: &str, line: u32, needles: &[&str]) {
    assert!(
        e.file.ends_with(file_suffix),
        "file {} (error: {e})",
        e.file.display()
    );
    assert_eq!(e.line, line, "line (error: {e})");
    assert!(e.column >= 1, "column (error: {e})");
    for n in needles {
        assert!(e.message.contains(n), "message should contain {n:?}: {e}");
    }
    let shown = e.to_string();
    assert!(
        shown.starts_with(&format!("{}:{}:{}: ", e.file.display(), e.line, e.column)),
        "{shown}"
    );
}

#[test]
fn error_unknown_plugin() {
    let e = load_err("scenes/unknown_plugin.xml");
    check_err(
        &e,
        "unknown_plugin.xml",
        3,
        &[
            "shape",
            "\"hyperboloid\"",
            "rectangle, cube, sphere, disk, obj, ply",
        ],
    );
    assert_eq!(e.column, 5);
}

#[test]
fn error_missing_include() {
    let e = load_err("scenes/missing_include.xml");
    check_err(
        &e,
        "missing_include.xml",
        3,
        &["included file", "parts/does-not-exist.xml"],
    );
}

#[test]
fn error_bad_number() {
    let e = load_err("scenes/bad_number.xml");
    check_err(
        &e,
        "bad_number.xml",
        4,
        &["could not parse floating point value \"1.5x\""],
    );
}

#[test]
fn error_unread_property() {
    let e = load_err("scenes/unread_property.xml");
    check_err(
        &e,
        "unread_property.xml",
        5,
        &[
            "unreferenced property float \"roughness\"",
            "bsdf",
            "\"diffuse\"",
        ],
    );
    assert_eq!(e.column, 9);
}

#[test]
fn error_undefined_param() {
    let e = load_err("scenes/undefined_param.xml");
    check_err(
        &e,
        "undefined_param.xml",
        9,
        &["undefined parameter $radius", "-D radius=", "defined: spp"],
    );
    // Defining it on the command line fixes it.
    let s = load_scene(
        &fixture("scenes/undefined_param.xml"),
        &[("radius".into(), "3".into())],
    )
    .unwrap();
    assert_eq!(
        s.shapes[0].kind,
        ShapeKind::Sphere {
            center: Vec3::ZERO,
            radius: 3.0
        }
    );
    assert_eq!(s.sensor.sample_count, 16);
}

#[test]
fn error_missing_mesh() {
    let e = load_err("scenes/missing_mesh.xml");
    check_err(
        &e,
        "missing_mesh.xml",
        4,
        &["mesh file \"meshes/teapot.obj\" not found"],
    );
}

#[test]
fn error_named_conductor_material() {
    let e = load_err("scenes/conductor_material.xml");
    check_err(
        &e,
        "conductor_material.xml",
        4,
        &["conductor", "\"Au\"", "\"none\"", "eta and k"],
    );
}

#[test]
fn error_bad_ref_suggests() {
    let e = load_err("scenes/bad_ref.xml");
    check_err(&e, "bad_ref.xml", 5, &["whit", "did you mean \"white\""]);
}

#[test]
fn error_include_cycle() {
    let e = load_err("scenes/include_cycle.xml");
    check_err(&e, "cycle.xml", 2, &["recursive include"]);
}

#[test]
fn error_inline_cases() {
    let cases: &[(&str, &str, u32, &str)] = &[
        (
            "noversion",
            r#"<scene><sensor type="perspective"/></scene>"#,
            1,
            "missing version",
        ),
        (
            "badxml",
            "<scene version=\"3.0.0\">\n<shape type=\"cube\">\n</scene>",
            3,
            "XML syntax error",
        ),
        (
            "wrongtype",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<shape type=\"sphere\"><string name=\"radius\" value=\"2\"/></shape></scene>",
            2,
            "wrong type (expected float, got string)",
        ),
        (
            "badattr",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<shape type=\"cube\"><transform name=\"to_world\"><translate x=\"1\" w=\"2\"/></transform></shape></scene>",
            2,
            "unexpected attribute \"w\"",
        ),
        (
            "dupid",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><bsdf type=\"diffuse\" id=\"a\"/>\n<bsdf type=\"diffuse\" id=\"a\"/></scene>",
            2,
            "duplicate id \"a\"",
        ),
        (
            "texture",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<bsdf type=\"diffuse\"><texture type=\"bitmap\" name=\"reflectance\"/></bsdf></scene>",
            2,
            "unsupported element <texture>",
        ),
        (
            "spectrum",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<bsdf type=\"diffuse\"><spectrum name=\"reflectance\" value=\"400:0.1, 700:0.5\"/></bsdf></scene>",
            2,
            "only a constant spectrum",
        ),
        (
            "ior",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<bsdf type=\"dielectric\"><string name=\"int_ior\" value=\"glass\"/></bsdf></scene>",
            2,
            "unknown IOR name \"glass\"",
        ),
        (
            "nosensor",
            "<scene version=\"3.0.0\"><shape type=\"cube\"/></scene>",
            0,
            "no <sensor>",
        ),
        (
            "toparea",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<emitter type=\"area\"/></scene>",
            2,
            "must be nested in the <shape>",
        ),
        (
            "integrator",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<integrator type=\"volpath\"/></scene>",
            2,
            "unsupported integrator plugin type \"volpath\"",
        ),
        (
            "rgb",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<bsdf type=\"diffuse\"><rgb name=\"reflectance\" value=\"0.1, 0.2\"/></bsdf></scene>",
            2,
            "could not parse RGB value",
        ),
        (
            "bool",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<shape type=\"cube\"><boolean name=\"flip_normals\" value=\"yes\"/></shape></scene>",
            2,
            "could not parse boolean value \"yes\"",
        ),
        (
            "twosided2",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><bsdf type=\"twosided\"><bsdf type=\"diffuse\"/>\n<bsdf type=\"diffuse\"/></bsdf></scene>",
            2,
            "two different bsdfs",
        ),
        (
            "label",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<shape type=\"cube\" id=\"it's\"/></scene>",
            2,
            "cannot be used in light path expressions",
        ),
        (
            "dollar",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n<shape type=\"sphere\"><float name=\"radius\" value=\"$\"/></shape></scene>",
            2,
            "without a parameter name",
        ),
        (
            "reflectance",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><bsdf type=\"diffuse\">\n<rgb name=\"reflectance\" value=\"1.2, 0.5, 0.5\"/></bsdf></scene>",
            2,
            "\"reflectance\" = rgb 1.2, 0.5, 0.5 is outside [0, 1]",
        ),
        (
            "transmittance",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><bsdf type=\"dielectric\">\n<rgb name=\"specular_transmittance\" value=\"0.5, -0.1, 0.5\"/></bsdf></scene>",
            2,
            "\"specular_transmittance\" = rgb 0.5, -0.1, 0.5 is outside [0, 1]",
        ),
        (
            "plasticrgb",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><bsdf type=\"roughplastic\">\n<rgb name=\"diffuse_reflectance\" value=\"0.5, 0.5, 1.01\"/></bsdf></scene>",
            2,
            "outside [0, 1]",
        ),
        (
            "roughior",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><bsdf type=\"roughdielectric\">\n<float name=\"int_ior\" value=\"1.5\"/><float name=\"ext_ior\" value=\"1.5\"/></bsdf></scene>",
            2,
            "int_ior and ext_ior are both 1.5",
        ),
        (
            "roughplasticior",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><bsdf type=\"roughplastic\"><float name=\"ext_ior\" value=\"1.5\"/>\n<float name=\"int_ior\" value=\"1.5\"/></bsdf></scene>",
            2,
            "a rough interface needs them to differ",
        ),
        (
            "refshape",
            "<scene version=\"3.0.0\"><sensor type=\"perspective\"/><shape type=\"cube\" id=\"c\"/>\n<shape type=\"cube\"><ref id=\"c\"/></shape></scene>",
            2,
            "names a shape",
        ),
    ];
    for (name, xml, line, needle) in cases {
        let e = match load_str(name, xml) {
            Ok(_) => panic!("{name} should fail"),
            Err(e) => e,
        };
        assert_eq!(e.line, *line, "{name}: {e}");
        assert!(
            e.message.contains(needle),
            "{name}: expected {needle:?} in: {e}"
        );
        assert!(e.file.ends_with("scene.xml"), "{name}: {e}");
    }
}

/// What Mitsuba 3 accepts next to what it refuses above: rgb reflectances at 0 and 1, a
/// grey `float` above 1 (not checked there either), equal indices on a smooth dielectric
/// (an index-matched boundary) and on a smooth plastic.
#[test]
fn accepted_like_mitsuba() {
    let xml = r#"<scene version="3.0.0"><sensor type="perspective"/>
        <bsdf type="diffuse" id="edge"><rgb name="reflectance" value="0, 1, 0.5"/></bsdf>
        <bsdf type="diffuse" id="grey"><float name="reflectance" value="1.2"/></bsdf>
        <bsdf type="dielectric" id="matched"><float name="int_ior" value="1.33"/><float name="ext_ior" value="1.33"/></bsdf>
        <bsdf type="plastic" id="plastic"><float name="int_ior" value="1.5"/><float name="ext_ior" value="1.5"/></bsdf>
        <bsdf type="roughdielectric" id="rough"><float name="int_ior" value="1.5"/></bsdf>
    </scene>"#;
    let s = load_str("accepted", xml).unwrap();
    match bsdf_kind(&s, "edge") {
        BsdfKind::Diffuse { reflectance } => assert_eq!(*reflectance, Vec3::new(0.0, 1.0, 0.5)),
        other => panic!("{other:?}"),
    }
    match bsdf_kind(&s, "grey") {
        BsdfKind::Diffuse { reflectance } => assert_eq!(*reflectance, Vec3::splat(1.2)),
        other => panic!("{other:?}"),
    }
    assert!(
        matches!(bsdf_kind(&s, "matched"), BsdfKind::Dielectric { int_ior, ext_ior, .. } if int_ior == ext_ior)
    );
    assert!(matches!(
        bsdf_kind(&s, "rough"),
        BsdfKind::RoughDielectric { .. }
    ));
}

#[test]
fn error_display_without_position() {
    let e = load_scene(Path::new("/nonexistent/pathlog/scene.xml"), &[]).unwrap_err();
    assert_eq!(e.line, 0);
    assert!(
        e.to_string()
            .starts_with("/nonexistent/pathlog/scene.xml: cannot read scene file"),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------
// Every XML snippet of docs/scene-reference.md loads

#[test]
fn doc_snippets_load() {
    let doc = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/scene-reference.md"),
    )
    .unwrap();
    let mut snippets = Vec::new();
    let mut current: Option<String> = None;
    for line in doc.lines() {
        match (&mut current, line.trim_start()) {
            (None, "```xml") => current = Some(String::new()),
            (Some(_), "```") => snippets.push(current.take().unwrap()),
            (Some(s), _) => {
                s.push_str(line);
                s.push('\n');
            }
            _ => {}
        }
    }
    assert!(snippets.len() >= 6, "found {} snippets", snippets.len());
    for (i, snippet) in snippets.iter().enumerate() {
        let sensor = if snippet.contains("<sensor") {
            ""
        } else {
            r#"<sensor type="perspective"/>"#
        };
        let white = if snippet.contains("<ref id=\"white\"/>") {
            r#"<bsdf type="diffuse" id="white"/>"#
        } else {
            ""
        };
        let xml = format!("<scene version=\"3.0.0\">{white}{sensor}\n{snippet}</scene>");
        if let Err(e) = load_str(&format!("snippet{i}"), &xml) {
            panic!("doc snippet {i} does not load: {e}\n{snippet}");
        }
    }
}

#[test]
fn messages_name_the_true_place_and_limit() {
    // A truncated file: the error is at its end, not at 1:1.
    let e = load_str(
        "truncated",
        "<scene version=\"3.0.0\">\n  <sensor type=\"perspective\">\n    <film type=\"hdrfilm\">\n      <integer name=\"width\" value=\"32\"/",
    )
    .unwrap_err();
    assert_eq!(e.line, 4, "{e}");
    assert!(e.message.contains("unexpected end"), "{e}");
    // Integer limits say what the limit is.
    let e = load_str(
        "big-spp",
        "<scene version=\"3.0.0\"><sensor type=\"perspective\"><sampler type=\"independent\"><integer name=\"sample_count\" value=\"5000000000\"/></sampler></sensor></scene>",
    )
    .unwrap_err();
    assert!(e.message.contains("between 1 and 4294967295"), "{e}");
    // A long chain of includes (none recursive) is refused as too deep, not as recursive.
    let dir = std::env::temp_dir().join(format!("pathlog-scene-test-{}-chain", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for i in 0..40 {
        let body = if i < 39 {
            format!("<include filename=\"c{}.xml\"/>", i + 1)
        } else {
            String::new()
        };
        std::fs::write(
            dir.join(format!("c{i}.xml")),
            format!("<scene version=\"3.0.0\">{body}</scene>"),
        )
        .unwrap();
    }
    let e = load_scene(&dir.join("c0.xml"), &[]).unwrap_err();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(e.message.contains("nested more than 32 deep"), "{e}");
    assert!(!e.message.contains("recursive"), "{e}");
}

// ---------------------------------------------------------------------------------------
// Emitters and spheres as Mitsuba 3.9.1 reads them (hunt2)

#[test]
fn emitter_spectrum_is_d65_times_the_value_and_rgb_or_float_is_grey() {
    // Mitsuba's RGB variants take an emitter's constant <spectrum> as an illuminant: v times
    // the D65 spectrum's sRGB colour (1.20479, 0.948291, 0.908916), not grey v (a 17 % redder
    // deficit in pathlog before). A bsdf's spectrum stays grey.
    let s = load_str(
        "d65",
        r#"<scene version="3.0.0"><sensor type="perspective"/>
            <emitter type="point"><spectrum name="intensity" value="4"/></emitter>
            <emitter type="constant"><spectrum name="radiance" value="0.5"/></emitter>
            <emitter type="point"><rgb name="intensity" value="4"/></emitter>
            <emitter type="point"><float name="intensity" value="4"/></emitter>
            <shape type="sphere" id="lamp"><emitter type="area"><spectrum name="radiance" value="2"/></emitter></shape>
            <shape type="sphere" id="grey"><bsdf type="diffuse"><spectrum name="reflectance" value="0.5"/></bsdf></shape>
        </scene>"#,
    )
    .unwrap();
    let d65 = Vec3::new(1.204_793_9, 0.948_291, 0.908_916_06);
    match s.emitters[0].kind {
        EmitterKind::Point { intensity, .. } => assert_close(intensity, 4.0 * d65),
        ref k => panic!("{k:?}"),
    }
    match s.emitters[1].kind {
        EmitterKind::Constant { radiance } => assert_close(radiance, 0.5 * d65),
        ref k => panic!("{k:?}"),
    }
    for e in &s.emitters[2..4] {
        match e.kind {
            EmitterKind::Point { intensity, .. } => assert_eq!(intensity, Vec3::splat(4.0)),
            ref k => panic!("{k:?}"),
        }
    }
    match shape(&s, "lamp").emitter.as_ref().unwrap().kind {
        EmitterKind::Area { radiance } => assert_close(radiance, 2.0 * d65),
        ref k => panic!("{k:?}"),
    }
    assert_eq!(
        s.bsdfs[shape(&s, "grey").bsdf.unwrap()].kind,
        BsdfKind::Diffuse {
            reflectance: Vec3::splat(0.5)
        }
    );
}

#[test]
fn a_second_constant_emitter_is_an_error_as_in_mitsuba() {
    // Mitsuba 3.9.1: "[Scene] Only one environment emitter can be specified per scene."
    // pathlog used to add the two radiances silently.
    let e = load_str(
        "two-constants",
        "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n\
         <emitter type=\"constant\"/>\n\
         <emitter type=\"point\"/>\n\
         <emitter type=\"constant\"><rgb name=\"radiance\" value=\"2\"/></emitter>\n\
         </scene>",
    )
    .unwrap_err();
    check_err(
        &e,
        "scene.xml",
        4,
        &[
            "second constant emitter",
            "scene.xml:2",
            "only one environment emitter",
        ],
    );
}

#[test]
fn sphere_with_non_uniform_scale_loads_with_a_warning() {
    // Mitsuba warns ("'to_world' transform shouldn't contain non-uniform scaling!") and
    // renders the sphere of radius |to_world · x̂|; pathlog used to refuse the scene.
    let s = load_str(
        "nonuniform-sphere",
        "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>\n\
         <shape type=\"sphere\" id=\"s\">\n\
         <transform name=\"to_world\"><scale x=\"2\" y=\"1\" z=\"0.5\"/></transform></shape>\n\
         <shape type=\"sphere\" id=\"u\">\n\
         <transform name=\"to_world\"><scale x=\"-2\" y=\"2\" z=\"2\"/></transform></shape>\n\
         </scene>",
    )
    .unwrap();
    let w: Vec<_> = s
        .warnings
        .iter()
        .filter(|w| w.contains("scales non-uniformly"))
        .collect();
    assert_eq!(w.len(), 1, "{:?}", s.warnings);
    assert!(w[0].contains("scene.xml:2:"), "{w:?}");
    assert!(w[0].contains("non-uniformly"), "{w:?}");
    assert!(matches!(shape(&s, "s").kind, ShapeKind::Sphere { .. }));
}
