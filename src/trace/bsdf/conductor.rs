//! `conductor`: a smooth metal, a perfect specular reflector weighted by the conductor
//! Fresnel term (Mitsuba 3's `conductor`).
//!
//! | Parameter              | Type        | Default | Meaning                                   | Events emitted |
//! |------------------------|-------------|---------|-------------------------------------------|----------------|
//! | `eta`                  | rgb / float | 0       | real part of the relative complex IOR     | `RS`           |
//! | `k`                    | rgb / float | 1       | imaginary part (absorption)               | `RS`           |
//! | `material`             | string      | `none`  | only `none`: F = 1, a perfect mirror      | `RS`           |
//! | `specular_reflectance` | rgb         | 1       | multiplies F                              | `RS`           |
//!
//! ```xml
//! <bsdf type="conductor"><rgb name="eta" value="0.2, 0.92, 1.1"/><rgb name="k" value="3.9, 2.45, 2.14"/></bsdf>
//! ```
//!
//! The default eta = 0, k = 1 gives F = 1 exactly (Mitsuba's `none`). One-sided:
//! `wo.z <= 0` samples nothing. Delta lobe only: `eval` and `pdf` are 0; a sample has
//! `pdf` = 1 (the probability of the only lobe) and `weight` = specular_reflectance·F(cos θo).

use glam::{Vec2, Vec3};

use super::{BsdfSample, Lobe, fresnel_conductor, reflect_local};

#[derive(Debug, Clone, PartialEq)]
pub struct Conductor {
    pub eta: Vec3,
    pub k: Vec3,
    pub specular_reflectance: Vec3,
}

impl Conductor {
    pub const LOBES: &'static [Lobe] = &[];

    /// specular_reflectance·F(cos θ) per channel.
    pub fn reflectance(&self, cos_theta: f32) -> Vec3 {
        self.specular_reflectance * fresnel_conductor(cos_theta, self.eta, self.k)
    }

    pub fn sample(&self, wo: Vec3, _u_lobe: f32, _u: Vec2) -> Option<BsdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        Some(BsdfSample {
            wi: reflect_local(wo),
            weight: self.reflectance(wo.z),
            pdf: 1.0,
            lobe: Lobe::SpecularReflection,
            eta: 1.0,
        })
    }
}
