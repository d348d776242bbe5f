//! `roughconductor`: a rough metal, a microfacet reflector with the conductor Fresnel term
//! (Walter et al. 2007; Mitsuba 3's `roughconductor`).
//!
//! | Parameter              | Type        | Default    | Meaning                                  | Events emitted |
//! |------------------------|-------------|------------|------------------------------------------|----------------|
//! | `distribution`         | string      | `beckmann` | `beckmann` or `ggx`                      | `RG`           |
//! | `alpha`                | float       | 0.1        | roughness (sets `alpha_u` = `alpha_v`)   | `RG`           |
//! | `alpha_u`, `alpha_v`   | float       | 0.1        | anisotropic roughness along s / t        | `RG`           |
//! | `eta`                  | rgb / float | 0          | real part of the relative complex IOR    | `RG`           |
//! | `k`                    | rgb / float | 1          | imaginary part (absorption)              | `RG`           |
//! | `material`             | string      | `none`     | only `none`: F = 1                       | `RG`           |
//! | `specular_reflectance` | rgb         | 1          | multiplies F                             | `RG`           |
//! | `sample_visible`       | bool        | true       | see below                                | —              |
//!
//! ```xml
//! <bsdf type="roughconductor"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/></bsdf>
//! ```
//!
//! f(wo, wi) = F(wi·h)·D(h)·G(wo, wi, h) / (4 cos θo cos θi), h = normalize(wo + wi), so
//! `eval` = F·D·G/(4 cos θo). One-sided: `wo.z <= 0` samples nothing, and both directions
//! must be above the surface. Sampling: GGX samples visible normals (Heitz 2018); Beckmann
//! samples the full NDF D·cos θ (see [`super::microfacet`]); either way the pdf of `wi` is
//! pdf(m)/(4 |wo·m|) and the weight is eval/pdf.

use glam::{Vec2, Vec3};

use super::microfacet::Microfacet;
use super::{BsdfSample, Lobe, fresnel_conductor};

#[derive(Debug, Clone, PartialEq)]
pub struct RoughConductor {
    pub microfacet: Microfacet,
    pub eta: Vec3,
    pub k: Vec3,
    pub specular_reflectance: Vec3,
}

impl RoughConductor {
    pub const LOBES: &'static [Lobe] = &[Lobe::GlossyReflection];

    pub fn sample(&self, wo: Vec3, _u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        let (m, pdf_m) = self.microfacet.sample(wo, u);
        let wo_m = wo.dot(m);
        if pdf_m <= 0.0 || wo_m <= 0.0 {
            return None;
        }
        let wi = 2.0 * wo_m * m - wo;
        if wi.z <= 0.0 {
            return None;
        }
        let pdf = pdf_m / (4.0 * wo_m);
        let f = self.eval_half(wo, wi, m);
        if pdf <= 0.0 || !pdf.is_finite() {
            return None;
        }
        Some(BsdfSample {
            wi,
            weight: f / pdf,
            pdf,
            lobe: Lobe::GlossyReflection,
            eta: 1.0,
        })
    }

    /// f·cos θi for the half vector `h` of `wo`, `wi` (both above the surface).
    fn eval_half(&self, wo: Vec3, wi: Vec3, h: Vec3) -> Vec3 {
        let d = self.microfacet.d(h);
        if d == 0.0 {
            return Vec3::ZERO;
        }
        let g = self.microfacet.g(wi, wo, h);
        let f = self.specular_reflectance * fresnel_conductor(wi.dot(h), self.eta, self.k);
        f * (d * g / (4.0 * wo.z))
    }

    pub fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        let h = (wo + wi).normalize();
        self.eval_half(wo, wi, h)
    }

    pub fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        let h = (wo + wi).normalize();
        let wo_h = wo.dot(h);
        if wo_h <= 0.0 {
            return 0.0;
        }
        self.microfacet.pdf(wo, h) / (4.0 * wo_h)
    }
}
