//! Light sampling: the densities NEE reports agree with the directions it produces and with
//! the densities MIS evaluates for BSDF-sampled hits.

use std::f32::consts::PI;
use std::path::{Path, PathBuf};

use glam::Vec3;
use pathlog::trace::scene::load_scene;
use pathlog::trace::world::{Light, World};

fn scene(name: &str, body: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("lights");
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    std::fs::write(
        &p,
        format!(
            "<scene version=\"3.0.0\">\n<sensor type=\"perspective\"><transform name=\"to_world\"><lookat origin=\"0,0,5\" target=\"0,0,0\" up=\"0,1,0\"/></transform>\
             <film type=\"hdrfilm\"><integer name=\"width\" value=\"8\"/><integer name=\"height\" value=\"8\"/><rfilter type=\"box\"/></film></sensor>\n{body}\n</scene>\n"
        ),
    )
    .unwrap();
    p
}

fn world(path: &Path) -> World {
    let desc = load_scene(path, &[]).unwrap();
    World::build(&desc, 8, 8).unwrap()
}

/// A tiny LCG so the test is deterministic without the renderer's sampler.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn uniform_sphere(u: f32, v: f32) -> Vec3 {
    let z = 1.0 - 2.0 * u;
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(r * (2.0 * PI * v).cos(), r * (2.0 * PI * v).sin(), z)
}

#[test]
fn area_light_pdf_matches_its_samples_and_the_mis_density() {
    // A tilted, scaled rectangle light and a sphere light; a blocker nowhere near.
    let p = scene(
        "area.xml",
        r#"<shape type="rectangle" id="panel"><transform name="to_world"><scale x="0.7" y="0.3"/><rotate x="1" angle="30"/><translate y="2"/></transform>
             <emitter type="area"><rgb name="radiance" value="1,2,3"/></emitter></shape>
           <shape type="sphere" id="bulb"><point name="center" x="1.5" y="0.5" z="-1"/><float name="radius" value="0.4"/>
             <emitter type="area"><rgb name="radiance" value="4,4,4"/></emitter></shape>"#,
    );
    let w = world(&p);
    assert_eq!(w.lights.len(), 2);
    let mut rng = Rng(1);
    for origin in [Vec3::new(0.0, 0.0, 0.0), Vec3::new(-1.0, -0.5, 0.7)] {
        for l in 0..2 {
            // Pick light l: u_pick in its stratum.
            let u_pick = (l as f32 + 0.5) / 2.0;
            let n = 20_000;
            let mut omega_nee = 0.0f64;
            let mut checked = 0;
            let mut misses = 0;
            for _ in 0..n {
                let s = w.sample_light(origin, u_pick, (rng.next(), rng.next()), rng.next());
                let Some((got, ls)) = s else { continue };
                assert_eq!(got, l);
                assert!(!ls.delta);
                // The sample's direction really reaches the light at that distance...
                // (A ray aimed at a point on a sphere's silhouette can graze past it.)
                let Some(hit) = w.geometry.intersect(origin, ls.wi, 0.0, f32::INFINITY) else {
                    misses += 1;
                    omega_nee += 1.0 / f64::from(ls.pdf * 2.0);
                    continue;
                };
                assert!(
                    (hit.t - ls.dist).abs() < 1e-3 * ls.dist,
                    "light {l}: hit at {} but sampled at {}",
                    hit.t,
                    ls.dist
                );
                // ...and the density MIS evaluates for that hit is the sample's density.
                // (Away from the silhouette: at grazing angles the density is ~1/cos and the
                // hit point's rounding dominates.)
                if hit.shape as usize == shape_of(&w, l) && hit.ng.dot(-ls.wi).abs() > 0.1 {
                    let pdf = w.area_light_pdf(l, &hit, ls.wi);
                    assert!(
                        (pdf - ls.pdf).abs() <= 2e-3 * ls.pdf,
                        "light {l}: MIS pdf {pdf}, sample pdf {}",
                        ls.pdf
                    );
                    checked += 1;
                }
                // E[1/pdf] (without the selection probability) is the light's solid angle
                // of front-facing points.
                omega_nee += 1.0 / f64::from(ls.pdf * 2.0);
            }
            assert!(checked > n / 4, "light {l}: only {checked} samples checked");
            assert!(
                misses < n / 200,
                "light {l}: {misses} samples miss the light"
            );
            let omega_nee = omega_nee / f64::from(n);
            // The same solid angle by counting uniform directions that hit the light's front.
            let m = 400_000;
            let mut hits = 0;
            for _ in 0..m {
                let d = uniform_sphere(rng.next(), rng.next());
                if let Some(h) = w.geometry.intersect(origin, d, 0.0, f32::INFINITY)
                    && h.shape as usize == shape_of(&w, l)
                    && w.emitted(&h, d).is_some()
                {
                    hits += 1;
                }
            }
            let omega_count = 4.0 * std::f64::consts::PI * f64::from(hits) / f64::from(m);
            let rel = (omega_nee - omega_count).abs() / omega_count;
            assert!(
                rel < 0.03,
                "light {l} from {origin}: solid angle {omega_nee} by NEE, {omega_count} by counting"
            );
        }
    }
}

fn shape_of(w: &World, l: usize) -> usize {
    match w.lights[l] {
        Light::Area { shape, .. } => shape,
        _ => panic!("not an area light"),
    }
}

#[test]
fn point_and_constant_lights() {
    let p = scene(
        "point.xml",
        r#"<emitter type="point" id="bulb"><point name="position" x="0" y="3" z="4"/><rgb name="intensity" value="10,20,30"/></emitter>
           <emitter type="constant" id="sky"><rgb name="radiance" value="0.5,0.5,0.5"/></emitter>"#,
    );
    let w = world(&p);
    assert_eq!(w.lights.len(), 2);
    let (l, s) = w.sample_light(Vec3::ZERO, 0.1, (0.3, 0.6), 0.2).unwrap();
    assert_eq!(l, 0);
    assert!(s.delta);
    assert!((s.dist - 5.0).abs() < 1e-5);
    assert!(
        (s.radiance - Vec3::new(10.0, 20.0, 30.0) / 25.0)
            .abs()
            .max_element()
            < 1e-6
    );
    assert!(
        (s.pdf - 0.5).abs() < 1e-6,
        "selection probability of one of two lights"
    );
    // The constant emitter: uniform directions, density 1/(4π) times the selection.
    let mut rng = Rng(9);
    let n = 100_000;
    let (mut mean, mut zz) = (Vec3::ZERO, 0.0f64);
    for _ in 0..n {
        let (l, s) = w
            .sample_light(Vec3::ZERO, 0.9, (rng.next(), rng.next()), 0.0)
            .unwrap();
        assert_eq!(l, 1);
        assert!(!s.delta && s.dist.is_infinite());
        assert!((s.pdf - 0.5 / (4.0 * PI)).abs() < 1e-7);
        assert!(
            (s.pdf - w.env_pdf()).abs() < 1e-7,
            "MIS density of the environment"
        );
        assert!((s.wi.length() - 1.0).abs() < 1e-5);
        mean += s.wi;
        zz += f64::from(s.wi.z * s.wi.z);
    }
    mean /= n as f32;
    assert!(mean.length() < 0.01, "mean direction {mean}");
    assert!((zz / f64::from(n) - 1.0 / 3.0).abs() < 0.005);
    // Its contributions end in B, the point light's in L with its name.
    assert_eq!(w.light_event(1).ty, pathlog::event::EventType::Background);
    let e = w.light_event(0);
    assert_eq!(e.ty, pathlog::event::EventType::Light);
    assert_eq!(w.alphabet.light_name(e.light.unwrap()), "bulb");
}

#[test]
fn emitters_too_small_for_f32_are_never_sampled() {
    // Radius 1e-30: 4πr² is 0 in f32 (density 0); 1e-23: a subnormal area whose inverse
    // overflows (density ∞). Either made next-event estimation NaN (a user's whole image);
    // they emit no power, so NEE must not return them, and the 0.3-radius light still works.
    let p = scene(
        "tiny.xml",
        r#"<shape type="sphere" id="zero"><point name="center" x="0" y="0" z="1"/><float name="radius" value="1e-30"/><emitter type="area"/></shape>
           <shape type="sphere" id="subnormal"><point name="center" x="0" y="1" z="1"/><float name="radius" value="1e-23"/><emitter type="area"/></shape>
           <shape type="sphere" id="bulb"><point name="center" x="0" y="0" z="3"/><float name="radius" value="0.3"/><emitter type="area"/></shape>"#,
    );
    let w = world(&p);
    assert_eq!(w.lights.len(), 3);
    let mut rng = Rng(5);
    let mut found = [0usize; 3];
    for _ in 0..30_000 {
        let u = (rng.next(), (rng.next(), rng.next()), rng.next());
        if let Some((l, s)) = w.sample_light(Vec3::ZERO, u.0, u.1, u.2) {
            found[l] += 1;
            assert!(s.pdf > 0.0 && s.pdf.is_finite(), "light {l}: pdf {}", s.pdf);
            assert!(s.radiance.is_finite() && s.wi.is_finite());
        }
    }
    let tiny = |id: &str| {
        (0..3)
            .find(|&l| w.alphabet.light_name(w.light_event(l).light.unwrap()) == id)
            .unwrap()
    };
    assert_eq!(found[tiny("zero")], 0, "{found:?}");
    assert_eq!(found[tiny("subnormal")], 0, "{found:?}");
    assert!(found[tiny("bulb")] > 4_000, "{found:?}");
}

#[test]
fn a_degenerate_camera_transform_is_an_error_at_the_sensor() {
    let p = scene("cam.xml", "");
    let mut desc = load_scene(&p, &[]).unwrap();
    assert!(World::build(&desc, 8, 8).is_ok());
    for m in [
        glam::Mat4::from_scale(Vec3::ZERO),
        glam::Mat4::from_scale(Vec3::splat(1e30)),
        glam::Mat4::from_cols(glam::Vec4::X, glam::Vec4::X, glam::Vec4::Z, glam::Vec4::W),
    ] {
        desc.sensor.to_world = m;
        let e = World::build(&desc, 8, 8).err().expect("refused");
        assert_eq!(e.line, desc.sensor.at.line, "{e}");
        assert!(e.message.contains("sensor: to_world is degenerate"), "{e}");
    }
    // Scales are refused as Mitsuba refuses them; a mirror and a rotation are not scales.
    for m in [
        glam::Mat4::from_scale(Vec3::splat(2.0)),
        glam::Mat4::from_scale(Vec3::new(1.0, 1.0, 3.0)),
    ] {
        desc.sensor.to_world = m;
        let e = World::build(&desc, 8, 8).err().expect("refused");
        assert_eq!(e.line, desc.sensor.at.line, "{e}");
        assert!(e.message.contains("sensor: to_world scales"), "{e}");
    }
    for m in [
        glam::Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0)),
        glam::Mat4::from_rotation_y(0.7) * glam::Mat4::from_translation(Vec3::splat(3.0)),
    ] {
        desc.sensor.to_world = m;
        assert!(World::build(&desc, 8, 8).is_ok());
    }
}

#[test]
fn an_emitter_without_a_bsdf_reflects_nothing_as_in_mitsuba() {
    // Mitsuba gives a shape without a bsdf diffuse 0.5, and an emitting one black diffuse.
    let w = world(&scene(
        "bare-emitter.xml",
        "<shape type=\"rectangle\" id=\"lamp\"><emitter type=\"area\"><rgb name=\"radiance\" value=\"1\"/></emitter></shape>\n\
         <shape type=\"sphere\" id=\"ball\"/>",
    ));
    use pathlog::trace::bsdf::Bsdf;
    let reflectance = |i: usize| match &w.bsdfs[w.shape_bsdf[i]] {
        Bsdf::Diffuse(d) => d.reflectance,
        other => panic!("{other:?}"),
    };
    assert_eq!(reflectance(0), Vec3::ZERO);
    assert_eq!(reflectance(1), Vec3::splat(0.5));
}

#[test]
fn a_mesh_emits_towards_its_vertex_normals_as_mitsuba() {
    // The quad is wound to face +z but its vertex normals point to -z: Mitsuba's area
    // emitter decides the front with the shading frame (`Frame3f::cos_theta(si.wi)`), and
    // `Mesh::sample_position` reports the vertex normal, so the light shines towards -z.
    let mesh = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mesh/inverted_normals.obj");
    for flip in [false, true] {
        let p = scene(
            &format!("inverted-{flip}.xml"),
            &format!(
                r#"<shape type="obj" id="lamp"><string name="filename" value="{}"/><boolean name="flip_normals" value="{flip}"/>
                     <emitter type="area"><rgb name="radiance" value="1,1,1"/></emitter></shape>"#,
                mesh.display()
            ),
        );
        let w = world(&p);
        // The lit side: -z, or +z when flip_normals negates both normals.
        let lit = if flip { 1.0 } else { -1.0 };
        for side in [-1.0f32, 1.0] {
            let o = Vec3::new(0.1, 0.2, 2.0 * side);
            let d = Vec3::new(0.0, 0.0, -side);
            let h = w.geometry.intersect(o, d, 0.0, f32::INFINITY).unwrap();
            assert_eq!(
                w.emitted(&h, d).is_some(),
                side == lit,
                "flip={flip} side={side}"
            );
            let s = w.sample_light(o, 0.5, (0.3, 0.6), 0.2);
            assert_eq!(s.is_some(), side == lit, "flip={flip} side={side}");
            if side == lit {
                let pdf = w.area_light_pdf(0, &h, d);
                assert!(pdf > 0.0 && pdf.is_finite());
            }
        }
    }
}
