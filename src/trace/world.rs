//! A scene ready to render: geometry, camera, BSDFs, lights and the label alphabet.

use std::f32::consts::PI;

use glam::{Mat3, Mat4, Vec3};

use crate::event::{Alphabet, Event, LightId, MaterialId, ObjectId};
use crate::trace::bsdf::{Bsdf, Diffuse, Lobe};
use crate::trace::geometry::{Geometry, Hit};
use crate::trace::scene::{EmitterKind, FovAxis, SceneDesc, SceneError};

/// Mitsuba's perspective camera (pinhole) with its film.
#[derive(Debug, Clone)]
pub struct Camera {
    to_world: Mat4,
    /// tan(x fov / 2).
    tan_x: f32,
    aspect: f32,
    near: f32,
    far: f32,
    pub width: u32,
    pub height: u32,
}

/// The x field of view (degrees) for a fov given along `axis` (Mitsuba's conversions).
fn fov_x(fov: f32, axis: FovAxis, aspect: f32) -> f32 {
    let from_y = || {
        2.0 * ((fov.to_radians() * 0.5).tan() * aspect)
            .atan()
            .to_degrees()
    };
    match axis {
        FovAxis::X => fov,
        FovAxis::Y => from_y(),
        FovAxis::Diagonal => {
            let diagonal = 2.0 * (fov.to_radians() * 0.5).tan();
            let width = diagonal / (1.0 + 1.0 / (aspect * aspect)).sqrt();
            2.0 * (width * 0.5).atan().to_degrees()
        }
        FovAxis::Smaller => {
            if aspect > 1.0 {
                from_y()
            } else {
                fov
            }
        }
        FovAxis::Larger => {
            if aspect < 1.0 {
                from_y()
            } else {
                fov
            }
        }
    }
}

impl Camera {
    pub fn new(desc: &SceneDesc, width: u32, height: u32) -> Camera {
        let s = &desc.sensor;
        let aspect = width as f32 / height as f32;
        let fx = fov_x(s.fov, s.fov_axis, aspect);
        Camera {
            to_world: s.to_world,
            tan_x: (fx.to_radians() * 0.5).tan(),
            aspect,
            near: s.near_clip,
            far: s.far_clip,
            width,
            height,
        }
    }

    /// The primary ray through film position (`fx`, `fy`) in pixels (x right, y down):
    /// origin, unit direction, and the clip range along it.
    pub fn ray(&self, fx: f32, fy: f32) -> (Vec3, Vec3, f32, f32) {
        let u = fx / self.width as f32;
        let v = fy / self.height as f32;
        // Mitsuba's camera space: looking along +z, +x is the image's left, +y its top.
        let local = Vec3::new(
            (1.0 - 2.0 * u) * self.tan_x,
            (1.0 - 2.0 * v) * self.tan_x / self.aspect,
            1.0,
        );
        let dl = local.normalize();
        let o = self.to_world.transform_point3(Vec3::ZERO);
        let d = self.to_world.transform_vector3(dl).normalize();
        (o, d, self.near / dl.z, self.far / dl.z)
    }
}

/// A light of the scene.
#[derive(Debug, Clone)]
pub enum Light {
    /// One-sided emission from the front of a shape.
    Area {
        shape: usize,
        radiance: Vec3,
    },
    Point {
        position: Vec3,
        intensity: Vec3,
    },
    /// Uniform radiance from every direction at infinity.
    Constant {
        radiance: Vec3,
    },
}

/// A light sample seen from a shading point.
#[derive(Debug, Clone, Copy)]
pub struct LightSample {
    /// Unit direction towards the light.
    pub wi: Vec3,
    /// Distance to the sampled point (infinite for the constant emitter).
    pub dist: f32,
    /// Incident radiance (intensity/d² for a point light), before dividing by `pdf`.
    pub radiance: Vec3,
    /// Solid-angle density including the light selection probability; for a point light the
    /// selection probability alone.
    pub pdf: f32,
    pub delta: bool,
}

/// The scene as the integrator sees it.
pub struct World {
    pub geometry: Geometry,
    pub camera: Camera,
    /// One per scene bsdf, plus Mitsuba's default (diffuse 0.5) last.
    pub bsdfs: Vec<Bsdf>,
    pub shape_bsdf: Vec<usize>,
    pub shape_object: Vec<ObjectId>,
    pub shape_material: Vec<Option<MaterialId>>,
    pub shape_light: Vec<Option<usize>>,
    pub lights: Vec<Light>,
    pub light_ids: Vec<LightId>,
    /// The constant emitter, if any (there is at most one that counts: Mitsuba sums them; so
    /// do we, into this one).
    pub env: Option<usize>,
    pub alphabet: Alphabet,
    pub max_depth: i32,
    pub rr_depth: i32,
    pub hide_emitters: bool,
}

/// The deepest path the tracer follows when `max_depth` is -1 (unbounded).
pub const HARD_MAX_DEPTH: i32 = 1024;

impl World {
    /// Builds the geometry (reading meshes) and everything else of `desc`, rendering at
    /// `width` × `height`.
    pub fn build(desc: &SceneDesc, width: u32, height: u32) -> Result<World, SceneError> {
        let geometry = Geometry::build(desc)?;
        let mut bsdfs = Vec::with_capacity(desc.bsdfs.len() + 1);
        for i in 0..desc.bsdfs.len() {
            let b = Bsdf::from_desc(i, &desc.bsdfs).map_err(|e| SceneError {
                file: e.at.file.clone(),
                line: e.at.line,
                column: e.at.column,
                message: e.to_string(),
            })?;
            bsdfs.push(b);
        }
        // Mitsuba's defaults for a shape without a bsdf: diffuse 0.5, and black for an
        // emitter (its light is emitted, none reflected).
        let default_bsdf = bsdfs.len();
        bsdfs.push(Bsdf::Diffuse(Diffuse {
            reflectance: Vec3::splat(0.5),
        }));
        let default_emitter_bsdf = bsdfs.len();
        bsdfs.push(Bsdf::Diffuse(Diffuse {
            reflectance: Vec3::ZERO,
        }));

        let mut alphabet = Alphabet::new();
        let mut shape_bsdf = Vec::new();
        let mut shape_object = Vec::new();
        let mut shape_material = Vec::new();
        let mut shape_light = Vec::new();
        let mut lights = Vec::new();
        let mut light_ids = Vec::new();
        for (i, s) in desc.shapes.iter().enumerate() {
            shape_object.push(ObjectId(alphabet.objects.intern(&s.label)));
            match s.bsdf {
                Some(b) => {
                    shape_bsdf.push(b);
                    shape_material.push(Some(MaterialId(
                        alphabet.materials.intern(&desc.bsdfs[b].label),
                    )));
                }
                None => {
                    shape_bsdf.push(if s.emitter.is_some() {
                        default_emitter_bsdf
                    } else {
                        default_bsdf
                    });
                    shape_material.push(None);
                }
            }
            match &s.emitter {
                Some(e) => {
                    let EmitterKind::Area { radiance } = e.kind else {
                        return Err(SceneError {
                            file: e.at.file.clone(),
                            line: e.at.line,
                            column: e.at.column,
                            message: "only area emitters can be attached to a shape".into(),
                        });
                    };
                    shape_light.push(Some(lights.len()));
                    lights.push(Light::Area { shape: i, radiance });
                    light_ids.push(LightId(alphabet.lights.intern(&e.label)));
                }
                None => shape_light.push(None),
            }
        }
        let mut env = None;
        for e in &desc.emitters {
            match e.kind {
                EmitterKind::Point {
                    position,
                    intensity,
                } => {
                    lights.push(Light::Point {
                        position,
                        intensity,
                    });
                    light_ids.push(LightId(alphabet.lights.intern(&e.label)));
                }
                EmitterKind::Constant { radiance } => match env {
                    Some(k) => {
                        if let Light::Constant { radiance: r } = &mut lights[k] {
                            *r += radiance;
                        }
                    }
                    None => {
                        env = Some(lights.len());
                        lights.push(Light::Constant { radiance });
                        light_ids.push(LightId(alphabet.lights.intern(&e.label)));
                    }
                },
                EmitterKind::Area { .. } => {
                    return Err(SceneError {
                        file: e.at.file.clone(),
                        line: e.at.line,
                        column: e.at.column,
                        message: "an area emitter must be attached to a shape".into(),
                    });
                }
            }
        }
        let max_depth = if desc.integrator.max_depth < 0 {
            HARD_MAX_DEPTH
        } else {
            desc.integrator.max_depth.min(HARD_MAX_DEPTH)
        };
        // A singular or non-finite camera transform sees nothing (every ray degenerate):
        // say so rather than render black.
        let m = Mat3::from_mat4(desc.sensor.to_world);
        let det = m.determinant();
        if !desc.sensor.to_world.is_finite() || !det.is_finite() || det == 0.0 {
            return Err(SceneError {
                file: desc.sensor.at.file.clone(),
                line: desc.sensor.at.line,
                column: desc.sensor.at.column,
                message: format!(
                    "sensor: to_world is degenerate (its 3×3 part has determinant {det:e}: a \
                     zero scale or a singular matrix), so the camera would see nothing"
                ),
            });
        }
        // Mitsuba refuses scale factors in a camera's to_world (a mirror is allowed); a
        // uniform scale changed nothing here and a non-uniform one distorted the image.
        let stretch = [m.x_axis, m.y_axis, m.z_axis]
            .map(|c| c.length())
            .into_iter()
            .fold(0.0f32, |worst, len| worst.max((len - 1.0).abs()));
        if stretch > 1e-3 {
            return Err(SceneError {
                file: desc.sensor.at.file.clone(),
                line: desc.sensor.at.line,
                column: desc.sensor.at.column,
                message: format!(
                    "sensor: to_world scales (its axes have lengths {:.4}, {:.4}, {:.4}); as \
                     in Mitsuba, a camera's transform may rotate, translate and mirror, not \
                     scale: set the image's size with the film and the view with fov",
                    m.x_axis.length(),
                    m.y_axis.length(),
                    m.z_axis.length()
                ),
            });
        }
        Ok(World {
            camera: Camera::new(desc, width, height),
            geometry,
            bsdfs,
            shape_bsdf,
            shape_object,
            shape_material,
            shape_light,
            lights,
            light_ids,
            env,
            alphabet,
            max_depth,
            rr_depth: desc.integrator.rr_depth,
            hide_emitters: desc.integrator.hide_emitters,
        })
    }

    /// The scattering event of `lobe` at a hit on `shape`, with its labels.
    pub fn scatter_event(&self, shape: usize, lobe: Lobe) -> Event {
        let (ty, scatter) = lobe.event();
        Event {
            object: Some(self.shape_object[shape]),
            material: self.shape_material[shape],
            ..Event::new(ty, scatter)
        }
    }

    /// A small key that identifies [`World::scatter_event`]`(shape, lobe)` (even numbers).
    #[inline]
    pub fn scatter_key(shape: usize, lobe: Lobe) -> u64 {
        ((shape as u64) << 4 | lobe as u64) << 1
    }

    /// A small key that identifies [`World::light_event`]`(l)` (odd numbers).
    #[inline]
    pub fn light_key(l: usize) -> u64 {
        (l as u64) << 1 | 1
    }

    /// The terminating event of a contribution of light `l`: `L` with its name, or `B` for
    /// the constant emitter (the environment).
    pub fn light_event(&self, l: usize) -> Event {
        match self.lights[l] {
            Light::Constant { .. } => Event::background(),
            _ => Event::light(Some(self.light_ids[l])),
        }
    }

    /// Radiance leaving an area light's surface at `hit` towards `-d` (zero from the back).
    /// The front is the shading normal's side, as Mitsuba's `area` emitter decides with the
    /// shading frame (a mesh whose vertex normals oppose its winding emits towards them).
    pub fn emitted(&self, hit: &Hit, d: Vec3) -> Option<(usize, Vec3)> {
        let l = self.shape_light[hit.shape as usize]?;
        let Light::Area { radiance, .. } = self.lights[l] else {
            return None;
        };
        if hit.ns.dot(-d) > 0.0 {
            Some((l, radiance))
        } else {
            None
        }
    }

    /// Density (solid angle, with the selection probability) with which NEE samples the
    /// area-light point `hit` reached from a point at distance `hit.t` along `d`.
    pub fn area_light_pdf(&self, l: usize, hit: &Hit, d: Vec3) -> f32 {
        let Light::Area { shape, .. } = self.lights[l] else {
            return 0.0;
        };
        // The shading normal, as Mitsuba's `PositionSample` of a surface interaction.
        let cos = hit.ns.dot(-d).abs();
        if cos <= 0.0 {
            return 0.0;
        }
        let area = self.geometry.shape_area(shape);
        hit.t * hit.t / (cos * area * self.lights.len() as f32)
    }

    /// Density with which NEE samples direction `d` of the environment.
    pub fn env_pdf(&self) -> f32 {
        1.0 / (4.0 * PI * self.lights.len() as f32)
    }

    /// Picks a light uniformly (as Mitsuba does) and samples it from point `p`.
    pub fn sample_light(
        &self,
        p: Vec3,
        u_pick: f32,
        u: (f32, f32),
        u3: f32,
    ) -> Option<(usize, LightSample)> {
        let n = self.lights.len();
        if n == 0 {
            return None;
        }
        let l = ((u_pick * n as f32) as usize).min(n - 1);
        let sel = 1.0 / n as f32;
        let s = match &self.lights[l] {
            Light::Area { shape, radiance } => {
                let ss = self.geometry.sample_shape(*shape, Vec3::new(u3, u.0, u.1));
                let to = ss.p - p;
                let d2 = to.length_squared();
                if d2 <= 0.0 || !d2.is_finite() {
                    return None;
                }
                let dist = d2.sqrt();
                let wi = to / dist;
                let cos = ss.n.dot(-wi);
                if cos <= 0.0 {
                    return None;
                }
                let pdf = ss.pdf_area * d2 / cos * sel;
                // A shape of zero area (or too small for f32: its 1/area overflows) emits no
                // power; its density is 0 or infinite, and either would make the estimate
                // NaN or 0. (A NaN `cos` makes `pdf` NaN, which fails both tests.)
                if !(pdf > 0.0 && pdf < f32::INFINITY) {
                    return None;
                }
                LightSample {
                    wi,
                    dist,
                    radiance: *radiance,
                    pdf,
                    delta: false,
                }
            }
            Light::Point {
                position,
                intensity,
            } => {
                let to = *position - p;
                let d2 = to.length_squared();
                if d2 <= 0.0 {
                    return None;
                }
                let dist = d2.sqrt();
                LightSample {
                    wi: to / dist,
                    dist,
                    radiance: *intensity / d2,
                    pdf: sel,
                    delta: true,
                }
            }
            Light::Constant { radiance } => {
                // Uniform on the sphere.
                let z = 1.0 - 2.0 * u.0;
                let r = (1.0 - z * z).max(0.0).sqrt();
                let phi = 2.0 * PI * u.1;
                LightSample {
                    wi: Vec3::new(r * phi.cos(), r * phi.sin(), z),
                    dist: f32::INFINITY,
                    radiance: *radiance,
                    pdf: sel / (4.0 * PI),
                    delta: false,
                }
            }
        };
        Some((l, s))
    }
}

/// The power heuristic (β = 2) weight of a strategy with density `a` against one with `b`.
#[inline]
pub fn power_heuristic(a: f32, b: f32) -> f32 {
    let a2 = a * a;
    let b2 = b * b;
    if a2 + b2 > 0.0 && (a2 + b2).is_finite() {
        a2 / (a2 + b2)
    } else if a.is_infinite() {
        1.0
    } else {
        0.0
    }
}
