//! `roughplastic`: a diffuse base under a rough dielectric coating (Mitsuba 3's
//! `roughplastic`; the coat is Walter et al. 2007's microfacet reflection).
//!
//! | Parameter              | Type         | Default                | Meaning                                   | Events emitted |
//! |------------------------|--------------|------------------------|-------------------------------------------|----------------|
//! | `distribution`         | string       | `beckmann`             | `beckmann` or `ggx`                       | `RG`, `RD`     |
//! | `alpha`                | float        | 0.1                    | isotropic roughness of the coat           | `RG`, `RD`     |
//! | `diffuse_reflectance`  | rgb          | 0.5                    | albedo ρ of the base                      | `RD`           |
//! | `specular_reflectance` | rgb          | 1                      | multiplies the coat's reflection          | `RG`           |
//! | `int_ior`              | float / name | `polypropylene` (1.49) | IOR of the coat                           | `RG`, `RD`     |
//! | `ext_ior`              | float / name | `air` (1.000277)       | IOR outside                               | `RG`, `RD`     |
//! | `nonlinear`            | bool         | false                  | account for colour shifts of interreflection | `RD`        |
//! | `sample_visible`       | bool         | true                   | see [`super::microfacet`]                 | —              |
//!
//! ```xml
//! <bsdf type="roughplastic"><string name="distribution" value="ggx"/><float name="alpha" value="0.2"/></bsdf>
//! ```
//!
//! - glossy lobe: `eval` = specular_reflectance·F(wo·h)·D(h)·G / (4 cos θo);
//! - diffuse lobe: `eval` = ρ'/π · T(cos θo)·T(cos θi)/η² · cos θi, with T(μ) the rough
//!   coat's transmitted energy (tabulated at 64 cosines, linear interpolation, as Mitsuba)
//!   and ρ' = ρ/(1 − R_int) (linear) or ρ/(1 − ρ·R_int) (`nonlinear`), R_int = 2∫ R(μ, 1/η) μ dμ
//!   the coat's hemispherical internal reflectance.
//!
//! The tables are integrated numerically when the BSDF is built (midpoint rule over the
//! microfacet sampler's unit square, 32×32 per cosine), where Mitsuba uses Gauss–Legendre.
//! As Mitsuba's, they take the masking of the incident direction in its exact form (for
//! Beckmann the erf-based G1, not the rational approximation `eval` uses; see
//! [`Microfacet::dielectric_albedos`]).
//! One-sided (`wo.z <= 0`: nothing). The lobe is chosen with probability
//! P_gloss = (1 − T)·w / ((1 − T)·w + T·(1 − w)), w as in `plastic`; the `pdf` is the mixture
//! P_gloss·pdf_glossy + (1 − P_gloss)·cos θi/π and the weight eval/pdf.

use glam::{Vec2, Vec3};

use super::microfacet::Microfacet;
use super::{BsdfSample, Lobe, fresnel_dielectric, square_to_cosine_hemisphere};

const TABLE_RES: usize = 64;
const QUAD_RES: usize = 32;

#[derive(Debug, Clone, PartialEq)]
pub struct RoughPlastic {
    pub microfacet: Microfacet,
    pub diffuse_reflectance: Vec3,
    pub specular_reflectance: Vec3,
    /// int_ior / ext_ior.
    pub eta: f32,
    pub nonlinear: bool,
    /// T(μ) at μ = i/(TABLE_RES − 1).
    external_transmittance: Vec<f32>,
    internal_reflectance: f32,
    specular_sampling_weight: f32,
}

impl RoughPlastic {
    pub const LOBES: &'static [Lobe] = &[Lobe::GlossyReflection, Lobe::DiffuseReflection];

    pub fn new(
        microfacet: Microfacet,
        diffuse_reflectance: Vec3,
        specular_reflectance: Vec3,
        int_ior: f32,
        ext_ior: f32,
        nonlinear: bool,
    ) -> Self {
        let eta = int_ior / ext_ior;
        let mut external_transmittance = Vec::with_capacity(TABLE_RES);
        let mut internal = 0.0f32;
        for i in 0..TABLE_RES {
            let mu = (i as f32 / (TABLE_RES - 1) as f32).max(1e-6);
            external_transmittance.push(microfacet.dielectric_albedos(mu, eta, QUAD_RES).1);
            internal += microfacet.dielectric_albedos(mu, 1.0 / eta, QUAD_RES).0 * mu;
        }
        let internal_reflectance = 2.0 * internal / TABLE_RES as f32;
        let d_mean = diffuse_reflectance.element_sum() / 3.0;
        let s_mean = specular_reflectance.element_sum() / 3.0;
        let w = s_mean / (d_mean + s_mean);
        RoughPlastic {
            microfacet,
            diffuse_reflectance,
            specular_reflectance,
            eta,
            nonlinear,
            external_transmittance,
            internal_reflectance,
            specular_sampling_weight: if w.is_finite() { w } else { 0.5 },
        }
    }

    /// T(μ), linearly interpolated.
    fn transmittance(&self, mu: f32) -> f32 {
        let x = mu.clamp(0.0, 1.0) * (TABLE_RES - 1) as f32;
        let i = (x as usize).min(TABLE_RES - 2);
        let f = x - i as f32;
        let t = &self.external_transmittance;
        t[i] * (1.0 - f) + t[i + 1] * f
    }

    fn prob_glossy(&self, t_o: f32) -> f32 {
        let w = self.specular_sampling_weight;
        let ps = (1.0 - t_o) * w;
        let pd = t_o * (1.0 - w);
        let sum = ps + pd;
        if sum > 0.0 { ps / sum } else { 0.0 }
    }

    pub fn sample(&self, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        let ps = self.prob_glossy(self.transmittance(wo.z));
        let (wi, lobe) = if u_lobe < ps {
            let (m, _) = self.microfacet.sample(wo, u);
            (2.0 * wo.dot(m) * m - wo, Lobe::GlossyReflection)
        } else {
            (square_to_cosine_hemisphere(u), Lobe::DiffuseReflection)
        };
        if wi.z <= 0.0 {
            return None;
        }
        let pdf = self.pdf(wo, wi);
        if pdf.is_nan() || pdf <= 0.0 || !pdf.is_finite() {
            return None;
        }
        Some(BsdfSample {
            wi,
            weight: self.eval(wo, wi) / pdf,
            pdf,
            lobe,
            eta: 1.0,
        })
    }

    fn eval_glossy(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        let h = (wo + wi).normalize();
        let d = self.microfacet.d(h);
        if d == 0.0 {
            return Vec3::ZERO;
        }
        let f = fresnel_dielectric(wi.dot(h), self.eta).r;
        let g = self.microfacet.g(wi, wo, h);
        self.specular_reflectance * (f * d * g / (4.0 * wo.z))
    }

    fn eval_diffuse(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        let d = self.diffuse_reflectance;
        let albedo = if self.nonlinear {
            d / (Vec3::ONE - d * self.internal_reflectance)
        } else {
            d / (1.0 - self.internal_reflectance)
        };
        let t = self.transmittance(wo.z) * self.transmittance(wi.z);
        albedo * (std::f32::consts::FRAC_1_PI * wi.z * t / (self.eta * self.eta))
    }

    pub fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        self.eval_glossy(wo, wi) + self.eval_diffuse(wo, wi)
    }

    pub fn eval_lobe(&self, lobe: Lobe, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        match lobe {
            Lobe::GlossyReflection => self.eval_glossy(wo, wi),
            Lobe::DiffuseReflection => self.eval_diffuse(wo, wi),
            _ => Vec3::ZERO,
        }
    }

    pub fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        let ps = self.prob_glossy(self.transmittance(wo.z));
        let h = (wo + wi).normalize();
        let wo_h = wo.dot(h);
        let p_glossy = if wo_h > 0.0 {
            self.microfacet.pdf(wo, h) / (4.0 * wo_h)
        } else {
            0.0
        };
        ps * p_glossy + (1.0 - ps) * wi.z * std::f32::consts::FRAC_1_PI
    }
}
