//! `dielectric`: a smooth interface between two dielectrics (glass, water), with specular
//! reflection and refraction chosen in proportion to the Fresnel reflectance (Mitsuba 3's
//! `dielectric`).
//!
//! | Parameter                | Type         | Default             | Meaning                    | Events emitted |
//! |--------------------------|--------------|---------------------|----------------------------|----------------|
//! | `int_ior`                | float / name | `bk7` (1.5046)      | IOR on the normal's back   | `RS`, `TS`     |
//! | `ext_ior`                | float / name | `air` (1.000277)    | IOR on the normal's side   | `RS`, `TS`     |
//! | `specular_reflectance`   | rgb          | 1                   | multiplies reflection      | `RS`           |
//! | `specular_transmittance` | rgb          | 1                   | multiplies transmission    | `TS`           |
//!
//! ```xml
//! <bsdf type="dielectric"><float name="int_ior" value="1.33"/></bsdf>
//! ```
//!
//! Both sides are handled (wo.z < 0 is inside). Delta lobes only: `eval` and `pdf` are 0.
//! A sample picks reflection with probability F and transmission with 1 − F; `pdf` is that
//! discrete probability and `weight` is specular_reflectance (reflection) or
//! specular_transmittance / η² (transmission, radiance mode, η = `eta` of the sample =
//! the relative IOR η_t/η_i crossed), as Mitsuba.

use glam::{Vec2, Vec3};

use super::{BsdfSample, Lobe, fresnel_dielectric, reflect_local};

#[derive(Debug, Clone, PartialEq)]
pub struct Dielectric {
    /// int_ior / ext_ior.
    pub eta: f32,
    pub specular_reflectance: Vec3,
    pub specular_transmittance: Vec3,
}

impl Dielectric {
    pub const LOBES: &'static [Lobe] = &[];

    pub fn new(
        int_ior: f32,
        ext_ior: f32,
        specular_reflectance: Vec3,
        specular_transmittance: Vec3,
    ) -> Self {
        Dielectric {
            eta: int_ior / ext_ior,
            specular_reflectance,
            specular_transmittance,
        }
    }

    pub fn sample(&self, wo: Vec3, u_lobe: f32, _u: Vec2) -> Option<BsdfSample> {
        let cos_theta_i = wo.z;
        if cos_theta_i == 0.0 {
            return None;
        }
        let fr = fresnel_dielectric(cos_theta_i, self.eta);
        let r = fr.r;
        let t = 1.0 - r;
        // u_lobe ∈ [0, 1): P(u_lobe < r) = r.
        if u_lobe < r {
            if r <= 0.0 {
                return None;
            }
            Some(BsdfSample {
                wi: reflect_local(wo),
                weight: self.specular_reflectance,
                pdf: r,
                lobe: Lobe::SpecularReflection,
                eta: 1.0,
            })
        } else {
            if t <= 0.0 {
                return None;
            }
            let wi = Vec3::new(-fr.eta_ti * wo.x, -fr.eta_ti * wo.y, fr.cos_theta_t);
            Some(BsdfSample {
                wi,
                weight: self.specular_transmittance * (fr.eta_ti * fr.eta_ti),
                pdf: t,
                lobe: Lobe::SpecularTransmission,
                eta: fr.eta_it,
            })
        }
    }
}
