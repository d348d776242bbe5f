//! Microfacet distributions shared by the rough BSDFs (Mitsuba 3's `microfacet.h`).
//!
//! - D: anisotropic Beckmann or GGX (Trowbridge–Reitz) with roughness α_u (x), α_v (y);
//! - G: separable Smith shadowing-masking G1(wo)·G1(wi); Beckmann G1 uses Mitsuba's rational
//!   approximation of the exact erf-based form, GGX G1 is exact (the rough-coat tables of
//!   `roughplastic` use the exact form for the incident direction, as Mitsuba's do);
//! - sampling: GGX samples the visible normals (Heitz 2018, Mitsuba's `sample_visible=true`);
//!   Beckmann samples the full NDF (pdf D(m)·cos θm), not Mitsuba's visible-normal
//!   sampler — same estimator mean, only a different variance.

use glam::{Vec2, Vec3};

use crate::trace::scene::Distribution;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Microfacet {
    pub distribution: Distribution,
    pub alpha_u: f32,
    pub alpha_v: f32,
}

impl Microfacet {
    /// Alphas below this are clamped (Mitsuba clamps to 1e-4 as well).
    const MIN_ALPHA: f32 = 1e-4;

    /// `alpha_u != alpha_v`: the distribution is not rotationally symmetric about the normal.
    pub fn is_anisotropic(&self) -> bool {
        self.alpha_u != self.alpha_v
    }

    pub fn new(distribution: Distribution, alpha_u: f32, alpha_v: f32) -> Self {
        Microfacet {
            distribution,
            alpha_u: alpha_u.max(Self::MIN_ALPHA),
            alpha_v: alpha_v.max(Self::MIN_ALPHA),
        }
    }

    /// The normal distribution D(m), per unit solid angle of m, projected: ∫ D cos θm dω = 1.
    pub fn d(&self, m: Vec3) -> f32 {
        if m.z <= 0.0 {
            return 0.0;
        }
        let (au, av) = (self.alpha_u, self.alpha_v);
        let cos2 = m.z * m.z;
        let e = (m.x * m.x / (au * au) + m.y * m.y / (av * av)) / cos2;
        let r = match self.distribution {
            Distribution::Beckmann => (-e).exp() / (std::f32::consts::PI * au * av * cos2 * cos2),
            Distribution::Ggx => {
                let t = 1.0 + e;
                1.0 / (std::f32::consts::PI * au * av * cos2 * cos2 * t * t)
            }
        };
        if r * m.z > 1e-20 { r } else { 0.0 }
    }

    /// Smith's G1 for direction `v` and microfacet normal `m`.
    pub fn g1(&self, v: Vec3, m: Vec3) -> f32 {
        if v.dot(m) * v.z <= 0.0 {
            return 0.0;
        }
        let xy_alpha_2 = (self.alpha_u * v.x).powi(2) + (self.alpha_v * v.y).powi(2);
        if xy_alpha_2 == 0.0 {
            return 1.0;
        }
        let tan_theta_alpha_2 = xy_alpha_2 / (v.z * v.z);
        match self.distribution {
            Distribution::Beckmann => {
                let a_sqr = 1.0 / tan_theta_alpha_2;
                let a = a_sqr.sqrt();
                if a >= 1.6 {
                    1.0
                } else {
                    (3.535 * a + 2.181 * a_sqr) / (1.0 + 2.276 * a + 2.577 * a_sqr)
                }
            }
            Distribution::Ggx => 2.0 / (1.0 + (1.0 + tan_theta_alpha_2).sqrt()),
        }
    }

    /// Smith's G1 in its exact form: for Beckmann the erf-based one that [`Microfacet::g1`]
    /// approximates (within 0.35 %), for GGX the same as [`Microfacet::g1`].
    pub fn g1_exact(&self, v: Vec3, m: Vec3) -> f32 {
        if self.distribution == Distribution::Ggx {
            return self.g1(v, m);
        }
        if v.dot(m) * v.z <= 0.0 {
            return 0.0;
        }
        let xy_alpha_2 = (self.alpha_u * v.x).powi(2) + (self.alpha_v * v.y).powi(2);
        if xy_alpha_2 == 0.0 {
            return 1.0;
        }
        // Λ(a) = (erf(a) − 1)/2 + e^(−a²)/(2a√π), a = 1/(α tan θ).
        let a = (f64::from(v.z) * f64::from(v.z) / f64::from(xy_alpha_2)).sqrt();
        let lambda =
            0.5 * (erf(a) - 1.0) + (-a * a).exp() / (2.0 * a * std::f64::consts::PI.sqrt());
        (1.0 / (1.0 + lambda)) as f32
    }

    /// Separable shadowing-masking G1(wi)·G1(wo).
    pub fn g(&self, wi: Vec3, wo: Vec3, m: Vec3) -> f32 {
        self.g1(wi, m) * self.g1(wo, m)
    }

    /// Density of [`Microfacet::sample`] producing `m`, per unit solid angle of m.
    pub fn pdf(&self, wo: Vec3, m: Vec3) -> f32 {
        match self.distribution {
            Distribution::Beckmann => self.d(m) * m.z,
            Distribution::Ggx => {
                if wo.z <= 0.0 {
                    return 0.0;
                }
                self.g1(wo, m) * wo.dot(m).max(0.0) * self.d(m) / wo.z
            }
        }
    }

    /// Samples a microfacet normal seen from `wo` (`wo.z > 0`); returns (m, pdf of m).
    pub fn sample(&self, wo: Vec3, u: Vec2) -> (Vec3, f32) {
        let m = match self.distribution {
            Distribution::Beckmann => {
                // Slopes of Beckmann facets are Gaussian (Box–Muller): pdf(m) = D(m)·cos θm.
                let r = (-(1.0 - u.x).ln()).max(0.0).sqrt();
                let phi = std::f32::consts::TAU * u.y;
                let sx = self.alpha_u * r * phi.cos();
                let sy = self.alpha_v * r * phi.sin();
                Vec3::new(-sx, -sy, 1.0).normalize()
            }
            Distribution::Ggx => self.sample_visible_ggx(wo, u),
        };
        (m, self.pdf(wo, m))
    }

    /// Heitz 2018, "Sampling the GGX Distribution of Visible Normals".
    fn sample_visible_ggx(&self, wo: Vec3, u: Vec2) -> Vec3 {
        let vh = Vec3::new(self.alpha_u * wo.x, self.alpha_v * wo.y, wo.z).normalize();
        let lensq = vh.x * vh.x + vh.y * vh.y;
        let t1 = if lensq > 0.0 {
            Vec3::new(-vh.y, vh.x, 0.0) / lensq.sqrt()
        } else {
            Vec3::X
        };
        let t2 = vh.cross(t1);
        let r = u.x.sqrt();
        let phi = std::f32::consts::TAU * u.y;
        let p1 = r * phi.cos();
        let p2 = r * phi.sin();
        let s = 0.5 * (1.0 + vh.z);
        let p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * p2;
        let nh = p1 * t1 + p2 * t2 + (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt() * vh;
        Vec3::new(self.alpha_u * nh.x, self.alpha_v * nh.y, nh.z.max(1e-6)).normalize()
    }
}

impl Microfacet {
    /// Directional albedos of a rough dielectric interface seen from `wo` = (√(1−μ²), 0, μ)
    /// with relative IOR `eta` beyond it: (reflected, transmitted) energy, without the
    /// radiance-mode 1/η² (Mitsuba's `eval_reflectance` / `eval_transmittance`). Quadrature
    /// over an `n`×`n` midpoint grid of the normal sampler's unit square:
    /// ∫ {F, 1 − F}·D·G1*(wo)·G1(out)·|wo·m| / cos θo dm for both lobes, where G1* is the
    /// *exact* masking of `wo` ([`Microfacet::g1_exact`]): Mitsuba integrates over the exactly
    /// sampled visible normals of `wo` with weight F·G1(out), so for Beckmann its tables use
    /// the erf-based G1 of `wo` and the rational one of the outgoing direction (with the
    /// rational G1 for both, a Beckmann α 0.6 diamond coat's diffuse base came out 0.15 %
    /// brighter than Mitsuba's).
    pub fn dielectric_albedos(&self, mu: f32, eta: f32, n: usize) -> (f32, f32) {
        let mu = mu.clamp(1e-6, 1.0);
        let wo = Vec3::new((1.0 - mu * mu).max(0.0).sqrt(), 0.0, mu);
        let (mut r, mut t) = (0.0f64, 0.0f64);
        for i in 0..n {
            for j in 0..n {
                let u = Vec2::new((i as f32 + 0.5) / n as f32, (j as f32 + 0.5) / n as f32);
                let (m, pdf_m) = self.sample(wo, u);
                let wo_m = wo.dot(m);
                if pdf_m <= 0.0 || wo_m <= 0.0 {
                    continue;
                }
                let fr = super::fresnel_dielectric(wo_m, eta);
                let common = self.d(m) * wo_m / (mu * pdf_m);
                let wr = 2.0 * wo_m * m - wo;
                // Masking of `wo` in its exact form, as Mitsuba's tables: it integrates
                // over the visible normals of `wo`, sampled exactly, with weight F·G1(out).
                let g_o = self.g1_exact(wo, m);
                r += (fr.r * common * g_o * self.g1(wr, m)) as f64;
                if fr.r < 1.0 {
                    let wt = m * (wo_m * fr.eta_ti + fr.cos_theta_t) - wo * fr.eta_ti;
                    t += ((1.0 - fr.r) * common * g_o * self.g1(wt, m)) as f64;
                }
            }
        }
        let k = 1.0 / (n * n) as f64;
        ((r * k) as f32, (t * k) as f32)
    }
}

/// The error function (Abramowitz & Stegun 7.1.26, |error| < 1.5·10⁻⁷).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let y = 1.0 - poly * (-x * x).exp();
    if x < 0.0 { -y } else { y }
}
