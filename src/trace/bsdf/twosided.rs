//! `twosided`: makes a one-sided reflective BSDF the same on both sides (Mitsuba 3's
//! `twosided` with one nested BSDF).
//!
//! | Parameter | Type          | Default | Meaning                                         | Events emitted       |
//! |-----------|---------------|---------|-------------------------------------------------|----------------------|
//! | (nested)  | bsdf or `ref` | —       | the BSDF on both sides; no transmission allowed | those of the nested  |
//!
//! ```xml
//! <bsdf type="twosided"><bsdf type="diffuse"/></bsdf>
//! ```
//!
//! A back-facing `wo` (`wo.z < 0`) is mirrored to the front (`z → −z`) for sampling and the
//! sampled `wi` mirrored back; `eval` and `pdf` mirror both directions. As in Mitsuba, a
//! nested BSDF with transmission (dielectric, roughdielectric) or another twosided is
//! rejected when the scene is converted ([`super::Bsdf::from_desc`]).

use glam::{Vec2, Vec3};

use super::{Bsdf, BsdfSample};

fn flip(w: Vec3) -> Vec3 {
    Vec3::new(w.x, w.y, -w.z)
}

#[derive(Debug, Clone, PartialEq)]
pub struct TwoSided;

impl TwoSided {
    pub fn sample(inner: &Bsdf, wo: Vec3, u_lobe: f32, u: Vec2) -> Option<BsdfSample> {
        if wo.z < 0.0 {
            let mut s = inner.sample(flip(wo), u_lobe, u)?;
            s.wi = flip(s.wi);
            Some(s)
        } else {
            inner.sample(wo, u_lobe, u)
        }
    }

    /// `(wo, wi)` as the front side sees them.
    pub fn front(wo: Vec3, wi: Vec3) -> (Vec3, Vec3) {
        if wo.z < 0.0 {
            (flip(wo), flip(wi))
        } else {
            (wo, wi)
        }
    }
}
