//! `roughdielectric`: a rough interface between two dielectrics, microfacet reflection and
//! refraction (Walter et al. 2007, "Microfacet Models for Refraction through Rough
//! Surfaces"; Mitsuba 3's `roughdielectric`).
//!
//! | Parameter                | Type         | Default          | Meaning                                 | Events emitted |
//! |--------------------------|--------------|------------------|-----------------------------------------|----------------|
//! | `distribution`           | string       | `beckmann`       | `beckmann` or `ggx`                     | `RG`, `TG`     |
//! | `alpha`                  | float        | 0.1              | roughness (sets `alpha_u` = `alpha_v`)  | `RG`, `TG`     |
//! | `alpha_u`, `alpha_v`     | float        | 0.1              | anisotropic roughness along s / t       | `RG`, `TG`     |
//! | `int_ior`                | float / name | `bk7` (1.5046)   | IOR on the normal's back                | `RG`, `TG`     |
//! | `ext_ior`                | float / name | `air` (1.000277) | IOR on the normal's side                | `RG`, `TG`     |
//! | `specular_reflectance`   | rgb          | 1                | multiplies reflection                   | `RG`           |
//! | `specular_transmittance` | rgb          | 1                | multiplies transmission                 | `TG`           |
//! | `sample_visible`         | bool         | true             | see [`super::microfacet`]               | —              |
//!
//! ```xml
//! <bsdf type="roughdielectric"><string name="distribution" value="ggx"/><float name="alpha" value="0.2"/></bsdf>
//! ```
//!
//! Both sides are handled. With η the relative IOR on the side of `wo` (η_t/η_i) and m the
//! generalized half vector (normalize(wo + wi) for reflection, normalize(wo + η·wi) for
//! transmission, flipped to the upper hemisphere):
//! - reflection: `eval` = F·D·G / (4 |cos θo|);
//! - transmission: `eval` = (1/η²)·(1 − F)·D·G·η²·|wo·m|·|wi·m| / (|cos θo|·(wo·m + η·wi·m)²),
//!   the leading 1/η² being Mitsuba's radiance-mode scaling;
//!
//! with F = F(wo·m). Sampling draws m (GGX: visible normals seen from `wo` flipped to the
//! upper side; Beckmann: the full NDF), then reflection with probability F, transmission
//! with 1 − F. The sample's `pdf` equals [`RoughDielectric::pdf`] and its weight is
//! eval/pdf; its `eta` is η for transmission, 1 for reflection.

use glam::{Vec2, Vec3};

use super::microfacet::Microfacet;
use super::{BsdfSample, Lobe, fresnel_dielectric};

#[derive(Debug, Clone, PartialEq)]
pub struct RoughDielectric {
    pub microfacet: Microfacet,
    /// int_ior / ext_ior.
    pub eta: f32,
    pub specular_reflectance: Vec3,
    pub specular_transmittance: Vec3,
}

/// The geometry of a pair (wo, wi) shared by eval and pdf.
struct Config {
    reflect: bool,
    /// Relative IOR on the side of `wo` (η_t/η_i).
    eta: f32,
    /// Half vector in the upper hemisphere.
    m: Vec3,
}

impl RoughDielectric {
    pub const LOBES: &'static [Lobe] = &[Lobe::GlossyReflection, Lobe::GlossyTransmission];

    pub fn new(
        microfacet: Microfacet,
        int_ior: f32,
        ext_ior: f32,
        specular_reflectance: Vec3,
        specular_transmittance: Vec3,
    ) -> Self {
        RoughDielectric {
            microfacet,
            eta: int_ior / ext_ior,
            specular_reflectance,
            specular_transmittance,
        }
    }

    fn config(&self, wo: Vec3, wi: Vec3) -> Option<Config> {
        let (co, ci) = (wo.z, wi.z);
        if co == 0.0 || ci == 0.0 {
            return None;
        }
        let reflect = co * ci > 0.0;
        let eta = if co > 0.0 { self.eta } else { 1.0 / self.eta };
        let m = wo + wi * if reflect { 1.0 } else { eta };
        let len = m.length();
        if len.is_nan() || len <= 0.0 {
            return None;
        }
        let m = m / len;
        let m = if m.z < 0.0 { -m } else { m };
        // Back-facing microfacets contribute nothing.
        if wo.dot(m) * co <= 0.0 || wi.dot(m) * ci <= 0.0 {
            return None;
        }
        Some(Config { reflect, eta, m })
    }

    pub fn sample(&self, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        let co = wo.z;
        if co == 0.0 {
            return None;
        }
        let wo_up = if co < 0.0 { -wo } else { wo };
        let (m, pdf_m) = self.microfacet.sample(wo_up, u);
        if pdf_m.is_nan() || pdf_m <= 0.0 {
            return None;
        }
        let wo_m = wo.dot(m);
        let fr = fresnel_dielectric(wo_m, self.eta);
        // u_lobe ∈ [0, 1): P(u_lobe < F) = F.
        let (wi, lobe) = if u_lobe < fr.r {
            (2.0 * wo_m * m - wo, Lobe::GlossyReflection)
        } else {
            // Refraction about m: cos_theta_t is the signed cosine against m.
            let wi = m * (wo_m * fr.eta_ti + fr.cos_theta_t) - wo * fr.eta_ti;
            (wi, Lobe::GlossyTransmission)
        };
        let reflect = wi.z * co > 0.0;
        if reflect != (lobe == Lobe::GlossyReflection) || wi.z == 0.0 {
            return None;
        }
        let pdf = self.pdf(wo, wi);
        if pdf.is_nan() || pdf <= 0.0 || !pdf.is_finite() {
            return None;
        }
        let f = self.eval(wo, wi);
        Some(BsdfSample {
            wi,
            weight: f / pdf,
            pdf,
            lobe,
            eta: if reflect { 1.0 } else { fr.eta_it },
        })
    }

    pub fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        let Some(Config { reflect, eta, m }) = self.config(wo, wi) else {
            return Vec3::ZERO;
        };
        let d = self.microfacet.d(m);
        if d == 0.0 {
            return Vec3::ZERO;
        }
        let wo_m = wo.dot(m);
        let wi_m = wi.dot(m);
        let f = fresnel_dielectric(wo_m, self.eta).r;
        let g = self.microfacet.g(wo, wi, m);
        if reflect {
            self.specular_reflectance * (f * d * g / (4.0 * wo.z.abs()))
        } else {
            let denom = wo_m + eta * wi_m;
            let scale = 1.0 / (eta * eta); // radiance mode
            let v = scale * (1.0 - f) * d * g * eta * eta * wo_m * wi_m / (wo.z * denom * denom);
            self.specular_transmittance * v.abs()
        }
    }

    pub fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        let Some(Config { reflect, eta, m }) = self.config(wo, wi) else {
            return 0.0;
        };
        let wo_m = wo.dot(m);
        let wi_m = wi.dot(m);
        let dm_dwi = if reflect {
            1.0 / (4.0 * wi_m)
        } else {
            let denom = wo_m + eta * wi_m;
            eta * eta * wi_m / (denom * denom)
        };
        let wo_up = if wo.z < 0.0 { -wo } else { wo };
        let f = fresnel_dielectric(wo_m, self.eta).r;
        let p = self.microfacet.pdf(wo_up, m) * if reflect { f } else { 1.0 - f };
        (p * dm_dwi).abs()
    }

    /// The reflection or transmission share of [`RoughDielectric::eval`].
    pub fn eval_lobe(&self, lobe: Lobe, wo: Vec3, wi: Vec3) -> Vec3 {
        let reflect = wo.z * wi.z > 0.0;
        match lobe {
            Lobe::GlossyReflection if reflect => self.eval(wo, wi),
            Lobe::GlossyTransmission if !reflect => self.eval(wo, wi),
            _ => Vec3::ZERO,
        }
    }
}
