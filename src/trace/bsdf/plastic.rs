//! `plastic`: a diffuse base under a smooth dielectric coating, with internal scattering
//! accounted for in closed form (Mitsuba 3's `plastic`).
//!
//! | Parameter              | Type         | Default                | Meaning                                   | Events emitted |
//! |------------------------|--------------|------------------------|-------------------------------------------|----------------|
//! | `diffuse_reflectance`  | rgb          | 0.5                    | albedo ρ of the base                      | `RD`           |
//! | `specular_reflectance` | rgb          | 1                      | multiplies the coat's specular reflection | `RS`           |
//! | `int_ior`              | float / name | `polypropylene` (1.49) | IOR of the coat                           | `RD`, `RS`     |
//! | `ext_ior`              | float / name | `air` (1.000277)       | IOR outside                               | `RD`, `RS`     |
//! | `nonlinear`            | bool         | false                  | account for colour shifts of interreflection | `RD`        |
//!
//! ```xml
//! <bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.1, 0.27, 0.36"/></bsdf>
//! ```
//!
//! With η = int_ior/ext_ior, F the dielectric Fresnel reflectance and F_dr,int the diffuse
//! Fresnel reflectance seen from inside (fit of Egan–Hilgeman / d'Eon–Irving, as Mitsuba):
//! - specular (delta) lobe: mirror reflection with factor specular_reflectance·F(cos θo);
//! - diffuse lobe: `eval` = ρ'/π · (1 − F(cos θo))(1 − F(cos θi))/η² · cos θi, with
//!   ρ' = ρ/(1 − F_dr,int) (linear) or ρ/(1 − ρ·F_dr,int) (`nonlinear`).
//!
//! One-sided (`wo.z <= 0`: nothing). The lobe is chosen with probability
//! P_spec = F·w / (F·w + (1 − F)(1 − w)), w = mean(specular_reflectance) /
//! (mean(diffuse_reflectance) + mean(specular_reflectance)); the specular sample has
//! `pdf` = P_spec and weight specular_reflectance·F/P_spec; `pdf` of a diffuse direction is
//! (1 − P_spec)·cos θi/π.

use glam::{Vec2, Vec3};

use super::{
    BsdfSample, Lobe, fresnel_dielectric, fresnel_diffuse_reflectance, reflect_local,
    square_to_cosine_hemisphere,
};

#[derive(Debug, Clone, PartialEq)]
pub struct Plastic {
    pub diffuse_reflectance: Vec3,
    pub specular_reflectance: Vec3,
    /// int_ior / ext_ior.
    pub eta: f32,
    pub nonlinear: bool,
    fdr_int: f32,
    specular_sampling_weight: f32,
}

impl Plastic {
    pub const LOBES: &'static [Lobe] = &[Lobe::DiffuseReflection];

    pub fn new(
        diffuse_reflectance: Vec3,
        specular_reflectance: Vec3,
        int_ior: f32,
        ext_ior: f32,
        nonlinear: bool,
    ) -> Self {
        let eta = int_ior / ext_ior;
        let d_mean = diffuse_reflectance.element_sum() / 3.0;
        let s_mean = specular_reflectance.element_sum() / 3.0;
        let w = s_mean / (d_mean + s_mean);
        Plastic {
            diffuse_reflectance,
            specular_reflectance,
            eta,
            nonlinear,
            fdr_int: fresnel_diffuse_reflectance(1.0 / eta),
            specular_sampling_weight: if w.is_finite() { w } else { 0.5 },
        }
    }

    /// Probability of sampling the specular lobe given 1 − F(cos θo).
    fn prob_specular(&self, t_o: f32) -> f32 {
        let w = self.specular_sampling_weight;
        let ps = (1.0 - t_o) * w;
        let pd = t_o * (1.0 - w);
        let sum = ps + pd;
        if sum > 0.0 { ps / sum } else { 0.0 }
    }

    /// ρ' including the internal interreflection.
    fn diffuse_albedo(&self) -> Vec3 {
        let d = self.diffuse_reflectance;
        if self.nonlinear {
            d / (Vec3::ONE - d * self.fdr_int)
        } else {
            d / (1.0 - self.fdr_int)
        }
    }

    pub fn sample(&self, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        let f_o = fresnel_dielectric(wo.z, self.eta).r;
        let t_o = 1.0 - f_o;
        let ps = self.prob_specular(t_o);
        if u_lobe < ps {
            Some(BsdfSample {
                wi: reflect_local(wo),
                weight: self.specular_reflectance * (f_o / ps),
                pdf: ps,
                lobe: Lobe::SpecularReflection,
                eta: 1.0,
            })
        } else {
            let wi = square_to_cosine_hemisphere(u);
            if wi.z <= 0.0 {
                return None;
            }
            let pd = 1.0 - ps;
            let t_i = 1.0 - fresnel_dielectric(wi.z, self.eta).r;
            Some(BsdfSample {
                wi,
                weight: self.diffuse_albedo() * (t_o * t_i / (self.eta * self.eta) / pd),
                pdf: pd * wi.z * std::f32::consts::FRAC_1_PI,
                lobe: Lobe::DiffuseReflection,
                eta: 1.0,
            })
        }
    }

    pub fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        let t_o = 1.0 - fresnel_dielectric(wo.z, self.eta).r;
        let t_i = 1.0 - fresnel_dielectric(wi.z, self.eta).r;
        self.diffuse_albedo()
            * (std::f32::consts::FRAC_1_PI * wi.z * t_o * t_i / (self.eta * self.eta))
    }

    pub fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        let t_o = 1.0 - fresnel_dielectric(wo.z, self.eta).r;
        (1.0 - self.prob_specular(t_o)) * wi.z * std::f32::consts::FRAC_1_PI
    }
}
