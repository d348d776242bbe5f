//! The tracer's geometry layer: analytic hits on every built-in shape, mesh loading, areas,
//! sampling, shadow-ray agreement and self-intersection avoidance.
#![cfg(feature = "trace")]

use std::f32::consts::PI;
use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3};
use pathlog::trace::geometry::{Geometry, Hit, offset_origin};
use pathlog::trace::mesh::{load_obj, load_ply};
use pathlog::trace::scene::{SceneDesc, ShapeDesc, ShapeKind, SrcLoc, load_scene};

fn at() -> SrcLoc {
    SrcLoc {
        file: PathBuf::from("test.xml"),
        line: 12,
        column: 5,
    }
}

fn mesh_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/mesh")
        .join(name)
}

fn shape(kind: ShapeKind, to_world: Mat4, flip_normals: bool) -> ShapeDesc {
    ShapeDesc {
        id: None,
        label: "s".into(),
        kind,
        to_world,
        flip_normals,
        face_normals: false,
        bsdf: None,
        emitter: None,
        at: at(),
    }
}

/// The Cornell box scene with its shapes replaced.
fn scene(shapes: Vec<ShapeDesc>) -> SceneDesc {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/cbox.xml");
    let mut desc = load_scene(&path, &[]).expect("cbox loads");
    desc.shapes = shapes;
    desc
}

fn build(shapes: Vec<ShapeDesc>) -> Geometry {
    Geometry::build(&scene(shapes)).expect("geometry builds")
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

fn assert_vec(a: Vec3, b: Vec3, tol: f32) {
    assert!((a - b).length() <= tol, "{a} != {b}");
}

fn hit(g: &Geometry, o: Vec3, d: Vec3) -> Hit {
    g.intersect(o, d.normalize(), 0.0, f32::INFINITY)
        .unwrap_or_else(|| panic!("ray {o} {d} should hit"))
}

/// Small deterministic generator for the randomized tests.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
    fn vec3(&mut self) -> Vec3 {
        Vec3::new(self.next(), self.next(), self.next())
    }
    fn dir(&mut self) -> Vec3 {
        let z = 1.0 - 2.0 * self.next();
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = 2.0 * PI * self.next();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }
}

fn rotated_scaled() -> Mat4 {
    Mat4::from_scale_rotation_translation(
        Vec3::new(2.0, 0.5, 3.0),
        Quat::from_axis_angle(Vec3::new(1.0, 1.0, 0.0).normalize(), 0.7),
        Vec3::new(1.0, -2.0, 0.5),
    )
}

#[test]
fn geometry_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<Geometry>();
}

#[test]
fn rectangle_hit_at_analytic_t_and_normal() {
    let g = build(vec![shape(ShapeKind::Rectangle, Mat4::IDENTITY, false)]);
    let h = hit(&g, Vec3::new(0.3, -0.4, 5.0), -Vec3::Z);
    assert!(close(h.t, 5.0, 1e-6));
    assert_vec(h.p, Vec3::new(0.3, -0.4, 0.0), 1e-6);
    assert_vec(h.ng, Vec3::Z, 1e-6);
    assert_vec(h.ns, Vec3::Z, 1e-6);
    assert_eq!(h.shape, 0);
    // From below: same normal, not turned towards the ray.
    let h = hit(&g, Vec3::new(0.3, -0.4, -2.0), Vec3::Z);
    assert!(close(h.t, 2.0, 1e-6));
    assert_vec(h.ng, Vec3::Z, 1e-6);
    // Outside the square.
    assert!(
        g.intersect(Vec3::new(1.01, 0.0, 1.0), -Vec3::Z, 0.0, f32::INFINITY)
            .is_none()
    );
    // tmax before the surface.
    assert!(
        g.intersect(Vec3::new(0.0, 0.0, 1.0), -Vec3::Z, 0.0, 0.99)
            .is_none()
    );
}

#[test]
fn transformed_and_flipped_rectangle() {
    let m = rotated_scaled();
    for flip in [false, true] {
        let g = build(vec![shape(ShapeKind::Rectangle, m, flip)]);
        let n = m
            .inverse()
            .transpose()
            .transform_vector3(Vec3::Z)
            .normalize();
        let n = if flip { -n } else { n };
        let target = m.transform_point3(Vec3::new(0.5, -0.25, 0.0));
        let o = target + Vec3::new(0.3, 0.2, 4.0);
        let d = (target - o).normalize();
        let h = hit(&g, o, d);
        assert!(close(h.t, (target - o).length(), 1e-5), "t {}", h.t);
        assert_vec(h.p, target, 1e-4);
        assert_vec(h.ng, n, 1e-5);
        assert_vec(h.ns, n, 1e-5);
    }
}

#[test]
fn mirrored_rectangle_keeps_inverse_transpose_normal() {
    let m = Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
    let g = build(vec![shape(ShapeKind::Rectangle, m, false)]);
    let h = hit(&g, Vec3::new(0.2, 0.2, 1.0), -Vec3::Z);
    assert_vec(h.ng, Vec3::Z, 1e-6);
}

#[test]
fn cube_faces_from_outside_and_inside() {
    let g = build(vec![shape(ShapeKind::Cube, Mat4::IDENTITY, false)]);
    assert_eq!(g.triangle_count(), 12);
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let mut n = Vec3::ZERO;
            n[axis] = sign;
            let tangent = Vec3::new(0.21, 0.13, 0.17) * (Vec3::ONE - n.abs());
            let h = hit(&g, n * 4.0 + tangent, -n);
            assert!(close(h.t, 3.0, 1e-6), "t {}", h.t);
            assert_vec(h.ng, n, 1e-6);
            assert_vec(h.p, n + tangent, 1e-6);
            // From the centre: the face's outward normal.
            let h = hit(&g, tangent, n);
            assert!(close(h.t, 1.0, 1e-6));
            assert_vec(h.ng, n, 1e-6);
        }
    }
    let g = build(vec![shape(ShapeKind::Cube, rotated_scaled(), true)]);
    let m = rotated_scaled();
    let n = m
        .inverse()
        .transpose()
        .transform_vector3(Vec3::X)
        .normalize();
    let target = m.transform_point3(Vec3::new(1.0, 0.1, -0.2));
    let h = hit(&g, target + n * 2.0, -n);
    assert!(close(h.t, 2.0, 1e-5), "t {}", h.t);
    assert_vec(h.ng, -n, 1e-5);
}

#[test]
fn sphere_hits_from_outside_and_inside() {
    let kind = ShapeKind::Sphere {
        center: Vec3::new(1.0, 0.0, 0.0),
        radius: 0.5,
    };
    let m = Mat4::from_translation(Vec3::new(0.0, 2.0, 0.0)) * Mat4::from_scale(Vec3::splat(2.0));
    // World centre (2, 2, 0), radius 1.
    let c = Vec3::new(2.0, 2.0, 0.0);
    for flip in [false, true] {
        let s = if flip { -1.0 } else { 1.0 };
        let g = build(vec![shape(kind.clone(), m, flip)]);
        assert_eq!(g.triangle_count(), 0);
        let h = hit(&g, c + Vec3::new(0.0, 0.0, 5.0), -Vec3::Z);
        assert!(close(h.t, 4.0, 1e-6), "t {}", h.t);
        assert_vec(h.ng, Vec3::Z * s, 1e-6);
        assert_eq!((h.shape, h.prim), (0, 0));
        // Off-centre: t from the quadratic.
        let o = c + Vec3::new(0.6, 0.0, 5.0);
        let h = hit(&g, o, -Vec3::Z);
        let expect = 5.0 - (1.0f32 - 0.36).sqrt();
        assert!(close(h.t, expect, 1e-6));
        assert!(close((h.p - c).length(), 1.0, 1e-6));
        // Camera inside: the far side, normal still outward (unless flipped).
        let h = hit(&g, c, Vec3::X);
        assert!(close(h.t, 1.0, 1e-6));
        assert_vec(h.ng, Vec3::X * s, 1e-6);
        assert_vec(h.ns, h.ng, 0.0);
        assert!(
            g.intersect(c + Vec3::new(1.01, 0.0, 5.0), -Vec3::Z, 0.0, f32::INFINITY)
                .is_none()
        );
        // Ray pointing away.
        assert!(
            g.intersect(c + Vec3::new(0.0, 0.0, 5.0), Vec3::Z, 0.0, f32::INFINITY)
                .is_none()
        );
    }
}

#[test]
fn sphere_with_non_uniform_scale_is_mitsubas_sphere_of_the_x_axis_radius() {
    // Mitsuba's sphere: radius |to_world · x̂| about to_world · 0, whatever the other axes
    // (it warns; the loader does too). pathlog used to refuse such a sphere.
    let kind = ShapeKind::Sphere {
        center: Vec3::ZERO,
        radius: 1.0,
    };
    let g = build(vec![shape(
        kind,
        Mat4::from_scale(Vec3::new(2.0, 1.0, 0.5)),
        false,
    )]);
    // Along z (scaled by 0.5) and y (by 1) the surface is still at distance 2.
    let h = hit(&g, Vec3::new(0.0, 0.0, 5.0), -Vec3::Z);
    assert!(close(h.t, 3.0, 1e-5), "{}", h.t);
    assert_vec(h.ng, Vec3::Z, 1e-5);
    let h = hit(&g, Vec3::new(0.0, 5.0, 0.0), -Vec3::Y);
    assert!(close(h.t, 3.0, 1e-5), "{}", h.t);
    assert!(close(g.shape_area(0), 16.0 * PI, 1e-5));
    let s = g.sample_shape(0, Vec3::new(0.0, 0.3, 0.7));
    assert!(close(s.p.length(), 2.0, 1e-5), "{}", s.p);
}

#[test]
fn mirrored_sphere_faces_inwards_as_mitsubas() {
    // Mitsuba flips a sphere's normals when its to_world mirrors (negative determinant): an
    // emitting sphere under scale(-1, 1, 1) is black from outside. pathlog kept them outward.
    let kind = ShapeKind::Sphere {
        center: Vec3::new(0.0, 0.0, 1.0),
        radius: 0.5,
    };
    let mirror = Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
    for (to_world, flip, inward) in [
        (mirror, false, true),
        (mirror, true, false),
        (Mat4::from_scale(Vec3::new(-1.0, -1.0, 1.0)), false, false),
        (Mat4::from_scale(Vec3::new(2.0, 2.0, -2.0)), false, true),
    ] {
        let g = build(vec![shape(kind.clone(), to_world, flip)]);
        let c = to_world.transform_point3(Vec3::new(0.0, 0.0, 1.0));
        let h = hit(&g, c + Vec3::new(0.0, 0.0, 5.0), -Vec3::Z);
        let out = Vec3::Z;
        let want = if inward { -out } else { out };
        assert_vec(h.ng, want, 1e-5);
        assert_vec(h.ns, want, 1e-5);
        // Light sampling sees the same side.
        let s = g.sample_shape(0, Vec3::new(0.0, 0.2, 0.6));
        let radial = (s.p - c).normalize();
        assert_vec(s.n, if inward { -radial } else { radial }, 1e-4);
    }
}

#[test]
fn disk_hits_and_misses() {
    let g = build(vec![shape(ShapeKind::Disk, Mat4::IDENTITY, false)]);
    let h = hit(&g, Vec3::new(0.6, 0.6, 3.0), -Vec3::Z);
    assert!(close(h.t, 3.0, 1e-6));
    assert_vec(h.ng, Vec3::Z, 1e-6);
    // Inside the square, outside the unit circle.
    assert!(
        g.intersect(Vec3::new(0.75, 0.75, 3.0), -Vec3::Z, 0.0, f32::INFINITY)
            .is_none()
    );
    let m = rotated_scaled();
    for flip in [false, true] {
        let g = build(vec![shape(ShapeKind::Disk, m, flip)]);
        let n = m
            .inverse()
            .transpose()
            .transform_vector3(Vec3::Z)
            .normalize();
        let n = if flip { -n } else { n };
        let target = m.transform_point3(Vec3::new(0.3, -0.6, 0.0));
        let o = target - Vec3::new(0.5, 1.0, 3.0);
        let h = hit(&g, o, target - o);
        assert!(close(h.t, (target - o).length(), 1e-5));
        assert_vec(h.p, target, 1e-4);
        assert_vec(h.ng, n, 1e-5);
        let outside = m.transform_point3(Vec3::new(0.75, 0.7, 0.0));
        assert!(
            g.intersect(o, (outside - o).normalize(), 0.0, f32::INFINITY)
                .is_none()
        );
    }
}

#[test]
fn areas_match_analytic_values() {
    let sphere = ShapeKind::Sphere {
        center: Vec3::new(0.0, 1.0, 0.0),
        radius: 0.5,
    };
    let g = build(vec![
        shape(
            ShapeKind::Rectangle,
            Mat4::from_scale(Vec3::new(2.0, 3.0, 1.0)),
            false,
        ),
        shape(ShapeKind::Cube, Mat4::IDENTITY, false),
        shape(sphere, Mat4::from_scale(Vec3::splat(3.0)), false),
        shape(
            ShapeKind::Disk,
            Mat4::from_scale(Vec3::new(2.0, 0.5, 7.0)),
            false,
        ),
        shape(ShapeKind::Disk, rotated_scaled(), false),
        shape(
            ShapeKind::Obj {
                path: mesh_path("quad.obj"),
            },
            Mat4::from_scale(Vec3::splat(2.0)),
            false,
        ),
        shape(ShapeKind::Cube, rotated_scaled(), false),
    ]);
    let expect = [
        4.0 * 6.0,
        24.0,
        4.0 * PI * 1.5 * 1.5,
        PI * 2.0 * 0.5,
        PI * 2.0 * 0.5,
        2.0 * 4.0,
        // Faces ±x: 4·(0.5·3), ±y: 4·(2·3), ±z: 4·(2·0.5), twice each.
        2.0 * 4.0 * (1.5 + 6.0 + 1.0),
    ];
    assert_eq!(g.shape_count(), expect.len());
    for (i, e) in expect.iter().enumerate() {
        assert!(
            close(g.shape_area(i), *e, 1e-4),
            "shape {i}: {} vs {e}",
            g.shape_area(i)
        );
    }
}

#[test]
fn samples_lie_on_the_surface_and_average_to_the_centroid() {
    let sphere_c = Vec3::new(0.5, 1.0, -2.0);
    let m = rotated_scaled();
    let shapes = vec![
        shape(ShapeKind::Rectangle, m, false),
        shape(ShapeKind::Cube, m, true),
        shape(
            ShapeKind::Sphere {
                center: sphere_c,
                radius: 0.7,
            },
            Mat4::IDENTITY,
            false,
        ),
        shape(ShapeKind::Disk, m, false),
        shape(
            ShapeKind::Ply {
                path: mesh_path("quad_binary.ply"),
            },
            Mat4::IDENTITY,
            false,
        ),
    ];
    let centroids = [
        m.transform_point3(Vec3::ZERO),
        m.transform_point3(Vec3::ZERO),
        sphere_c,
        m.transform_point3(Vec3::ZERO),
        Vec3::new(1.0, 0.5, 0.0),
    ];
    let g = build(shapes);
    let mut rng = Lcg(7);
    let n = 20000;
    for (s, centroid) in centroids.iter().enumerate() {
        let mut mean = Vec3::ZERO;
        for _ in 0..n {
            let smp = g.sample_shape(s, rng.vec3());
            assert!(close(smp.pdf_area, 1.0 / g.shape_area(s), 1e-6));
            assert!(close(smp.n.length(), 1.0, 1e-5));
            // On the surface: a ray towards the point along -n (from its front side) hits
            // it there with the same normal.
            let o = smp.p + smp.n * 0.01;
            let h = g
                .intersect(o, -smp.n, 0.0, 0.02)
                .unwrap_or_else(|| panic!("shape {s}: sample {} not on surface", smp.p));
            assert!((h.p - smp.p).length() < 1e-3, "{} vs {}", h.p, smp.p);
            assert!(h.ng.dot(smp.n) > 0.999);
            mean += smp.p;
        }
        mean /= n as f32;
        let scale = (g.bounds().1 - g.bounds().0).length();
        assert!(
            (mean - *centroid).length() < 0.01 * scale,
            "shape {s}: mean {mean} vs centroid {centroid}"
        );
    }
}

#[test]
fn occluded_agrees_with_intersect_on_random_rays() {
    let mut rng = Lcg(42);
    let mut shapes = Vec::new();
    for i in 0..24 {
        let m = Mat4::from_scale_rotation_translation(
            Vec3::splat(0.2) + rng.vec3() * 0.5,
            Quat::from_axis_angle(rng.dir(), rng.next() * 6.0),
            (rng.vec3() - 0.5) * 4.0,
        );
        let kind = match i % 4 {
            0 => ShapeKind::Rectangle,
            1 => ShapeKind::Cube,
            2 => ShapeKind::Disk,
            _ => ShapeKind::Sphere {
                center: (rng.vec3() - 0.5) * 3.0,
                radius: 0.2 + rng.next() * 0.4,
            },
        };
        let m = if matches!(kind, ShapeKind::Sphere { .. }) {
            Mat4::IDENTITY
        } else {
            m
        };
        shapes.push(shape(kind, m, i % 3 == 0));
    }
    // Brute-force reference: each shape in a scene of its own.
    let singles: Vec<Geometry> = shapes.iter().map(|s| build(vec![s.clone()])).collect();
    let g = build(shapes);
    let mut hits = 0;
    for _ in 0..4000 {
        let o = (rng.vec3() - 0.5) * 6.0;
        let d = rng.dir();
        let tmax = if rng.next() < 0.5 {
            f32::INFINITY
        } else {
            rng.next() * 6.0
        };
        let h = g.intersect(o, d, 0.0, tmax);
        assert_eq!(
            g.occluded(o, d, 0.0, tmax),
            h.is_some(),
            "ray {o} {d} {tmax}"
        );
        let reference = singles
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.intersect(o, d, 0.0, tmax).map(|h| (h.t, i)))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(
            h.map(|h| h.shape as usize),
            reference.map(|r| r.1),
            "ray {o} {d}: BVH and brute force disagree"
        );
        if let Some(h) = h {
            hits += 1;
            assert!(h.t > 0.0 && h.t < tmax);
            // Nothing closer: occluded just before the hit must be false.
            assert!(
                !g.occluded(o, d, 0.0, h.t * 0.999),
                "closer hit than {}",
                h.t
            );
        }
    }
    assert!(hits > 400, "only {hits} hits: scene too sparse to test");
}

#[test]
fn build_is_deterministic() {
    let shapes = vec![
        shape(ShapeKind::Cube, rotated_scaled(), false),
        shape(
            ShapeKind::Obj {
                path: mesh_path("quad.obj"),
            },
            Mat4::IDENTITY,
            false,
        ),
        shape(
            ShapeKind::Sphere {
                center: Vec3::ZERO,
                radius: 1.0,
            },
            Mat4::IDENTITY,
            false,
        ),
    ];
    let a = build(shapes.clone());
    let b = build(shapes);
    let mut rng = Lcg(3);
    for _ in 0..500 {
        let o = (rng.vec3() - 0.5) * 8.0;
        let d = rng.dir();
        assert_eq!(
            a.intersect(o, d, 0.0, f32::INFINITY),
            b.intersect(o, d, 0.0, f32::INFINITY)
        );
    }
    assert_eq!(a.bounds(), b.bounds());
}

#[test]
fn empty_scene_hits_nothing() {
    let g = build(vec![]);
    assert_eq!(g.shape_count(), 0);
    assert!(
        g.intersect(Vec3::ZERO, Vec3::Z, 0.0, f32::INFINITY)
            .is_none()
    );
    assert!(!g.occluded(Vec3::ZERO, Vec3::Z, 0.0, f32::INFINITY));
    assert_eq!(g.bounds(), (Vec3::ZERO, Vec3::ZERO));
}

#[test]
fn invalid_rays_hit_nothing() {
    let g = build(vec![shape(ShapeKind::Cube, Mat4::IDENTITY, false)]);
    assert!(
        g.intersect(Vec3::splat(f32::NAN), Vec3::Z, 0.0, f32::INFINITY)
            .is_none()
    );
    assert!(!g.occluded(Vec3::new(0.0, 0.0, -5.0), Vec3::Z, 1.0, 1.0));
}

#[test]
fn bounds_cover_the_scene() {
    let g = build(vec![
        shape(
            ShapeKind::Cube,
            Mat4::from_translation(Vec3::new(3.0, 0.0, 0.0)),
            false,
        ),
        shape(
            ShapeKind::Sphere {
                center: Vec3::new(0.0, -4.0, 0.0),
                radius: 0.5,
            },
            Mat4::IDENTITY,
            false,
        ),
    ]);
    let (lo, hi) = g.bounds();
    assert_vec(lo, Vec3::new(-0.5, -4.5, -1.0), 1e-6);
    assert_vec(hi, Vec3::new(4.0, 1.0, 1.0), 1e-6);
}

#[test]
fn obj_quad_loads_fan_triangulated_with_normals_and_uvs() {
    let m = load_obj(&mesh_path("quad.obj"), &at()).unwrap();
    assert_eq!(m.indices.len(), 2);
    assert_eq!(m.positions.len(), 4);
    assert!(m.normals.is_some() && m.uvs.is_some());
    let g = build(vec![shape(
        ShapeKind::Obj {
            path: mesh_path("quad.obj"),
        },
        Mat4::from_rotation_x(PI / 2.0),
        false,
    )]);
    // Rotating +z by 90° about x gives -y.
    let h = hit(&g, Vec3::new(1.5, -2.0, 0.5), Vec3::Y);
    assert!(close(h.t, 2.0, 1e-6));
    assert_vec(h.ng, -Vec3::Y, 1e-6);
    assert_vec(h.ns, -Vec3::Y, 1e-6);
    // uv (0.75, 0.5) with OBJ's v flipped: 1 - 0.5.
    assert!(
        (h.uv - glam::Vec2::new(0.75, 0.5)).length() < 1e-5,
        "{}",
        h.uv
    );
}

#[test]
fn vertex_normals_become_shading_normals() {
    for flip in [false, true] {
        let g = build(vec![shape(
            ShapeKind::Obj {
                path: mesh_path("tilted_normals.obj"),
            },
            Mat4::from_scale(Vec3::new(1.0, 1.0, 2.0)),
            flip,
        )]);
        let s = if flip { -1.0 } else { 1.0 };
        let h = hit(&g, Vec3::new(0.2, 0.2, 1.0), -Vec3::Z);
        assert_vec(h.ng, Vec3::Z * s, 1e-6);
        // Normal (1, 0, 1) under scale z=2: inverse transpose gives (1, 0, 0.5).
        assert_vec(h.ns, Vec3::new(1.0, 0.0, 0.5).normalize() * s, 1e-5);
    }
}

#[test]
fn ply_ascii_and_binary_load() {
    let a = load_ply(&mesh_path("quad_ascii.ply"), &at()).unwrap();
    assert_eq!(a.indices, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(a.normals.as_ref().map(|n| n[0]), Some(Vec3::Z));
    assert_eq!(
        a.uvs.as_ref().map(|u| u[2]),
        Some(glam::Vec2::new(1.0, 1.0))
    );
    let b = load_ply(&mesh_path("quad_binary.ply"), &at()).unwrap();
    assert_eq!(b.indices, vec![[0, 1, 2], [0, 2, 3], [4, 4, 4]]);
    assert!(b.normals.is_none() && b.uvs.is_none());
    assert_eq!(a.positions, b.positions[..4]);
    // The degenerate triangle stays in the BVH but not in the area.
    let g = build(vec![shape(
        ShapeKind::Ply {
            path: mesh_path("quad_binary.ply"),
        },
        Mat4::IDENTITY,
        false,
    )]);
    assert_eq!(g.triangle_count(), 3);
    assert!(close(g.shape_area(0), 2.0, 1e-6));
    let h = hit(&g, Vec3::new(1.9, 0.1, 1.0), -Vec3::Z);
    assert_eq!(h.prim, 0);
    let h = hit(&g, Vec3::new(0.1, 0.9, 1.0), -Vec3::Z);
    assert_eq!(h.prim, 1);
}

#[test]
fn broken_meshes_are_errors_naming_the_file() {
    let cases = [
        ("bad_index.obj", "line 5"),
        ("garbage.obj", "line 2"),
        ("bad_index.ply", "vertex 7"),
        ("garbage.ply", ""),
    ];
    for (name, detail) in cases {
        let path = mesh_path(name);
        let kind = if name.ends_with(".obj") {
            ShapeKind::Obj { path: path.clone() }
        } else {
            ShapeKind::Ply { path: path.clone() }
        };
        let e = Geometry::build(&scene(vec![shape(kind, Mat4::IDENTITY, false)])).unwrap_err();
        assert_eq!(e.file, PathBuf::from("test.xml"));
        assert_eq!((e.line, e.column), (12, 5));
        assert!(e.message.contains(name), "{name}: {}", e.message);
        assert!(e.message.contains(detail), "{name}: {}", e.message);
        // One line, the mesh line named once (ply-rs adds its own "Line N:" and a dump).
        assert!(!e.message.contains('\n'), "{name}: {}", e.message);
        assert!(!e.message.contains("Line "), "{name}: {}", e.message);
    }
    // Missing file.
    let e = load_obj(&mesh_path("does_not_exist.obj"), &at()).unwrap_err();
    assert!(e.message.contains("does_not_exist.obj"), "{}", e.message);
}

#[test]
fn offset_origin_prevents_self_hits_far_from_the_origin() {
    let mut rng = Lcg(11);
    for base in [
        Vec3::new(1e4, -2e4, 3e4),
        Vec3::new(0.3, 0.1, -0.2),
        Vec3::new(-5e3, 1e2, 7e3),
    ] {
        let m = Mat4::from_scale_rotation_translation(
            Vec3::splat(50.0),
            Quat::from_axis_angle(Vec3::new(0.3, 1.0, 0.2).normalize(), 0.9),
            base,
        );
        let shapes = vec![
            shape(ShapeKind::Rectangle, m, false),
            shape(
                ShapeKind::Sphere {
                    center: Vec3::ZERO,
                    radius: 1.0,
                },
                m * Mat4::from_translation(Vec3::new(0.0, 0.0, 3.0)),
                false,
            ),
        ];
        let g = build(shapes);
        let mut self_hits = 0;
        let mut trials = 0;
        for _ in 0..3000 {
            let s = (rng.next() * 2.0) as usize;
            let smp = g.sample_shape(s, rng.vec3());
            // Grazing direction: almost tangent, on a random side.
            let n = smp.n;
            let t = n.any_orthonormal_vector();
            let t =
                (t * (rng.next() * 6.0).cos() + n.cross(t) * (rng.next() * 6.0).sin()).normalize();
            let side = if rng.next() < 0.5 { 1.0 } else { -1.0 };
            let d = (t + n * side * 1e-3).normalize();
            let o = offset_origin(smp.p, n, d);
            trials += 1;
            // The plane cannot be hit again, nor the sphere when leaving outwards; leaving
            // inwards the only legitimate hit is the far end of the chord 2·r·|cos θ|.
            let chord = 2.0 * 50.0 * d.dot(n).abs();
            if let Some(h) = g.intersect(o, d, 0.0, f32::INFINITY)
                && h.shape as usize == s
                && (s == 0 || side > 0.0 || h.t < 0.5 * chord)
            {
                self_hits += 1;
            }
        }
        assert_eq!(self_hits, 0, "{self_hits}/{trials} self-hits near {base}");
    }
}

#[test]
fn shared_edges_are_watertight() {
    // Rays through the diagonal shared by a rectangle's two triangles, and through a cube's
    // face diagonals and edges, all under a rotation so that nothing is axis-aligned.
    let m = Mat4::from_scale_rotation_translation(
        Vec3::splat(1.7),
        Quat::from_axis_angle(Vec3::new(0.2, 0.9, 0.4).normalize(), 1.1),
        Vec3::new(0.3, -0.2, 0.1),
    );
    let g = build(vec![shape(ShapeKind::Rectangle, m, false)]);
    let n = m
        .inverse()
        .transpose()
        .transform_vector3(Vec3::Z)
        .normalize();
    let mut rng = Lcg(5);
    for i in 0..2000 {
        let s = -0.999 + 1.998 * (i as f32 / 1999.0);
        let target = m.transform_point3(Vec3::new(s, s, 0.0));
        let o = target + (n + (rng.vec3() - 0.5)) * 3.0;
        let d = (target - o).normalize();
        assert!(
            g.intersect(o, d, 0.0, f32::INFINITY).is_some(),
            "ray through the diagonal at {s} leaks"
        );
    }
    // Cube edges (x = 1, z = 1) and face diagonals (x = 1, y = z), hit from outside.
    let g = build(vec![shape(ShapeKind::Cube, m, false)]);
    for i in 0..2000 {
        let s = -0.999 + 1.998 * (i as f32 / 1999.0);
        for (local, out) in [
            (Vec3::new(1.0, s, 1.0), Vec3::new(1.0, 0.0, 1.0)),
            (Vec3::new(1.0, s, s), Vec3::new(1.0, 0.0, 0.0)),
        ] {
            let target = m.transform_point3(local);
            let dir_out = m.transform_vector3(out).normalize() + (rng.vec3() - 0.5) * 0.5;
            let o = target + dir_out * 3.0;
            let d = (target - o).normalize();
            assert!(
                g.intersect(o, d, 0.0, f32::INFINITY).is_some(),
                "ray through cube point {local} leaks"
            );
        }
    }
}

#[test]
fn surfaces_closer_than_the_bvh_epsilon_are_hit() {
    // A ray starting 5e-5 from a wall (as from a floor point next to a corner) must hit it,
    // although obvhs's box test ignores boxes that end closer than 1e-4.
    let wall = Mat4::from_translation(Vec3::X) * Mat4::from_rotation_y(-PI / 2.0);
    let g = build(vec![shape(ShapeKind::Rectangle, wall, false)]);
    let o = Vec3::new(1.0 - 5e-5, 0.1, 0.2);
    let d = Vec3::new(1.0, 0.3, -0.5).normalize();
    let h = g.intersect(o, d, 0.0, f32::INFINITY).expect("wall hit");
    assert!(close(h.t, 5e-5 / d.x, 1e-3), "t {}", h.t);
    assert_vec(h.ng, -Vec3::X, 1e-6);
    assert!(g.occluded(o, d, 0.0, 1.0));
    assert!(!g.occluded(o, d, 0.0, 4e-5 / d.x));
}

#[test]
fn shapes_beyond_the_traceable_range_are_errors_naming_the_shape() {
    use pathlog::trace::geometry::MAX_COORDINATE;
    // Just inside the limit builds; a box beyond it (which made obvhs's build index out of
    // bounds at ~1e19) or a non-finite one is an error at the shape's line.
    let inside = Mat4::from_scale(Vec3::splat(0.5 * MAX_COORDINATE));
    assert!(Geometry::build(&scene(vec![shape(ShapeKind::Rectangle, inside, false)])).is_ok());
    let cases = [
        (
            ShapeKind::Rectangle,
            Mat4::from_scale(Vec3::splat(1e20)),
            "reaches 1e20",
        ),
        (
            ShapeKind::Cube,
            Mat4::from_translation(Vec3::new(0.0, 2e16, 0.0)),
            "beyond ±1e16",
        ),
        (
            ShapeKind::Sphere {
                center: Vec3::ZERO,
                radius: 1e20,
            },
            Mat4::IDENTITY,
            "not finite",
        ),
        (
            ShapeKind::Disk,
            Mat4::from_scale(Vec3::splat(f32::INFINITY)),
            "not finite",
        ),
    ];
    for (kind, m, want) in cases {
        let err = match Geometry::build(&scene(vec![shape(kind.clone(), m, false)])) {
            Ok(_) => panic!("{kind:?} with {m} should be refused"),
            Err(e) => e,
        };
        assert_eq!((err.line, err.column), (12, 5), "{err}");
        assert!(err.message.contains(want), "{kind:?}: {err}");
    }
    // Mesh vertices: one beyond the limit, and one that its transform makes NaN (inf − inf;
    // a NaN vanishes from a min/max box, so it is checked on its own).
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("geometry-extent");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("big.obj");
    std::fs::write(&path, "v 1e38 1e38 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let mixing = Mat4::from_cols_array(&[
        10.0, 0.0, 0.0, 0.0, -10.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ]);
    for (m, want) in [(Mat4::IDENTITY, "reaches 1e38"), (mixing, "not finite")] {
        let obj = ShapeKind::Obj { path: path.clone() };
        match Geometry::build(&scene(vec![shape(obj, m, false)])) {
            Ok(_) => panic!("the mesh with {m} should be refused"),
            Err(e) => assert!(e.message.contains(want), "{e}"),
        }
    }
}

// Mitsuba 3's orientation conventions. The expected vectors were measured with Mitsuba 3.9.1
// (`scalar_rgb`, `Scene::ray_intersect` on the same shapes and rays): `si.n`, `si.sh_frame.n`
// and `si.sh_frame.s`.

fn obj(name: &str) -> ShapeKind {
    ShapeKind::Obj {
        path: mesh_path(name),
    }
}

/// The shading frame's tangent as the integrator builds it for an anisotropic BSDF.
fn tangent(h: &Hit) -> Vec3 {
    pathlog::trace::bsdf::Frame::from_normal_tangent(h.ns, h.dpdu).s
}

#[test]
fn vertex_normals_opposite_to_the_winding_are_kept_as_mitsuba() {
    for flip in [false, true] {
        let s = if flip { -1.0 } else { 1.0 };
        let g = build(vec![shape(
            obj("inverted_normals.obj"),
            Mat4::IDENTITY,
            flip,
        )]);
        for (o, d) in [
            (Vec3::new(0.3, 0.2, 2.0), -Vec3::Z),
            (Vec3::new(0.3, 0.2, -2.0), Vec3::Z),
        ] {
            let h = hit(&g, o, d);
            // Geometric normal: the winding's side; shading normal: the vertex normals',
            // never turned towards ng (the old convention did).
            assert_vec(h.ng, Vec3::Z * s, 1e-6);
            assert_vec(h.ns, -Vec3::Z * s, 1e-6);
        }
        // Area sampling reports the shading normal (the side an emitter emits to).
        let smp = g.sample_shape(0, Vec3::new(0.3, 0.6, 0.2));
        assert_vec(smp.n, -Vec3::Z * s, 1e-6);
    }
    // A tilted case: ns is the interpolated vertex normal, opposite to ng's hemisphere.
    let g = build(vec![shape(
        obj("tilted_quad_uv.obj"),
        Mat4::IDENTITY,
        false,
    )]);
    let h = hit(&g, Vec3::new(0.3, -0.2, 2.0), -Vec3::Z);
    assert_vec(h.ng, Vec3::new(-0.235702, 0.235702, 0.942809), 1e-5);
    assert_vec(h.ns, Vec3::new(0.0976981, 0.0108057, -0.995157), 1e-5);
}

#[test]
fn meshes_without_normals_get_smooth_vertex_normals_unless_face_normals() {
    // Mitsuba's OBJ and PLY loaders compute angle-weighted vertex normals from the
    // world-space mesh (so a non-uniform scale changes them as measured).
    for file in ["tent.obj", "tent.ply"] {
        let kind = if file.ends_with("ply") {
            ShapeKind::Ply {
                path: mesh_path(file),
            }
        } else {
            obj(file)
        };
        for (m, ng, ns) in [
            (
                Mat4::IDENTITY,
                Vec3::new(-1.0, 0.0, 1.0).normalize(),
                Vec3::new(-0.148554, 0.0, 0.988904),
            ),
            (
                Mat4::from_scale(Vec3::new(1.0, 1.0, 3.0)),
                Vec3::new(-0.948683, 0.0, 0.316228),
                Vec3::new(-0.21467, 0.0, 0.976687),
            ),
        ] {
            let g = build(vec![shape(kind.clone(), m, false)]);
            let h = hit(&g, Vec3::new(-0.2, 0.1, 5.0), -Vec3::Z);
            assert_vec(h.ng, ng, 1e-5);
            assert_vec(h.ns, ns, 1e-5);
            let mut faceted = shape(kind.clone(), m, false);
            faceted.face_normals = true;
            let h = hit(&build(vec![faceted]), Vec3::new(-0.2, 0.1, 5.0), -Vec3::Z);
            assert_vec(h.ns, ng, 1e-5);
        }
    }
    // face_normals also drops normals the file has.
    let mut faceted = shape(obj("tilted_quad.obj"), Mat4::IDENTITY, true);
    faceted.face_normals = true;
    let h = hit(&build(vec![faceted]), Vec3::new(0.3, -0.2, 2.0), -Vec3::Z);
    assert_vec(h.ns, h.ng, 0.0);
    assert_vec(tangent(&h), Vec3::new(0.970143, 0.0, 0.242536), 1e-5);
}

#[test]
fn mesh_tangents_follow_dp_du_as_mitsuba() {
    let o = Vec3::new(0.3, -0.2, 2.0);
    // (file, flip, expected tangent): without uvs the barycentric parameterisation (p1 - p0);
    // with uvs the uv axes; with degenerate uvs coordinate_system(face normal).
    for (file, flip, s) in [
        (
            "tilted_quad.obj",
            false,
            Vec3::new(0.995212, -0.00385666, -0.0976616),
        ),
        (
            "tilted_quad.obj",
            true,
            Vec3::new(0.995212, -0.00385666, -0.0976616),
        ),
        (
            "tilted_quad_uv.obj",
            false,
            Vec3::new(-0.0254242, 0.999642, 0.00835839),
        ),
        (
            "tilted_quad_uv.obj",
            true,
            Vec3::new(-0.0254242, 0.999642, 0.00835839),
        ),
        (
            "degenerate_uv.obj",
            false,
            Vec3::new(0.994838, 0.0265153, -0.0979546),
        ),
    ] {
        let g = build(vec![shape(obj(file), Mat4::IDENTITY, flip)]);
        let h = hit(&g, o, -Vec3::Z);
        let got = tangent(&h);
        assert!(
            (got - s).length() < 1e-5,
            "{file} flip={flip}: {got} != {s}"
        );
        assert!(got.dot(h.ns).abs() < 1e-6);
    }
}

#[test]
fn built_in_shape_tangents_follow_dp_du_as_mitsuba() {
    let rot30 = Mat4::from_rotation_z(PI / 6.0);
    let cases: Vec<(ShapeKind, Mat4, bool, Vec3, Vec3, Vec3)> = vec![
        // Rectangle: the object +x axis, whatever flip_normals.
        (
            ShapeKind::Rectangle,
            rot30,
            false,
            Vec3::new(0.3, 0.2, 2.0),
            -Vec3::Z,
            Vec3::new(0.866025, 0.5, 0.0),
        ),
        (
            ShapeKind::Rectangle,
            Mat4::IDENTITY,
            true,
            Vec3::new(0.3, 0.2, 2.0),
            -Vec3::Z,
            Vec3::X,
        ),
        // Disk: the radial direction, through a non-uniform scale.
        (
            ShapeKind::Disk,
            Mat4::from_scale(Vec3::new(2.0, 0.5, 1.0)),
            false,
            Vec3::new(0.3, -0.2, 2.0),
            -Vec3::Z,
            Vec3::new(0.83205, -0.5547, 0.0),
        ),
        // Sphere: increasing longitude about the object z axis...
        (
            ShapeKind::Sphere {
                center: Vec3::ZERO,
                radius: 1.0,
            },
            Mat4::IDENTITY,
            false,
            Vec3::new(0.3, 0.2, 3.0),
            -Vec3::Z,
            Vec3::new(-0.5547, 0.83205, 0.0),
        ),
        (
            ShapeKind::Sphere {
                center: Vec3::ZERO,
                radius: 1.0,
            },
            Mat4::from_rotation_x(PI / 2.0),
            false,
            Vec3::new(3.0, 0.2, 0.3),
            -Vec3::X,
            Vec3::new(-0.306186, 0.0, 0.951972),
        ),
        (
            ShapeKind::Sphere {
                center: Vec3::ZERO,
                radius: 2.0,
            },
            Mat4::IDENTITY,
            true,
            Vec3::new(0.3, 0.2, 3.0),
            -Vec3::Z,
            Vec3::new(-0.5547, 0.83205, 0.0),
        ),
        // ...and coordinate_system(n) at a pole.
        (
            ShapeKind::Sphere {
                center: Vec3::ZERO,
                radius: 1.0,
            },
            Mat4::IDENTITY,
            false,
            Vec3::new(0.0, 0.0, 3.0),
            -Vec3::Z,
            Vec3::X,
        ),
        // Cube: the u axis of each face of Mitsuba's cube mesh.
        (
            ShapeKind::Cube,
            Mat4::IDENTITY,
            false,
            Vec3::new(0.3, 0.2, 3.0),
            -Vec3::Z,
            Vec3::Y,
        ),
        (
            ShapeKind::Cube,
            Mat4::IDENTITY,
            false,
            Vec3::new(0.3, 0.2, -3.0),
            Vec3::Z,
            -Vec3::Y,
        ),
        (
            ShapeKind::Cube,
            Mat4::IDENTITY,
            false,
            Vec3::new(3.0, 0.2, 0.3),
            -Vec3::X,
            Vec3::Y,
        ),
        (
            ShapeKind::Cube,
            Mat4::IDENTITY,
            false,
            Vec3::new(-3.0, 0.2, 0.3),
            Vec3::X,
            Vec3::Y,
        ),
        (
            ShapeKind::Cube,
            Mat4::IDENTITY,
            false,
            Vec3::new(0.2, 3.0, 0.3),
            -Vec3::Y,
            -Vec3::X,
        ),
        (
            ShapeKind::Cube,
            Mat4::IDENTITY,
            false,
            Vec3::new(0.2, -3.0, 0.3),
            Vec3::Y,
            Vec3::Z,
        ),
        (
            ShapeKind::Cube,
            Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0)),
            false,
            Vec3::new(0.3, 0.2, 3.0),
            -Vec3::Z,
            Vec3::Y,
        ),
    ];
    for (kind, m, flip, o, d, s) in cases {
        let g = build(vec![shape(kind.clone(), m, flip)]);
        let h = hit(&g, o, d);
        let got = tangent(&h);
        assert!(
            (got - s).length() < 1e-5,
            "{kind:?} {m:?} flip={flip}: {got} != {s}"
        );
    }
}
