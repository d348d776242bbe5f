//! Scene geometry: every shape of a [`SceneDesc`] in world space, one CWBVH over all of them,
//! ray queries, areas and uniform-by-area sampling.
//!
//! | shape       | representation                                                          |
//! |-------------|-------------------------------------------------------------------------|
//! | `rectangle` | 2 triangles ([`TriMesh::rectangle`]), normal +z before `to_world`        |
//! | `cube`      | 12 triangles ([`TriMesh::cube`]), outward normals                       |
//! | `sphere`    | analytic (centre, radius after `to_world`); `prim` is 0                 |
//! | `disk`      | analytic ellipse (the unit disk under `to_world`): exact area; `prim` 0 |
//! | `obj`/`ply` | triangle meshes, positions by `to_world`, normals by its inverse transpose |
//!
//! Orientation (Mitsuba 3's conventions, `Mesh::compute_surface_interaction` and the shapes'
//! own): [`Hit::ng`] points to the side the shape's surface faces (outwards for spheres and
//! cubes, +z of the object frame for rectangles and disks, the counter-clockwise winding side
//! for meshes), negated by `flip_normals`. [`Hit::ns`] is the shading normal: for meshes the
//! interpolated vertex normals, negated by `flip_normals` and **not** made to agree with
//! `ng` (a mesh whose vertex normals oppose its winding is shaded, and emits, on the side of
//! its vertex normals); elsewhere `ng`. OBJ and PLY meshes without normals get smooth
//! angle-weighted vertex normals computed from the world-space triangles, as Mitsuba's
//! loaders do, unless `face_normals` is set. [`ShapeSample::n`] is the shading normal at the
//! sampled point. Neither normal is flipped towards the ray. For rectangles, disks and the
//! cube a mirroring `to_world` (negative determinant) does not turn the normal inwards
//! (Mitsuba transforms their normals with the inverse transpose); a sphere's it does, as
//! Mitsuba's sphere flips its normals when `to_world` mirrors.
//!
//! Tangent: [`Hit::dpdu`] is ∂p/∂u of the shape's parameterisation, which orients the
//! shading frame of anisotropic BSDFs ([`crate::trace::bsdf::Frame::from_normal_tangent`]):
//! for meshes from the triangle's texture coordinates (the barycentric parameterisation
//! (u, v) = (b1, b2), i.e. `p1 - p0`, without them; for degenerate uvs the first axis of
//! Mitsuba's `coordinate_system` of the unflipped face normal); for rectangles the object +x
//! axis, for the cube the per-face u axis of Mitsuba's cube mesh, for spheres the direction
//! of increasing longitude φ about the object z axis, for disks the radial direction.
//!
//! Ray epsilon: none. Start secondary rays at [`offset_origin`] and use `tmin = 0`; for a
//! shadow ray to a sampled point use `tmax` a little short of the distance (e.g.
//! `dist * (1 - 1e-4)`). Surfaces however close to the origin are found (obvhs's box test
//! ignores the first 1e-4 of a ray, so traversal starts 2e-4 behind the origin).
//!
//! Triangles use the watertight test of Woop et al. (2013): rays through shared edges and
//! vertices never slip between triangles. Spheres and disks are intersected analytically.
//!
//! Errors: meshes that cannot be read or are invalid (see [`crate::trace::mesh`]) are
//! [`SceneError`]s at the shape's element. A sphere whose `to_world` scales non-uniformly is
//! Mitsuba's: the sphere of radius |to_world · x̂| about to_world · 0 (the loader warns).
//!
//! Sampling: [`Geometry::sample_shape`] is uniform by area over the whole shape; its pdf is
//! per unit area (1 / area), not per solid angle.

use std::cell::RefCell;
use std::time::Duration;

use glam::UVec2;
use glam::{Mat3, Mat4, Vec2, Vec3, Vec3A};
use obvhs::BvhBuildParams;
use obvhs::aabb::Aabb;
use obvhs::cwbvh::builder::build_cwbvh;
use obvhs::cwbvh::{CwBvh, Traversal};
use obvhs::ray::Ray;

use crate::trace::mesh::{TriMesh, load_obj, load_ply};
use crate::trace::scene::{SceneDesc, SceneError, ShapeDesc, ShapeKind};

/// A ray–surface intersection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f32,
    /// World-space point (re-projected onto the surface).
    pub p: Vec3,
    /// Unit geometric normal on the side the shape's normals face (after `flip_normals`);
    /// not flipped towards the ray.
    pub ng: Vec3,
    /// Unit shading normal: interpolated vertex normals when present (negated by
    /// `flip_normals`, possibly opposite to `ng`, as Mitsuba), else `ng`.
    pub ns: Vec3,
    /// ∂p/∂u of the shape's parameterisation (see the module doc); only its direction is
    /// meaningful. Zero where it is undefined (a sphere's poles).
    pub dpdu: Vec3,
    pub uv: Vec2,
    /// Index into [`SceneDesc::shapes`].
    pub shape: u32,
    /// Triangle index within the shape; 0 for spheres and disks.
    pub prim: u32,
}

/// A point sampled uniformly by area on a shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeSample {
    pub p: Vec3,
    /// Unit shading normal at the point, oriented as [`Hit::ns`] (Mitsuba's
    /// `Mesh::sample_position`): the side an area emitter on the shape emits to.
    pub n: Vec3,
    /// Density per unit area: 1 / area (0 for a shape of zero area).
    pub pdf_area: f32,
}

/// A BVH primitive.
#[derive(Debug, Clone, Copy)]
enum Prim {
    /// Global triangle index.
    Tri(u32),
    /// Shape index of an analytic shape.
    Analytic(u32),
}

#[derive(Debug, Clone)]
enum ShapeGeom {
    Mesh {
        first_tri: u32,
        /// Cumulative triangle areas (f64 so that long meshes sample evenly).
        cdf: Vec<f64>,
    },
    Sphere {
        center: Vec3,
        radius: f32,
        /// World → object-space directions for uv (to_world's rotation, transposed; the
        /// inverse of its linear part times the radius if it scales non-uniformly).
        to_local: Mat3,
        /// Object → world directions for ∂p/∂u (to_world's linear part over the radius).
        to_world_dir: Mat3,
        sign: f32,
    },
    Disk {
        center: Vec3,
        /// Images of the object x and y axes.
        ax: Vec3,
        ay: Vec3,
        /// Unit normal, oriented.
        n: Vec3,
    },
}

#[derive(Debug, Clone)]
struct ShapeInfo {
    geom: ShapeGeom,
    area: f32,
}

/// All shapes of a scene in world space with one CWBVH over them. `Send + Sync`.
#[derive(Debug, Clone)]
pub struct Geometry {
    shapes: Vec<ShapeInfo>,
    tri_pos: Vec<[Vec3; 3]>,
    /// Oriented unit face normal per triangle (zero for degenerate ones).
    tri_ng: Vec<Vec3>,
    /// World-space oriented vertex normals, when the mesh has them.
    tri_ns: Vec<Option<[Vec3; 3]>>,
    /// ∂p/∂u per triangle ([`Hit::dpdu`]).
    tri_dpdu: Vec<Vec3>,
    tri_uv: Vec<[Vec2; 3]>,
    tri_shape: Vec<u32>,
    /// Triangle index within its shape.
    tri_local: Vec<u32>,
    /// Primitives in BVH order (`prims[i]` is the BVH's primitive `i`).
    prims: Vec<Prim>,
    /// `None` for an empty scene.
    bvh: Option<CwBvh>,
    bounds: (Vec3, Vec3),
}

/// Inverse transpose of `m` up to a positive factor, defined even when `m` is singular.
fn normal_matrix(m: Mat3) -> Mat3 {
    let cof = Mat3::from_cols(
        m.y_axis.cross(m.z_axis),
        m.z_axis.cross(m.x_axis),
        m.x_axis.cross(m.y_axis),
    );
    if m.determinant() < 0.0 { -cof } else { cof }
}

/// The largest world-space coordinate a shape may reach. Beyond about 1e19 a bounding box's
/// surface area overflows f32 and the BVH build fails; long before that, f32 positions are
/// too coarse to trace (at 1e16 their spacing is ~1e9).
pub const MAX_COORDINATE: f32 = 1e16;

/// Checks that `boxes` (one shape's primitives' bounds) are finite and within
/// [`MAX_COORDINATE`].
fn check_extent(shape: &ShapeDesc, boxes: &[Aabb]) -> Result<(), SceneError> {
    let mut reach = 0.0f32;
    for b in boxes {
        let (lo, hi) = (Vec3::from(b.min), Vec3::from(b.max));
        if !lo.is_finite() || !hi.is_finite() {
            return Err(shape_err(
                shape,
                "the shape's world-space position is not finite in f32 (a coordinate, size \
                 or transform that is infinite or NaN, or beyond ±3.4e38 once transformed)"
                    .into(),
            ));
        }
        reach = reach
            .max(lo.abs().max_element())
            .max(hi.abs().max_element());
    }
    if reach > MAX_COORDINATE {
        return Err(shape_err(
            shape,
            format!(
                "the shape reaches {reach:e} in world space, beyond ±{MAX_COORDINATE:e}, the \
                 largest coordinate pathlog traces (scale the scene down)"
            ),
        ));
    }
    Ok(())
}

fn shape_err(shape: &ShapeDesc, message: String) -> SceneError {
    SceneError {
        file: shape.at.file.clone(),
        line: shape.at.line,
        column: shape.at.column,
        message,
    }
}

impl Geometry {
    /// Loads every shape's mesh and builds the BVH. Deterministic: the same scene gives the
    /// same BVH and the same hits.
    pub fn build(desc: &SceneDesc) -> Result<Geometry, SceneError> {
        let mut g = Geometry {
            shapes: Vec::with_capacity(desc.shapes.len()),
            tri_pos: Vec::new(),
            tri_ng: Vec::new(),
            tri_ns: Vec::new(),
            tri_dpdu: Vec::new(),
            tri_uv: Vec::new(),
            tri_shape: Vec::new(),
            tri_local: Vec::new(),
            prims: Vec::new(),
            bvh: None,
            bounds: (Vec3::ZERO, Vec3::ZERO),
        };
        let mut aabbs: Vec<Aabb> = Vec::new();
        for (index, shape) in desc.shapes.iter().enumerate() {
            let sign = if shape.flip_normals { -1.0 } else { 1.0 };
            let m = shape.to_world;
            if !m.is_finite() {
                return Err(shape_err(shape, "to_world is not finite".into()));
            }
            let m3 = Mat3::from_mat4(m);
            let mut smooth = false;
            let mesh = match &shape.kind {
                ShapeKind::Sphere { center, radius } => {
                    let full = m
                        * Mat4::from_translation(*center)
                        * Mat4::from_scale(Vec3::splat(*radius));
                    let f3 = Mat3::from_mat4(full);
                    let (lx, ly, lz) = (f3.x_axis.length(), f3.y_axis.length(), f3.z_axis.length());
                    // Mitsuba's sphere: radius |to_world · x̂|, centre to_world · 0, whatever
                    // the other axes (a non-uniform scale, which the loader warns about, gives
                    // this sphere, not an ellipsoid).
                    let r = lx;
                    let tol = 1e-3 * lx.max(ly).max(lz);
                    let uniform = (lx - ly).abs() <= tol && (lx - lz).abs() <= tol;
                    let c = full.transform_point3(Vec3::ZERO);
                    // A mirroring `to_world` (negative determinant) turns the sphere inside
                    // out, as Mitsuba's: its normals, and so its lit and emitting side, point
                    // inwards (`flip_normals` turns them back out).
                    let sign = if f3.determinant() < 0.0 { -sign } else { sign };
                    let (to_local, to_world_dir) = if r > 0.0 && uniform {
                        let rot = f3 * (1.0 / r);
                        (rot.transpose(), rot)
                    } else if r > 0.0 && f3.determinant() != 0.0 {
                        // Object-space directions through the full inverse, as Mitsuba's
                        // `to_object` (only uv and the tangent depend on it).
                        (f3.inverse() * r, f3 * (1.0 / r))
                    } else {
                        (Mat3::IDENTITY, Mat3::IDENTITY)
                    };
                    let area = 4.0 * std::f32::consts::PI * r * r;
                    g.shapes.push(ShapeInfo {
                        geom: ShapeGeom::Sphere {
                            center: c,
                            radius: r,
                            to_local,
                            to_world_dir,
                            sign,
                        },
                        area,
                    });
                    let b = Aabb::new((c - Vec3::splat(r)).into(), (c + Vec3::splat(r)).into());
                    check_extent(shape, &[b])?;
                    aabbs.push(b);
                    g.prims.push(Prim::Analytic(index as u32));
                    continue;
                }
                ShapeKind::Disk => {
                    let center = m.transform_point3(Vec3::ZERO);
                    let ax = m3.x_axis;
                    let ay = m3.y_axis;
                    let n = (normal_matrix(m3) * Vec3::Z).normalize_or_zero() * sign;
                    let area = std::f32::consts::PI * ax.cross(ay).length();
                    g.shapes.push(ShapeInfo {
                        geom: ShapeGeom::Disk { center, ax, ay, n },
                        area,
                    });
                    // The ellipse's extent along each axis is |(ax_i, ay_i)|.
                    let half = Vec3::new(
                        Vec2::new(ax.x, ay.x).length(),
                        Vec2::new(ax.y, ay.y).length(),
                        Vec2::new(ax.z, ay.z).length(),
                    );
                    let b = Aabb::new((center - half).into(), (center + half).into());
                    check_extent(shape, &[b])?;
                    aabbs.push(b);
                    g.prims.push(Prim::Analytic(index as u32));
                    continue;
                }
                ShapeKind::Rectangle | ShapeKind::Cube => {
                    let mut mesh = if shape.kind == ShapeKind::Rectangle {
                        TriMesh::rectangle()
                    } else {
                        TriMesh::cube()
                    };
                    if m3.determinant() < 0.0 {
                        mesh.reverse_winding();
                    }
                    mesh
                }
                ShapeKind::Obj { path } | ShapeKind::Ply { path } => {
                    let mut mesh = if matches!(shape.kind, ShapeKind::Obj { .. }) {
                        load_obj(path, &shape.at)?
                    } else {
                        load_ply(path, &shape.at)?
                    };
                    if shape.face_normals {
                        mesh.normals = None;
                    } else if mesh.normals.is_none() {
                        // As Mitsuba's loaders: smooth normals, from the world-space mesh.
                        smooth = true;
                    }
                    mesh
                }
            };
            let start = aabbs.len();
            g.add_mesh(index as u32, &mesh, m, sign, smooth, &mut aabbs);
            check_extent(shape, &aabbs[start..])?;
        }

        if !aabbs.is_empty() {
            let mut lo = Vec3A::splat(f32::INFINITY);
            let mut hi = Vec3A::splat(f32::NEG_INFINITY);
            for b in &aabbs {
                lo = lo.min(b.min);
                hi = hi.max(b.max);
            }
            g.bounds = (lo.into(), hi.into());
            let mut params = BvhBuildParams::medium_build();
            if aabbs.len() <= SMALL_SCENE_PRIMS {
                // Reinsertion over every node: 5 % less render time on the Cornell box
                // (the fixtures' logs and images are unchanged), for a build of a few ms here.
                params.reinsertion_batch_ratio = 1.0;
            }
            let bvh = build_cwbvh(&aabbs, params, &mut Duration::default());
            g.prims = bvh
                .primitive_indices
                .iter()
                .map(|&i| g.prims[i as usize])
                .collect();
            g.bvh = Some(bvh);
        }
        Ok(g)
    }

    /// Adds `mesh` under `m`; `smooth`: give it angle-weighted vertex normals computed from
    /// its world-space triangles (it must have none).
    fn add_mesh(
        &mut self,
        shape: u32,
        mesh: &TriMesh,
        m: Mat4,
        sign: f32,
        smooth: bool,
        aabbs: &mut Vec<Aabb>,
    ) {
        let nm = normal_matrix(Mat3::from_mat4(m));
        let first_tri = self.tri_pos.len() as u32;
        let mut cdf = Vec::with_capacity(mesh.indices.len());
        let mut total = 0.0f64;
        let positions: Vec<Vec3> = mesh
            .positions
            .iter()
            .map(|&p| m.transform_point3(p))
            .collect();
        let normals: Option<Vec<Vec3>> = if smooth {
            Some(
                angle_weighted_normals(&positions, &mesh.indices)
                    .into_iter()
                    .map(|n| n * sign)
                    .collect(),
            )
        } else {
            mesh.normals.as_ref().map(|ns| {
                ns.iter()
                    .map(|&n| (nm * n).normalize_or_zero() * sign)
                    .collect()
            })
        };
        for (local, tri) in mesh.indices.iter().enumerate() {
            let [a, b, c] = tri.map(|i| positions[i as usize]);
            let cross = (b - a).cross(c - a);
            let area = 0.5 * cross.length();
            if area.is_finite() && area > 0.0 {
                total += area as f64;
            }
            cdf.push(total);
            self.tri_pos.push([a, b, c]);
            self.tri_ng.push(cross.normalize_or_zero() * sign);
            self.tri_ns
                .push(normals.as_ref().map(|ns| tri.map(|i| ns[i as usize])));
            let uv = match &mesh.uvs {
                Some(uvs) => tri.map(|i| uvs[i as usize]),
                None => [Vec2::ZERO, Vec2::X, Vec2::Y],
            };
            self.tri_dpdu.push(triangle_dpdu([a, b, c], uv, cross));
            self.tri_uv.push(uv);
            self.tri_shape.push(shape);
            self.tri_local.push(local as u32);
            let global = self.tri_pos.len() as u32 - 1;
            self.prims.push(Prim::Tri(global));
            // A NaN vertex would vanish in `min`/`max` (which ignore NaN): it poisons the box
            // instead, for `check_extent`.
            let finite = a.is_finite() && b.is_finite() && c.is_finite();
            let nan = if finite { 0.0 } else { f32::NAN };
            aabbs.push(Aabb::new(
                (a.min(b).min(c) + nan).into(),
                (a.max(b).max(c) + nan).into(),
            ));
        }
        self.shapes.push(ShapeInfo {
            geom: ShapeGeom::Mesh { first_tri, cdf },
            area: total as f32,
        });
    }

    /// Distance to `prim` along the ray, `INFINITY` when outside (tmin, tmax); `bary` gets the
    /// triangle's barycentrics.
    #[inline(always)]
    fn intersect_prim(
        &self,
        prim: Prim,
        ray: &ShearedRay,
        tmin: f32,
        tmax: f32,
        bary: &mut Vec2,
    ) -> f32 {
        let (o, d) = (ray.o, ray.d);
        let t = match prim {
            Prim::Tri(i) => match ray.triangle(self.tri_pos[i as usize]) {
                Some((t, b)) => {
                    *bary = b;
                    t
                }
                None => return f32::INFINITY,
            },
            Prim::Analytic(s) => match &self.shapes[s as usize].geom {
                ShapeGeom::Sphere { center, radius, .. } => {
                    sphere_t(*center, *radius, o, d, tmin, tmax)
                }
                ShapeGeom::Disk { center, ax, ay, .. } => disk_t(*center, *ax, *ay, o, d),
                ShapeGeom::Mesh { .. } => f32::INFINITY,
            },
        };
        if t > tmin && t < tmax {
            t
        } else {
            f32::INFINITY
        }
    }

    /// The ray obvhs traverses: backed off by `BVH_BACKOFF` (its t values are ours plus
    /// the backoff), as obvhs's box test skips boxes that end closer than 1e-4 to the origin
    /// and a ray leaving a floor next to a wall would slip through the wall.
    fn bvh_ray(o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> Option<Ray> {
        // Invalid rays (NaN, empty interval) hit nothing rather than trip obvhs's asserts.
        if !(o.is_finite() && d.is_finite() && tmax > tmin && !tmin.is_nan()) {
            return None;
        }
        // obvhs picks slab ends by `d < 0` but inverts -0.0 to -1/ε: turn -0.0 into +0.0
        // (x + 0.0 does exactly that) so that both agree.
        let d = d + Vec3::ZERO;
        let o = o - d * BVH_BACKOFF;
        Some(Ray::new(
            o.into(),
            d.into(),
            tmin + BVH_BACKOFF,
            tmax + BVH_BACKOFF,
        ))
    }

    /// The closest hit with `tmin < t < tmax`; `d` must be unit length.
    pub fn intersect(&self, o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> Option<Hit> {
        let bvh = self.bvh.as_ref()?;
        let ray = Self::bvh_ray(o, d, tmin, tmax)?;
        let sheared = ShearedRay::new(o, d);
        // (BVH primitive, barycentrics, t)
        let mut best = (u32::MAX, Vec2::ZERO, f32::INFINITY);
        let mut bary = Vec2::ZERO;
        // obvhs's closest-hit loop (`CwBvh::ray_traverse`) on this thread's reused state.
        TRAVERSAL.with_borrow_mut(|state| {
            state.reinit(ray.direction);
            let mut r = ray;
            let mut node;
            obvhs::traverse!(bvh, node, *state, node.intersect_ray(&r, state.oct_inv4), {
                let id = state.primitive_id as usize;
                let limit = (r.tmax - BVH_BACKOFF).min(tmax);
                let t = self.intersect_prim(self.prims[id], &sheared, tmin, limit, &mut bary);
                let shifted = t + BVH_BACKOFF;
                if shifted < r.tmax {
                    best = (id as u32, bary, t);
                    r.tmax = shifted;
                }
            });
        });
        if best.0 == u32::MAX {
            return None;
        }
        Some(self.make_hit(self.prims[best.0 as usize], best.2, best.1, o, d))
    }

    fn make_hit(&self, prim: Prim, t: f32, bary: Vec2, o: Vec3, d: Vec3) -> Hit {
        match prim {
            Prim::Tri(i) => {
                let i = i as usize;
                let [v0, v1, v2] = self.tri_pos[i];
                let w = 1.0 - bary.x - bary.y;
                // From barycentrics rather than o + t·d: much closer to the surface.
                let p = v0 * w + v1 * bary.x + v2 * bary.y;
                let mut ng = self.tri_ng[i];
                if ng == Vec3::ZERO {
                    ng = -d;
                }
                // Not turned towards `ng`: Mitsuba shades with the vertex normals as they are.
                let ns = match self.tri_ns[i] {
                    Some([n0, n1, n2]) => (n0 * w + n1 * bary.x + n2 * bary.y).normalize_or(ng),
                    None => ng,
                };
                let [a, b, c] = self.tri_uv[i];
                Hit {
                    t,
                    p,
                    ng,
                    ns,
                    dpdu: self.tri_dpdu[i],
                    uv: a * w + b * bary.x + c * bary.y,
                    shape: self.tri_shape[i],
                    prim: self.tri_local[i],
                }
            }
            Prim::Analytic(s) => {
                let (p, ng, uv, dpdu) = match &self.shapes[s as usize].geom {
                    ShapeGeom::Sphere {
                        center,
                        radius,
                        to_local,
                        to_world_dir,
                        sign,
                    } => {
                        let dir = (o + d * t - *center).normalize_or(-d);
                        let l = *to_local * dir;
                        let phi = l.y.atan2(l.x);
                        let phi = if phi < 0.0 {
                            phi + std::f32::consts::TAU
                        } else {
                            phi
                        };
                        let uv = Vec2::new(
                            phi / std::f32::consts::TAU,
                            l.z.clamp(-1.0, 1.0).acos() / std::f32::consts::PI,
                        );
                        // ∂p/∂φ ∝ (-y, x, 0) in the object frame (Mitsuba's sphere).
                        let dpdu = *to_world_dir * Vec3::new(-l.y, l.x, 0.0);
                        (*center + dir * *radius, dir * *sign, uv, dpdu)
                    }
                    ShapeGeom::Disk { center, ax, ay, n } => {
                        let (x, y) = disk_local(*center, *ax, *ay, o + d * t);
                        let p = *center + *ax * x + *ay * y;
                        let phi = y.atan2(x);
                        let phi = if phi < 0.0 {
                            phi + std::f32::consts::TAU
                        } else {
                            phi
                        };
                        let uv = Vec2::new((x * x + y * y).sqrt(), phi / std::f32::consts::TAU);
                        // ∂p/∂r: the radial direction (Mitsuba's disk; φ = 0 at the centre).
                        let dpdu = if x == 0.0 && y == 0.0 {
                            *ax
                        } else {
                            *ax * x + *ay * y
                        };
                        (p, *n, uv, dpdu)
                    }
                    ShapeGeom::Mesh { .. } => (o + d * t, -d, Vec2::ZERO, Vec3::ZERO),
                };
                Hit {
                    t,
                    p,
                    ng,
                    ns: ng,
                    dpdu,
                    uv,
                    shape: s,
                    prim: 0,
                }
            }
        }
    }

    /// Whether anything lies in (tmin, tmax) along the ray (early-exit traversal).
    pub fn occluded(&self, o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> bool {
        let (Some(bvh), Some(ray)) = (self.bvh.as_ref(), Self::bvh_ray(o, d, tmin, tmax)) else {
            return false;
        };
        let sheared = ShearedRay::new(o, d);
        let mut bary = Vec2::ZERO;
        // obvhs's early-exit loop (`CwBvh::ray_traverse_miss`) on this thread's reused state.
        TRAVERSAL.with_borrow_mut(|state| {
            state.reinit(ray.direction);
            let mut node;
            let mut hit = false;
            'search: {
                obvhs::traverse!(
                    bvh,
                    node,
                    *state,
                    node.intersect_ray(&ray, state.oct_inv4),
                    {
                        let id = state.primitive_id as usize;
                        // Any hit in (tmin, tmax) counts, whatever rounding did to ray.tmax.
                        let t =
                            self.intersect_prim(self.prims[id], &sheared, tmin, tmax, &mut bary);
                        if t.is_finite() {
                            hit = true;
                            break 'search;
                        }
                    }
                );
            }
            hit
        })
    }

    pub fn shape_count(&self) -> usize {
        self.shapes.len()
    }

    /// World-space area of shape `shape` (degenerate triangles count 0).
    ///
    /// # Panics
    /// If `shape >= shape_count()`.
    pub fn shape_area(&self, shape: usize) -> f32 {
        self.shapes[shape].area
    }

    /// A point uniform by area over shape `shape`: `u.x` picks the triangle (by area),
    /// `u.y, u.z` the point in it. `u` in [0, 1)³.
    ///
    /// # Panics
    /// If `shape >= shape_count()`.
    pub fn sample_shape(&self, shape: usize, u: Vec3) -> ShapeSample {
        let info = &self.shapes[shape];
        let pdf_area = if info.area > 0.0 {
            1.0 / info.area
        } else {
            0.0
        };
        let (p, n) = match &info.geom {
            ShapeGeom::Mesh { first_tri, cdf } => {
                let total = cdf.last().copied().unwrap_or(0.0);
                let target = u.x as f64 * total;
                // First triangle whose cumulative area exceeds the target: never a
                // zero-area one while total > 0.
                let k = cdf
                    .partition_point(|&c| c <= target)
                    .min(cdf.len().saturating_sub(1));
                let i = *first_tri as usize + k;
                let [a, b, c] = self.tri_pos[i];
                let su = u.y.sqrt();
                let b0 = 1.0 - su;
                let b1 = u.z * su;
                let b2 = 1.0 - b0 - b1;
                let ng = self.tri_ng[i];
                // The shading normal, as Mitsuba's `Mesh::sample_position`.
                let n = match self.tri_ns[i] {
                    Some([n0, n1, n2]) => (n0 * b0 + n1 * b1 + n2 * b2).normalize_or(ng),
                    None => ng,
                };
                (a * b0 + b * b1 + c * b2, n)
            }
            ShapeGeom::Sphere {
                center,
                radius,
                sign,
                ..
            } => {
                let z = 1.0 - 2.0 * u.y;
                let r = (1.0 - z * z).max(0.0).sqrt();
                let phi = std::f32::consts::TAU * u.z;
                let dir = Vec3::new(r * phi.cos(), r * phi.sin(), z);
                (*center + dir * *radius, dir * *sign)
            }
            ShapeGeom::Disk { center, ax, ay, n } => {
                let r = u.y.sqrt();
                let phi = std::f32::consts::TAU * u.z;
                (*center + *ax * (r * phi.cos()) + *ay * (r * phi.sin()), *n)
            }
        };
        ShapeSample { p, n, pdf_area }
    }

    /// World AABB of the scene (both corners zero for an empty scene).
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.bounds
    }

    /// Triangles in the BVH (degenerate ones included; analytic shapes not).
    pub fn triangle_count(&self) -> usize {
        self.tri_pos.len()
    }
}

thread_local! {
    /// The traversal state of this thread's ray queries, reused: a fresh one zeroes its
    /// whole stack for every ray.
    static TRAVERSAL: RefCell<Traversal> = RefCell::new(Traversal::default());
}

/// Scenes with at most this many primitives get a BVH built with full reinsertion
/// (obvhs's `reinsertion_batch_ratio` 1): it costs 0.2 s more at 100,000 triangles, so
/// larger scenes keep the medium build.
const SMALL_SCENE_PRIMS: usize = 1 << 16;

/// How far behind its origin a ray starts for obvhs's box tests (> obvhs's 1e-4 box epsilon).
const BVH_BACKOFF: f32 = 2e-4;

/// A ray prepared for the watertight ray–triangle test of Woop, Benthin and Wald
/// ("Watertight Ray/Triangle Intersection", JCGT 2013): vertices are translated to the
/// origin and sheared so that the ray is the +z axis; the edge functions are then exact in
/// sign (recomputed in f64 when zero), so rays through shared edges never slip between two
/// triangles.
struct ShearedRay {
    o: Vec3,
    d: Vec3,
    /// The dominant axis of `d`, and whether the other two are swapped (to keep the winding).
    kz: usize,
    swap: bool,
    shear: Vec3,
}

impl ShearedRay {
    fn new(o: Vec3, d: Vec3) -> ShearedRay {
        let a = d.abs();
        let kz = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        // Keep the winding of the sheared triangle.
        let swap = d[kz] < 0.0;
        if swap {
            std::mem::swap(&mut kx, &mut ky);
        }
        let shear = Vec3::new(d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]);
        ShearedRay {
            o,
            d,
            kz,
            swap,
            shear,
        }
    }

    /// `(t, (b1, b2))` of the hit, barycentrics weighting `v1` and `v2`.
    #[inline(always)]
    fn triangle(&self, v: [Vec3; 3]) -> Option<(f32, Vec2)> {
        // The axis permutation as constants: no run-time component indexing per vertex.
        match (self.kz, self.swap) {
            (0, false) => self.triangle_in::<1, 2, 0>(v),
            (0, true) => self.triangle_in::<2, 1, 0>(v),
            (1, false) => self.triangle_in::<2, 0, 1>(v),
            (1, true) => self.triangle_in::<0, 2, 1>(v),
            (_, false) => self.triangle_in::<0, 1, 2>(v),
            (_, true) => self.triangle_in::<1, 0, 2>(v),
        }
    }

    /// [`ShearedRay::triangle`] with the permutation (kx, ky, kz) = (`KX`, `KY`, `KZ`).
    #[inline(always)]
    fn triangle_in<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        [v0, v1, v2]: [Vec3; 3],
    ) -> Option<(f32, Vec2)> {
        let a = (v0 - self.o).to_array();
        let b = (v1 - self.o).to_array();
        let c = (v2 - self.o).to_array();
        let (kx, ky, kz, s) = (KX, KY, KZ, self.shear);
        let ax = a[kx] - s.x * a[kz];
        let ay = a[ky] - s.y * a[kz];
        let bx = b[kx] - s.x * b[kz];
        let by = b[ky] - s.y * b[kz];
        let cx = c[kx] - s.x * c[kz];
        let cy = c[ky] - s.y * c[kz];
        let mut u = cx * by - cy * bx;
        let mut v = ax * cy - ay * cx;
        let mut w = bx * ay - by * ax;
        if u == 0.0 || v == 0.0 || w == 0.0 {
            let (ax, ay, bx, by, cx, cy) = (
                ax as f64, ay as f64, bx as f64, by as f64, cx as f64, cy as f64,
            );
            u = (cx * by - cy * bx) as f32;
            v = (ax * cy - ay * cx) as f32;
            w = (bx * ay - by * ax) as f32;
        }
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let t = (u * a[kz] + v * b[kz] + w * c[kz]) * s.z;
        let inv = 1.0 / det;
        Some((t * inv, Vec2::new(v * inv, w * inv)))
    }
}

/// Nearest root of |o + t·d − c| = r in (tmin, tmax), else INFINITY. `d` unit length.
#[inline]
fn sphere_t(c: Vec3, r: f32, o: Vec3, d: Vec3, tmin: f32, tmax: f32) -> f32 {
    // Numerically robust form (Haines et al., "Precision Improvements for Ray/Sphere
    // Intersection", Ray Tracing Gems 2019): the discriminant from the perpendicular distance.
    let f = o - c;
    let b = -f.dot(d);
    let perp = f + d * b;
    let disc = r * r - perp.length_squared();
    if disc.is_nan() || disc < 0.0 {
        return f32::INFINITY;
    }
    let q = b + disc.sqrt().copysign(b);
    let cc = f.length_squared() - r * r;
    let (mut t0, mut t1) = (cc / q, q);
    if t0 > t1 {
        std::mem::swap(&mut t0, &mut t1);
    }
    if t0 > tmin && t0 < tmax {
        t0
    } else if t1 > tmin && t1 < tmax {
        t1
    } else {
        f32::INFINITY
    }
}

/// Coordinates (x, y) of the point `p` (assumed in the disk's plane) in the disk's frame.
#[inline]
fn disk_local(c: Vec3, ax: Vec3, ay: Vec3, p: Vec3) -> (f32, f32) {
    let n = ax.cross(ay);
    let nn = n.length_squared();
    let q = p - c;
    (q.cross(ay).dot(n) / nn, ax.cross(q).dot(n) / nn)
}

/// Ray parameter of the disk hit, INFINITY on a miss.
#[inline]
fn disk_t(c: Vec3, ax: Vec3, ay: Vec3, o: Vec3, d: Vec3) -> f32 {
    let n = ax.cross(ay);
    let denom = d.dot(n);
    if denom == 0.0 {
        return f32::INFINITY;
    }
    let t = (c - o).dot(n) / denom;
    let (x, y) = disk_local(c, ax, ay, o + d * t);
    if x * x + y * y <= 1.0 {
        t
    } else {
        f32::INFINITY
    }
}

/// ∂p/∂u of the triangle `p` with texture coordinates `uv` (Mitsuba's mesh: solved from the
/// uv differences; for degenerate uvs the first axis of `coordinate_system` of the face
/// normal along `cross` = (p1 − p0) × (p2 − p0)).
fn triangle_dpdu(p: [Vec3; 3], uv: [Vec2; 3], cross: Vec3) -> Vec3 {
    let (dp0, dp1) = (p[1] - p[0], p[2] - p[0]);
    let (duv0, duv1) = (uv[1] - uv[0], uv[2] - uv[0]);
    let det = duv0.x * duv1.y - duv0.y * duv1.x;
    if det != 0.0 {
        (dp0 * duv1.y - dp1 * duv0.y) / det
    } else {
        let n = cross.normalize_or_zero();
        if n == Vec3::ZERO {
            Vec3::ZERO
        } else {
            crate::trace::bsdf::Frame::from_normal(n).s
        }
    }
}

/// Unit vertex normals of a mesh as Mitsuba's `Mesh::recompute_vertex_normals`: each
/// triangle's unit face normal weighted by the triangle's angle at the vertex (Thürmer and
/// Wüthrich 1998), summed and normalised; zero for a vertex of degenerate triangles only.
fn angle_weighted_normals(positions: &[Vec3], indices: &[[u32; 3]]) -> Vec<Vec3> {
    let mut acc = vec![Vec3::ZERO; positions.len()];
    for tri in indices {
        let v = tri.map(|i| positions[i as usize]);
        let n = (v[1] - v[0]).cross(v[2] - v[0]).normalize_or_zero();
        if n == Vec3::ZERO {
            continue;
        }
        for k in 0..3 {
            let e1 = (v[(k + 1) % 3] - v[k]).normalize_or_zero();
            let e2 = (v[(k + 2) % 3] - v[k]).normalize_or_zero();
            let angle = e1.dot(e2).clamp(-1.0, 1.0).acos();
            acc[tri[k] as usize] += n * angle;
        }
    }
    acc.into_iter().map(Vec3::normalize_or_zero).collect()
}

/// How far [`offset_origin`] pushes a point, per unit of `1 + max |p_i|`: 89 · 2⁻²⁴, the
/// `RayEpsilon` of Mitsuba 3.
pub const RAY_EPSILON: f32 = 89.0 / 16_777_216.0;

/// Origin for a ray leaving surface point `p` (unit geometric normal `ng`, either
/// orientation) in direction `d`: `p` pushed along the normal to `d`'s side by
/// `(1 + max |p_i|) · RAY_EPSILON`, as Mitsuba 3 spawns rays. The error of a computed hit
/// point grows with the magnitude of all its coordinates (a floor at y = 0 seen from 4000
/// units away is off in y by ulps of 4000), so the push does too — a push per coordinate
/// (256 ULPs of that coordinate) let such floors shadow themselves. Use it with `tmin = 0`.
pub fn offset_origin(p: Vec3, ng: Vec3, d: Vec3) -> Vec3 {
    let n = if ng.dot(d) < 0.0 { -ng } else { ng };
    p + n * ((1.0 + p.abs().max_element()) * RAY_EPSILON)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_moves_to_the_side_of_d() {
        for p in [Vec3::new(1e4, -3e3, 0.5), Vec3::new(0.001, 0.0, -0.002)] {
            let n = Vec3::new(0.3, -0.5, 0.8).normalize();
            let up = offset_origin(p, n, n);
            let down = offset_origin(p, n, -n);
            assert!((up - p).dot(n) > 0.0, "{p} {up}");
            assert!((down - p).dot(n) < 0.0, "{p} {down}");
        }
    }

    #[test]
    fn sphere_roots_from_outside_and_inside() {
        let t = sphere_t(
            Vec3::ZERO,
            1.0,
            Vec3::new(0.0, 0.0, -5.0),
            Vec3::Z,
            0.0,
            f32::INFINITY,
        );
        assert!((t - 4.0).abs() < 1e-6);
        let t = sphere_t(Vec3::ZERO, 1.0, Vec3::ZERO, Vec3::Z, 0.0, f32::INFINITY);
        assert!((t - 1.0).abs() < 1e-6);
        let t = sphere_t(
            Vec3::ZERO,
            1.0,
            Vec3::new(0.0, 2.0, -5.0),
            Vec3::Z,
            0.0,
            f32::INFINITY,
        );
        assert!(t.is_infinite());
    }

    #[test]
    fn normal_matrix_is_inverse_transpose_direction() {
        let m = Mat3::from_cols(
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, -3.0),
        );
        let expect = m.inverse().transpose() * Vec3::new(0.2, 0.5, 0.7);
        let got = normal_matrix(m) * Vec3::new(0.2, 0.5, 0.7);
        assert!(expect.normalize().dot(got.normalize()) > 0.99999);
    }
}
