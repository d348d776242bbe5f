//! BSDFs of the path tracer, as Mitsuba 3 defines them.
//!
//! Conventions (Mitsuba's `bsdf.h`):
//! - everything is in the local shading [`Frame`]: z is the shading normal, `wo` points toward
//!   the viewer and `wi` toward the light, both away from the surface; cos θ = `w.z`;
//! - [`Bsdf::eval`] returns f·|cos θi| and covers the non-delta lobes only;
//! - [`Bsdf::pdf`] is per unit solid angle of `wi`, for the non-delta lobes only;
//! - a [`BsdfSample`]'s `weight` is f·|cos θi|/pdf for non-delta lobes; for a delta lobe it is
//!   the whole throughput factor (Fresnel, colour, 1/η² for radiance transmission) divided by
//!   the discrete probability of choosing that lobe, which is the sample's `pdf`;
//! - `eta` of a sample is the relative IOR crossed (η_t/η_i), 1 for reflection;
//! - the event of a sample is derived from its [`Lobe`] only ([`Lobe::event`]).
//!
//! One file per BSDF, each with a parameter table and the events it emits:
//! [`diffuse`], [`conductor`], [`dielectric`], [`roughconductor`], [`roughdielectric`],
//! [`twosided`], [`plastic`], [`roughplastic`] (the rough ones with the shared
//! [`microfacet`] distributions).
//!
//! [`Bsdf::from_desc`] returns an [`UnsupportedBsdf`] error, never a silent substitute, for
//! what Mitsuba rejects too (twosided around a transmissive BSDF).

use glam::{Vec2, Vec3};

use crate::event::{EventType, Scatter};
use crate::trace::scene::{BsdfDesc, BsdfKind, SrcLoc};

pub mod conductor;
pub mod dielectric;
pub mod diffuse;
pub mod microfacet;
pub mod plastic;
pub mod roughconductor;
pub mod roughdielectric;
pub mod roughplastic;
pub mod twosided;

#[cfg(test)]
mod tests;

pub use conductor::Conductor;
pub use dielectric::Dielectric;
pub use diffuse::Diffuse;
pub use microfacet::Microfacet;
pub use plastic::Plastic;
pub use roughconductor::RoughConductor;
pub use roughdielectric::RoughDielectric;
pub use roughplastic::RoughPlastic;
pub use twosided::TwoSided;

/// An orthonormal shading frame; `n` is the local z axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub s: Vec3,
    pub t: Vec3,
    pub n: Vec3,
}

impl Frame {
    /// Branchless orthonormal basis around a unit `n` (Duff et al. 2017).
    pub fn from_normal(n: Vec3) -> Frame {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        let s = Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
        let t = Vec3::new(b, sign + n.y * n.y * a, -n.y);
        Frame { s, t, n }
    }

    /// The frame around a unit `n` whose `s` axis is `tangent` projected onto the plane
    /// normal to `n` (Gram–Schmidt), as Mitsuba 3's `SurfaceInteraction::initialize_sh_frame`
    /// orients the shading frame by ∂p/∂u; `t = n × s`. A tangent that is zero (or parallel
    /// to `n`, or not finite) gives [`Frame::from_normal`].
    pub fn from_normal_tangent(n: Vec3, tangent: Vec3) -> Frame {
        let s = (tangent - n * n.dot(tangent)).normalize_or_zero();
        if s == Vec3::ZERO {
            return Frame::from_normal(n);
        }
        Frame {
            s,
            t: n.cross(s),
            n,
        }
    }

    pub fn to_local(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.s), v.dot(self.t), v.dot(self.n))
    }

    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.s * v.x + self.t * v.y + self.n * v.z
    }
}

/// A BSDF lobe: reflection/transmission × diffuse/glossy/specular, exactly the LPE alphabet.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Lobe {
    DiffuseReflection,
    GlossyReflection,
    SpecularReflection,
    DiffuseTransmission,
    GlossyTransmission,
    SpecularTransmission,
}

impl Lobe {
    /// The event type and scattering type of a scattering through this lobe.
    pub fn event(self) -> (EventType, Scatter) {
        match self {
            Lobe::DiffuseReflection => (EventType::Reflect, Scatter::Diffuse),
            Lobe::GlossyReflection => (EventType::Reflect, Scatter::Glossy),
            Lobe::SpecularReflection => (EventType::Reflect, Scatter::Singular),
            Lobe::DiffuseTransmission => (EventType::Transmit, Scatter::Diffuse),
            Lobe::GlossyTransmission => (EventType::Transmit, Scatter::Glossy),
            Lobe::SpecularTransmission => (EventType::Transmit, Scatter::Singular),
        }
    }

    /// A Dirac delta lobe: not evaluable, only sampled.
    pub fn is_delta(self) -> bool {
        matches!(self, Lobe::SpecularReflection | Lobe::SpecularTransmission)
    }
}

/// The result of [`Bsdf::sample`] (units in the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BsdfSample {
    pub wi: Vec3,
    /// f·|cos θi|/pdf; for delta lobes the full throughput factor.
    pub weight: Vec3,
    /// Per unit solid angle; for delta lobes the discrete probability of choosing the lobe.
    pub pdf: f32,
    pub lobe: Lobe,
    /// Relative IOR crossed (η_t/η_i), 1 for reflection.
    pub eta: f32,
}

/// A scene BSDF kind this module does not implement (yet). Its text does not repeat `at`,
/// which the scene error made of it prints in front.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("bsdf \"{label}\": {what} is not supported by the path tracer")]
pub struct UnsupportedBsdf {
    /// What is unsupported, e.g. the BSDF type.
    pub what: &'static str,
    pub label: String,
    pub at: SrcLoc,
}

/// The most non-delta lobes a BSDF has ([`Bsdf::nee_lobes`]); the integrator keeps their
/// values in an array of this size.
pub const MAX_NEE_LOBES: usize = 2;

const _: () = assert!(
    Diffuse::LOBES.len() <= MAX_NEE_LOBES
        && Conductor::LOBES.len() <= MAX_NEE_LOBES
        && Dielectric::LOBES.len() <= MAX_NEE_LOBES
        && RoughConductor::LOBES.len() <= MAX_NEE_LOBES
        && RoughDielectric::LOBES.len() <= MAX_NEE_LOBES
        && Plastic::LOBES.len() <= MAX_NEE_LOBES
        && RoughPlastic::LOBES.len() <= MAX_NEE_LOBES
);

/// The BSDFs, a closed enum for the hot loop.
#[derive(Debug, Clone, PartialEq)]
pub enum Bsdf {
    Diffuse(Diffuse),
    Conductor(Conductor),
    Dielectric(Dielectric),
    RoughConductor(RoughConductor),
    RoughDielectric(RoughDielectric),
    Plastic(Plastic),
    RoughPlastic(RoughPlastic),
    /// The nested BSDF on both sides (reflective only).
    TwoSided(Box<Bsdf>),
}

impl Bsdf {
    /// The BSDF of `all[index]`.
    pub fn from_desc(index: usize, all: &[BsdfDesc]) -> Result<Bsdf, UnsupportedBsdf> {
        let desc = &all[index];
        let unsupported = |what: &'static str| UnsupportedBsdf {
            what,
            label: desc.label.clone(),
            at: desc.at.clone(),
        };
        Ok(match &desc.kind {
            BsdfKind::Diffuse { reflectance } => Bsdf::Diffuse(Diffuse {
                reflectance: *reflectance,
            }),
            BsdfKind::Conductor {
                eta,
                k,
                specular_reflectance,
            } => Bsdf::Conductor(Conductor {
                eta: *eta,
                k: *k,
                specular_reflectance: *specular_reflectance,
            }),
            BsdfKind::Dielectric {
                int_ior,
                ext_ior,
                specular_reflectance,
                specular_transmittance,
            } => Bsdf::Dielectric(Dielectric::new(
                *int_ior,
                *ext_ior,
                *specular_reflectance,
                *specular_transmittance,
            )),
            BsdfKind::RoughConductor {
                alpha_u,
                alpha_v,
                distribution,
                eta,
                k,
                specular_reflectance,
            } => Bsdf::RoughConductor(RoughConductor {
                microfacet: Microfacet::new(*distribution, *alpha_u, *alpha_v),
                eta: *eta,
                k: *k,
                specular_reflectance: *specular_reflectance,
            }),
            BsdfKind::RoughDielectric {
                alpha_u,
                alpha_v,
                distribution,
                int_ior,
                ext_ior,
                specular_reflectance,
                specular_transmittance,
            } => Bsdf::RoughDielectric(RoughDielectric::new(
                Microfacet::new(*distribution, *alpha_u, *alpha_v),
                *int_ior,
                *ext_ior,
                *specular_reflectance,
                *specular_transmittance,
            )),
            BsdfKind::Plastic {
                diffuse_reflectance,
                specular_reflectance,
                int_ior,
                ext_ior,
                nonlinear,
            } => Bsdf::Plastic(Plastic::new(
                *diffuse_reflectance,
                *specular_reflectance,
                *int_ior,
                *ext_ior,
                *nonlinear,
            )),
            BsdfKind::RoughPlastic {
                alpha,
                distribution,
                diffuse_reflectance,
                specular_reflectance,
                int_ior,
                ext_ior,
                nonlinear,
            } => Bsdf::RoughPlastic(RoughPlastic::new(
                Microfacet::new(*distribution, *alpha, *alpha),
                *diffuse_reflectance,
                *specular_reflectance,
                *int_ior,
                *ext_ior,
                *nonlinear,
            )),
            BsdfKind::TwoSided { inner } => {
                let Some(inner_desc) = all.get(*inner) else {
                    return Err(unsupported("twosided without a resolved nested bsdf"));
                };
                if matches!(
                    inner_desc.kind,
                    BsdfKind::Dielectric { .. }
                        | BsdfKind::RoughDielectric { .. }
                        | BsdfKind::TwoSided { .. }
                ) {
                    return Err(unsupported(
                        "twosided around a transmissive or twosided bsdf (as in Mitsuba)",
                    ));
                }
                Bsdf::TwoSided(Box::new(Bsdf::from_desc(*inner, all)?))
            }
        })
    }

    /// Samples `wi` given `wo`; `u_lobe` chooses the lobe, `u` the direction within it.
    pub fn sample(&self, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        match self {
            Bsdf::Diffuse(b) => b.sample(wo, u_lobe, u),
            Bsdf::Conductor(b) => b.sample(wo, u_lobe, u),
            Bsdf::Dielectric(b) => b.sample(wo, u_lobe, u),
            Bsdf::RoughConductor(b) => b.sample(wo, u_lobe, u),
            Bsdf::RoughDielectric(b) => b.sample(wo, u_lobe, u),
            Bsdf::Plastic(b) => b.sample(wo, u_lobe, u),
            Bsdf::RoughPlastic(b) => b.sample(wo, u_lobe, u),
            Bsdf::TwoSided(inner) => TwoSided::sample(inner, wo, u_lobe, u),
        }
    }

    /// f·|cos θi| of the non-delta lobes.
    pub fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        match self {
            Bsdf::Diffuse(b) => b.eval(wo, wi),
            Bsdf::RoughConductor(b) => b.eval(wo, wi),
            Bsdf::RoughDielectric(b) => b.eval(wo, wi),
            Bsdf::Plastic(b) => b.eval(wo, wi),
            Bsdf::RoughPlastic(b) => b.eval(wo, wi),
            Bsdf::TwoSided(inner) => {
                let (wo, wi) = TwoSided::front(wo, wi);
                inner.eval(wo, wi)
            }
            Bsdf::Conductor(_) | Bsdf::Dielectric(_) => Vec3::ZERO,
        }
    }

    /// Solid-angle pdf of [`Bsdf::sample`] producing `wi` through a non-delta lobe.
    pub fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        match self {
            Bsdf::Diffuse(b) => b.pdf(wo, wi),
            Bsdf::RoughConductor(b) => b.pdf(wo, wi),
            Bsdf::RoughDielectric(b) => b.pdf(wo, wi),
            Bsdf::Plastic(b) => b.pdf(wo, wi),
            Bsdf::RoughPlastic(b) => b.pdf(wo, wi),
            Bsdf::TwoSided(inner) => {
                let (wo, wi) = TwoSided::front(wo, wi);
                inner.pdf(wo, wi)
            }
            Bsdf::Conductor(_) | Bsdf::Dielectric(_) => 0.0,
        }
    }

    /// The share of [`Bsdf::eval`] of one lobe; summed over [`Bsdf::nee_lobes`] it is `eval`.
    pub fn eval_lobe(&self, lobe: Lobe, wo: Vec3, wi: Vec3) -> Vec3 {
        match (self, lobe) {
            (Bsdf::Diffuse(b), Lobe::DiffuseReflection) => b.eval(wo, wi),
            (Bsdf::RoughConductor(b), Lobe::GlossyReflection) => b.eval(wo, wi),
            (Bsdf::RoughDielectric(b), lobe) => b.eval_lobe(lobe, wo, wi),
            (Bsdf::Plastic(b), Lobe::DiffuseReflection) => b.eval(wo, wi),
            (Bsdf::RoughPlastic(b), lobe) => b.eval_lobe(lobe, wo, wi),
            (Bsdf::TwoSided(inner), lobe) => {
                let (wo, wi) = TwoSided::front(wo, wi);
                inner.eval_lobe(lobe, wo, wi)
            }
            _ => Vec3::ZERO,
        }
    }

    /// The non-delta lobes next-event estimation evaluates (at most [`MAX_NEE_LOBES`]).
    pub fn nee_lobes(&self) -> &'static [Lobe] {
        match self {
            Bsdf::Diffuse(_) => Diffuse::LOBES,
            Bsdf::Conductor(_) => Conductor::LOBES,
            Bsdf::Dielectric(_) => Dielectric::LOBES,
            Bsdf::RoughConductor(_) => RoughConductor::LOBES,
            Bsdf::RoughDielectric(_) => RoughDielectric::LOBES,
            Bsdf::Plastic(_) => Plastic::LOBES,
            Bsdf::RoughPlastic(_) => RoughPlastic::LOBES,
            Bsdf::TwoSided(inner) => inner.nee_lobes(),
        }
    }

    /// Whether the BSDF's response depends on the orientation of the shading frame's tangent
    /// (a rough conductor or dielectric with `alpha_u != alpha_v`): only then does the
    /// integrator orient the frame by the surface's ∂p/∂u.
    pub fn is_anisotropic(&self) -> bool {
        match self {
            Bsdf::RoughConductor(b) => b.microfacet.is_anisotropic(),
            Bsdf::RoughDielectric(b) => b.microfacet.is_anisotropic(),
            Bsdf::TwoSided(inner) => inner.is_anisotropic(),
            _ => false,
        }
    }

    /// Only delta lobes: next-event estimation is pointless.
    pub fn has_delta_only(&self) -> bool {
        self.nee_lobes().is_empty()
    }
}

/// Mirror reflection about the local normal.
pub(crate) fn reflect_local(w: Vec3) -> Vec3 {
    Vec3::new(-w.x, -w.y, w.z)
}

/// Shirley–Chiu concentric mapping of the unit square to the unit disk.
pub(crate) fn square_to_concentric_disk(u: Vec2) -> Vec2 {
    let p = 2.0 * u - Vec2::ONE;
    if p.x == 0.0 && p.y == 0.0 {
        return Vec2::ZERO;
    }
    let (r, phi) = if p.x.abs() > p.y.abs() {
        (p.x, std::f32::consts::FRAC_PI_4 * (p.y / p.x))
    } else {
        (
            p.y,
            std::f32::consts::FRAC_PI_2 - std::f32::consts::FRAC_PI_4 * (p.x / p.y),
        )
    };
    Vec2::new(r * phi.cos(), r * phi.sin())
}

/// Cosine-weighted hemisphere direction (pdf cos θ/π).
pub(crate) fn square_to_cosine_hemisphere(u: Vec2) -> Vec3 {
    let d = square_to_concentric_disk(u);
    let z = (1.0 - d.length_squared()).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

/// Fresnel reflectance of a conductor with relative complex IOR η + i·k, per channel
/// (Mitsuba 3's `fresnel_conductor`, unpolarized).
pub(crate) fn fresnel_conductor(cos_theta_i: f32, eta: Vec3, k: Vec3) -> Vec3 {
    let c = cos_theta_i.clamp(0.0, 1.0);
    Vec3::new(
        fresnel_conductor_1(c, eta.x, k.x),
        fresnel_conductor_1(c, eta.y, k.y),
        fresnel_conductor_1(c, eta.z, k.z),
    )
}

fn fresnel_conductor_1(cos_theta_i: f32, eta_r: f32, eta_i: f32) -> f32 {
    let cos2 = cos_theta_i * cos_theta_i;
    let sin2 = 1.0 - cos2;
    let sin4 = sin2 * sin2;
    let temp1 = eta_r * eta_r - eta_i * eta_i - sin2;
    let a2pb2 = (temp1 * temp1 + 4.0 * eta_i * eta_i * eta_r * eta_r)
        .max(0.0)
        .sqrt();
    let a = (0.5 * (a2pb2 + temp1)).max(0.0).sqrt();
    let term1 = a2pb2 + cos2;
    let term2 = 2.0 * cos_theta_i * a;
    let r_s = (term1 - term2) / (term1 + term2);
    let term3 = a2pb2 * cos2 + sin4;
    let term4 = term2 * sin2;
    let r_p = r_s * (term3 - term4) / (term3 + term4);
    let r = 0.5 * (r_s + r_p);
    if r.is_finite() {
        r.clamp(0.0, 1.0)
    } else {
        1.0
    }
}

/// Result of [`fresnel_dielectric`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DielectricFresnel {
    /// Unpolarized reflectance.
    pub r: f32,
    /// Signed cosine of the refracted direction (opposite sign to cos θi).
    pub cos_theta_t: f32,
    /// Relative IOR η_t/η_i along the ray.
    pub eta_it: f32,
    /// Its reciprocal.
    pub eta_ti: f32,
}

/// Fresnel reflectance of a dielectric interface with relative IOR `eta` = η_int/η_ext;
/// `cos_theta_i < 0` means the ray arrives from inside (Mitsuba 3's `fresnel`).
pub(crate) fn fresnel_dielectric(cos_theta_i: f32, eta: f32) -> DielectricFresnel {
    let outside = cos_theta_i >= 0.0;
    let (eta_it, eta_ti) = if outside {
        (eta, 1.0 / eta)
    } else {
        (1.0 / eta, eta)
    };
    let cos_t_sqr = 1.0 - eta_ti * eta_ti * (1.0 - cos_theta_i * cos_theta_i);
    let ci = cos_theta_i.abs();
    let ct = cos_t_sqr.max(0.0).sqrt();
    let r = if eta == 1.0 {
        0.0
    } else if ci == 0.0 {
        1.0
    } else {
        let a_s = (eta_it * ct - ci) / (eta_it * ct + ci);
        let a_p = (eta_it * ci - ct) / (eta_it * ci + ct);
        0.5 * (a_s * a_s + a_p * a_p)
    };
    let cos_theta_t = if cos_theta_i >= 0.0 { -ct } else { ct };
    DielectricFresnel {
        r,
        cos_theta_t,
        eta_it,
        eta_ti,
    }
}

/// Diffuse Fresnel reflectance: the cosine-weighted hemispherical average of the dielectric
/// Fresnel reflectance for relative IOR `eta` (Mitsuba 3's `fresnel_diffuse_reflectance`:
/// Egan & Hilgeman 1973 for η < 1, d'Eon & Irving 2011 otherwise).
pub(crate) fn fresnel_diffuse_reflectance(eta: f32) -> f32 {
    if eta < 1.0 {
        -1.4399 * (eta * eta) + 0.7099 * eta + 0.6681 + 0.0636 / eta
    } else {
        let x = 1.0 / eta;
        0.919317 + x * (-3.4793 + x * (6.75335 + x * (-7.80989 + x * (4.98554 - 1.36881 * x))))
    }
}
