//! `diffuse`: an ideal Lambertian reflector (Mitsuba 3's `diffuse`).
//!
//! | Parameter     | Type  | Default | Meaning                      | Events emitted |
//! |---------------|-------|---------|------------------------------|----------------|
//! | `reflectance` | rgb   | 0.5     | albedo ρ; f = ρ/π            | `RD`           |
//!
//! ```xml
//! <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.25, 0.7"/></bsdf>
//! ```
//!
//! One-sided: a back-facing `wo` (`wo.z <= 0`) samples nothing and evaluates to 0.
//! Sampling is cosine-weighted (concentric disk mapping), so the weight is ρ.

use glam::{Vec2, Vec3};

use super::{BsdfSample, Lobe, square_to_cosine_hemisphere};

#[derive(Debug, Clone, PartialEq)]
pub struct Diffuse {
    pub reflectance: Vec3,
}

impl Diffuse {
    pub const LOBES: &'static [Lobe] = &[Lobe::DiffuseReflection];

    pub fn sample(&self, wo: Vec3, _u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        let wi = square_to_cosine_hemisphere(u);
        let pdf = wi.z * std::f32::consts::FRAC_1_PI;
        if wi.z <= 0.0 || pdf <= 0.0 {
            return None;
        }
        Some(BsdfSample {
            wi,
            weight: self.reflectance,
            pdf,
            lobe: Lobe::DiffuseReflection,
            eta: 1.0,
        })
    }

    pub fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        self.reflectance * (wi.z * std::f32::consts::FRAC_1_PI)
    }

    pub fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        wi.z * std::f32::consts::FRAC_1_PI
    }
}
