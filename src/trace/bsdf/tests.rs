//! Statistical and bookkeeping tests of every shipped BSDF.

use std::f64::consts::PI;

use glam::{Vec2, Vec3};

use super::*;
use crate::trace::scene::Distribution;

/// PCG32 (O'Neill), fixed seeds: failures reproduce.
struct Pcg32 {
    state: u64,
    inc: u64,
}

impl Pcg32 {
    fn new(seed: u64) -> Self {
        let mut r = Pcg32 {
            state: 0,
            inc: (seed << 1) | 1,
        };
        r.next_u32();
        r.state = r.state.wrapping_add(0x853c_49e6_748f_ea9b ^ seed);
        r.next_u32();
        r
    }

    fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(self.inc);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        xorshifted.rotate_right(rot)
    }

    /// Uniform in [0, 1).
    fn f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    fn v2(&mut self) -> Vec2 {
        Vec2::new(self.f32(), self.f32())
    }
}

fn ln_gamma(x: f64) -> f64 {
    // Lanczos (g = 7, n = 9).
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        return (PI / (PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularized upper incomplete gamma Q(a, x) (series / continued fraction).
fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let gln = ln_gamma(a);
    if x < a + 1.0 {
        let mut sum = 1.0 / a;
        let mut del = sum;
        let mut ap = a;
        for _ in 0..10_000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-15 {
                break;
            }
        }
        1.0 - sum * (-x + a * x.ln() - gln).exp()
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-15 {
                break;
            }
        }
        (-x + a * x.ln() - gln).exp() * h
    }
}

#[test]
fn gamma_q_known_values() {
    // Chi-square survival: dof 2 → exp(-x/2).
    assert!((gamma_q(1.0, 1.5) - (-1.5f64).exp()).abs() < 1e-12);
    // dof 10, x = 23.209 → p ≈ 0.01.
    assert!((gamma_q(5.0, 23.209 / 2.0) - 0.01).abs() < 1e-4);
}

fn dir(theta_deg: f32, phi_deg: f32) -> Vec3 {
    let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
    Vec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
}

const COS_BINS: usize = 20;
const PHI_BINS: usize = 40;

fn cell_of(w: Vec3) -> usize {
    let c = ((w.z.clamp(-1.0, 1.0) + 1.0) * 0.5 * COS_BINS as f32) as usize;
    let mut phi = w.y.atan2(w.x);
    if phi < 0.0 {
        phi += std::f32::consts::TAU;
    }
    let p = (phi / std::f32::consts::TAU * PHI_BINS as f32) as usize;
    c.min(COS_BINS - 1) * PHI_BINS + p.min(PHI_BINS - 1)
}

/// Chi-square test of the non-delta part of `sample` against `pdf` over the whole sphere,
/// binned in (cos θ, φ); returns the p-value. Also checks weight == eval/pdf.
fn chi2_test(bsdf: &Bsdf, wo: Vec3, n: usize, seed: u64) -> f64 {
    chi2_generic(bsdf, bsdf, wo, n, seed)
}

/// Samples from `sampler`, expectations from `density`'s pdf (different only in the test
/// that the harness can reject).
fn chi2_generic(sampler: &Bsdf, density: &Bsdf, wo: Vec3, n: usize, seed: u64) -> f64 {
    let mut rng = Pcg32::new(seed);
    let mut observed = vec![0.0f64; COS_BINS * PHI_BINS];
    for _ in 0..n {
        let Some(s) = sampler.sample(wo, rng.f32(), rng.v2()) else {
            continue;
        };
        if s.lobe.is_delta() {
            continue;
        }
        let bsdf = sampler;
        assert!(
            (s.wi.length() - 1.0).abs() < 1e-3,
            "{bsdf:?}: |wi| = {}",
            s.wi.length()
        );
        let pdf = bsdf.pdf(wo, s.wi);
        assert!(
            (pdf - s.pdf).abs() <= 1e-4 * pdf.max(s.pdf),
            "{bsdf:?} wo {wo}: sample pdf {} vs pdf() {pdf}",
            s.pdf
        );
        let expected = bsdf.eval(wo, s.wi) / s.pdf;
        for c in 0..3 {
            let (a, b) = (s.weight[c], expected[c]);
            assert!(
                (a - b).abs() <= 1e-4 * a.abs().max(b.abs()).max(1e-6),
                "{bsdf:?} wo {wo} wi {}: weight {} vs eval/pdf {expected}",
                s.wi,
                s.weight
            );
        }
        observed[cell_of(s.wi)] += 1.0;
    }
    // Integrate pdf per cell: midpoint rule in (θ, φ), dω = sin θ dθ dφ — uniform steps in
    // θ resolve the narrow lobes near the poles (refraction at normal incidence) that steps
    // in cos θ would miss.
    const SUB_T: usize = 32;
    const SUB_P: usize = 16;
    let mut expected = vec![0.0f64; COS_BINS * PHI_BINS];
    let dp = 2.0 * PI / (PHI_BINS * SUB_P) as f64;
    for ci in 0..COS_BINS {
        let c0 = -1.0 + 2.0 * ci as f64 / COS_BINS as f64;
        let c1 = -1.0 + 2.0 * (ci + 1) as f64 / COS_BINS as f64;
        let (t_hi, t_lo) = (c0.clamp(-1.0, 1.0).acos(), c1.clamp(-1.0, 1.0).acos());
        let dt = (t_hi - t_lo) / SUB_T as f64;
        for i in 0..SUB_T {
            let theta = t_lo + (i as f64 + 0.5) * dt;
            let (sin_t, cos_t) = theta.sin_cos();
            for j in 0..PHI_BINS * SUB_P {
                let phi = (j as f64 + 0.5) * dp;
                let wi = Vec3::new(
                    (sin_t * phi.cos()) as f32,
                    (sin_t * phi.sin()) as f32,
                    cos_t as f32,
                );
                let cell = ci * PHI_BINS + j / SUB_P;
                expected[cell] += density.pdf(wo, wi) as f64 * sin_t * dt * dp * n as f64;
            }
        }
    }
    let total: f64 = expected.iter().sum::<f64>() / n as f64;
    assert!(
        total <= 1.0 + 1e-2,
        "{density:?} wo {wo}: pdf integrates to {total}"
    );
    // Merge cells with expectation < 5 into one pooled cell.
    let (mut chi2, mut dof) = (0.0, 0usize);
    let (mut pool_o, mut pool_e) = (0.0, 0.0);
    for (o, e) in observed.iter().zip(&expected) {
        if *e < 5.0 {
            pool_o += o;
            pool_e += e;
        } else {
            chi2 += (o - e) * (o - e) / e;
            dof += 1;
        }
    }
    if pool_e > 0.0 {
        chi2 += (pool_o - pool_e) * (pool_o - pool_e) / pool_e;
        dof += 1;
    } else {
        assert!(pool_o == 0.0, "samples where the pdf is 0");
    }
    assert!(dof > 1, "too few cells");
    gamma_q((dof - 1) as f64 / 2.0, chi2 / 2.0)
}

/// Monte Carlo mean and standard error of the sample weights (None counts 0); transmission
/// weights are multiplied by η² when `importance` (undoing the radiance 1/η²).
fn albedo(bsdf: &Bsdf, wo: Vec3, n: usize, seed: u64, importance: bool) -> (Vec3, Vec3) {
    let mut rng = Pcg32::new(seed);
    let (mut sum, mut sum2) = (Vec3::ZERO, Vec3::ZERO);
    for _ in 0..n {
        let w = match bsdf.sample(wo, rng.f32(), rng.v2()) {
            Some(s) if importance && s.wi.z * wo.z < 0.0 => s.weight * s.eta * s.eta,
            Some(s) => s.weight,
            None => Vec3::ZERO,
        };
        sum += w;
        sum2 += w * w;
    }
    let mean = sum / n as f32;
    let var = (sum2 / n as f32 - mean * mean).max(Vec3::ZERO);
    (mean, (var / n as f32).map(f32::sqrt))
}

fn check_energy(bsdf: &Bsdf, wo: Vec3, lossless: bool, importance: bool) {
    let (mean, sigma) = albedo(bsdf, wo, 20_000, 7, importance);
    let tol = 3.0 * sigma + Vec3::splat(1e-4);
    for c in 0..3 {
        assert!(
            mean[c] <= 1.0 + tol[c],
            "{bsdf:?} wo {wo}: albedo {mean} > 1"
        );
        if lossless {
            assert!(
                (mean[c] - 1.0).abs() <= tol[c],
                "{bsdf:?} wo {wo}: albedo {mean} != 1 (σ {sigma})"
            );
        }
    }
}

fn check_lobes(bsdf: &Bsdf, wo: Vec3, allowed: &[(EventType, Scatter)]) {
    let mut rng = Pcg32::new(11);
    for _ in 0..2_000 {
        let Some(s) = bsdf.sample(wo, rng.f32(), rng.v2()) else {
            continue;
        };
        assert!(
            allowed.contains(&s.lobe.event()),
            "{bsdf:?}: lobe {:?} event {:?}",
            s.lobe,
            s.lobe.event()
        );
        let reflect = s.wi.z * wo.z > 0.0;
        assert_eq!(s.lobe.event().0 == EventType::Reflect, reflect, "{s:?}");
        if reflect {
            assert_eq!(s.eta, 1.0);
        }
        // Bookkeeping: eval_lobe over nee_lobes sums to eval, delta lobes evaluate to 0.
        for wi in [s.wi, dir(30.0, 10.0), dir(150.0, 200.0), dir(70.0, 300.0)] {
            let sum: Vec3 = bsdf
                .nee_lobes()
                .iter()
                .map(|&l| bsdf.eval_lobe(l, wo, wi))
                .sum();
            let e = bsdf.eval(wo, wi);
            assert!((sum - e).abs().max_element() <= 1e-5 * e.max_element().max(1.0));
            assert!(bsdf.nee_lobes().iter().all(|l| !l.is_delta()));
        }
        if s.lobe.is_delta() {
            // Delta lobes never evaluate (other lobes may, at the same wi).
            assert!(!bsdf.nee_lobes().contains(&s.lobe));
            assert_eq!(bsdf.eval_lobe(s.lobe, wo, s.wi), Vec3::ZERO);
            if bsdf.has_delta_only() {
                assert_eq!(bsdf.eval(wo, s.wi), Vec3::ZERO);
                assert_eq!(bsdf.pdf(wo, s.wi), 0.0);
            }
        } else {
            assert!(bsdf.nee_lobes().contains(&s.lobe));
        }
    }
    assert_eq!(bsdf.has_delta_only(), bsdf.nee_lobes().is_empty());
}

fn check_reciprocity(bsdf: &Bsdf) {
    let mut rng = Pcg32::new(5);
    for _ in 0..1_000 {
        let a = square_to_cosine_hemisphere(rng.v2());
        let b = square_to_cosine_hemisphere(rng.v2());
        if a.z < 1e-3 || b.z < 1e-3 {
            continue;
        }
        let f_ab = bsdf.eval(a, b) / b.z;
        let f_ba = bsdf.eval(b, a) / a.z;
        assert!(
            (f_ab - f_ba).abs().max_element() <= 1e-4 * f_ab.max_element().max(1e-6),
            "{bsdf:?}: f({a},{b}) = {f_ab} vs {f_ba}"
        );
    }
}

const WOS: [(f32, f32); 4] = [(0.0, 0.0), (30.0, 45.0), (60.0, 200.0), (85.0, 310.0)];

#[test]
fn frame_is_orthonormal_and_round_trips() {
    let mut rng = Pcg32::new(1);
    for i in 0..1_000 {
        let n = if i == 0 {
            Vec3::new(0.0, 0.0, -1.0)
        } else {
            let z = 2.0 * rng.f32() - 1.0;
            let phi = std::f32::consts::TAU * rng.f32();
            let r = (1.0 - z * z).max(0.0).sqrt();
            Vec3::new(r * phi.cos(), r * phi.sin(), z)
        };
        let f = Frame::from_normal(n);
        for (a, b) in [(f.s, f.t), (f.t, f.n), (f.n, f.s)] {
            assert!(a.dot(b).abs() < 1e-5);
        }
        for v in [f.s, f.t] {
            assert!((v.length() - 1.0).abs() < 1e-5);
        }
        assert!((f.s.cross(f.t) - f.n).length() < 1e-4, "right-handed");
        let v = Vec3::new(0.3, -0.5, 0.81).normalize();
        assert!((f.to_world(f.to_local(v)) - v).length() < 1e-5);
        assert!((f.to_local(n) - Vec3::Z).length() < 1e-5);
    }
}

#[test]
fn lobe_events_follow_flags() {
    use EventType::{Reflect as R, Transmit as T};
    use Scatter::{Diffuse as D, Glossy as G, Singular as S};
    let table = [
        (Lobe::DiffuseReflection, (R, D), false),
        (Lobe::GlossyReflection, (R, G), false),
        (Lobe::SpecularReflection, (R, S), true),
        (Lobe::DiffuseTransmission, (T, D), false),
        (Lobe::GlossyTransmission, (T, G), false),
        (Lobe::SpecularTransmission, (T, S), true),
    ];
    for (lobe, event, delta) in table {
        assert_eq!(lobe.event(), event);
        assert_eq!(lobe.is_delta(), delta);
    }
}

// ---- diffuse ----

fn diffuse(r: Vec3) -> Bsdf {
    Bsdf::Diffuse(Diffuse { reflectance: r })
}

#[test]
fn diffuse_chi2_weights_energy_reciprocity_lobes() {
    for (k, r) in [Vec3::ONE, Vec3::new(0.2, 0.5, 0.9)]
        .into_iter()
        .enumerate()
    {
        let b = diffuse(r);
        for (i, &(t, p)) in WOS.iter().enumerate() {
            let wo = dir(t, p);
            let pval = chi2_test(&b, wo, 100_000, 100 + i as u64 + 10 * k as u64);
            assert!(pval > 1e-4, "{b:?} wo {wo}: chi-square p = {pval}");
            check_energy(&b, wo, r == Vec3::ONE, false);
            check_lobes(&b, wo, &[(EventType::Reflect, Scatter::Diffuse)]);
        }
        check_reciprocity(&b);
        assert!(!b.has_delta_only());
        assert_eq!(b.nee_lobes(), &[Lobe::DiffuseReflection]);
    }
}

#[test]
fn diffuse_is_one_sided() {
    let b = diffuse(Vec3::ONE);
    let below = dir(120.0, 10.0);
    assert!(b.sample(below, 0.5, Vec2::splat(0.3)).is_none());
    assert_eq!(b.eval(below, dir(20.0, 0.0)), Vec3::ZERO);
    assert_eq!(b.eval(dir(20.0, 0.0), below), Vec3::ZERO);
    assert_eq!(b.pdf(below, dir(20.0, 0.0)), 0.0);
    // f = ρ/π.
    let v = b.eval(dir(10.0, 0.0), dir(60.0, 90.0));
    assert!((v.x - 0.5 / std::f32::consts::PI).abs() < 1e-6);
}

// ---- analytic Fresnel in complex arithmetic, independent of the implementation ----

#[derive(Clone, Copy)]
struct C(f64, f64);

impl C {
    fn add(self, o: C) -> C {
        C(self.0 + o.0, self.1 + o.1)
    }
    fn sub(self, o: C) -> C {
        C(self.0 - o.0, self.1 - o.1)
    }
    fn mul(self, o: C) -> C {
        C(self.0 * o.0 - self.1 * o.1, self.0 * o.1 + self.1 * o.0)
    }
    fn div(self, o: C) -> C {
        let d = o.0 * o.0 + o.1 * o.1;
        C(
            (self.0 * o.0 + self.1 * o.1) / d,
            (self.1 * o.0 - self.0 * o.1) / d,
        )
    }
    fn norm2(self) -> f64 {
        self.0 * self.0 + self.1 * self.1
    }
    fn sqrt(self) -> C {
        let r = self.norm2().sqrt();
        let re = ((r + self.0) / 2.0).max(0.0).sqrt();
        let im = ((r - self.0) / 2.0).max(0.0).sqrt().copysign(self.1);
        C(re, im)
    }
}

/// Unpolarized Fresnel reflectance for a wave from a medium of index 1 into index `n`
/// (complex for metals), incidence cosine `cos_i`.
fn fresnel_reference(cos_i: f64, n: C) -> f64 {
    let ci = C(cos_i, 0.0);
    let sin2 = C(1.0 - cos_i * cos_i, 0.0);
    let n2 = n.mul(n);
    let root = n2.sub(sin2).sqrt(); // n·cos θt
    let rs = ci.sub(root).div(ci.add(root));
    let rp = n2.mul(ci).sub(root).div(n2.mul(ci).add(root));
    0.5 * (rs.norm2() + rp.norm2())
}

#[test]
fn fresnel_reference_sanity() {
    // Normal incidence on glass 1.5: ((n-1)/(n+1))² = 0.04.
    assert!((fresnel_reference(1.0, C(1.5, 0.0)) - 0.04).abs() < 1e-12);
}

// ---- conductor ----

fn conductor(eta: Vec3, k: Vec3, sr: Vec3) -> Bsdf {
    Bsdf::Conductor(Conductor {
        eta,
        k,
        specular_reflectance: sr,
    })
}

#[test]
fn conductor_delta_weight_is_fresnel() {
    let gold = (
        Vec3::new(0.143, 0.374, 1.442),
        Vec3::new(3.983, 2.385, 1.603),
    );
    let cases = [
        (Vec3::ZERO, Vec3::ONE, Vec3::ONE),
        (gold.0, gold.1, Vec3::ONE),
        (gold.0, gold.1, Vec3::new(0.5, 0.8, 1.0)),
        (Vec3::splat(1.5), Vec3::ZERO, Vec3::ONE), // k = 0: a dielectric's reflectance
    ];
    for (eta, k, sr) in cases {
        let b = conductor(eta, k, sr);
        assert!(b.has_delta_only());
        assert!(b.nee_lobes().is_empty());
        for &(t, p) in WOS.iter().chain(&[(89.0, 10.0)]) {
            let wo = dir(t, p);
            let s = b
                .sample(wo, 0.3, Vec2::new(0.2, 0.7))
                .expect("front side samples");
            assert_eq!(s.lobe, Lobe::SpecularReflection);
            assert_eq!(s.lobe.event(), (EventType::Reflect, Scatter::Singular));
            assert_eq!(s.pdf, 1.0);
            assert_eq!(s.eta, 1.0);
            assert!((s.wi - Vec3::new(-wo.x, -wo.y, wo.z)).length() < 1e-6);
            for c in 0..3 {
                let f = fresnel_reference(wo.z as f64, C(eta[c] as f64, k[c] as f64));
                let want = sr[c] as f64 * f;
                assert!(
                    (s.weight[c] as f64 - want).abs() < 1e-4,
                    "eta {eta} k {k} θ {t}: weight {} vs Fresnel {want}",
                    s.weight
                );
            }
            assert_eq!(b.eval(wo, s.wi), Vec3::ZERO);
            assert_eq!(b.pdf(wo, s.wi), 0.0);
            check_energy(
                &b,
                wo,
                eta == Vec3::ZERO && k == Vec3::ONE && sr == Vec3::ONE,
                false,
            );
            check_lobes(&b, wo, &[(EventType::Reflect, Scatter::Singular)]);
        }
        assert!(b.sample(dir(100.0, 0.0), 0.5, Vec2::splat(0.5)).is_none());
    }
}

// ---- dielectric ----

fn dielectric(int_ior: f32, ext_ior: f32, sr: Vec3, st: Vec3) -> Bsdf {
    Bsdf::Dielectric(Dielectric::new(int_ior, ext_ior, sr, st))
}

#[test]
fn dielectric_delta_weights_directions_and_energy() {
    let cases = [
        (1.5046, 1.000277, Vec3::ONE, Vec3::ONE),
        (1.33, 1.0, Vec3::ONE, Vec3::ONE),
        (1.0, 1.5, Vec3::ONE, Vec3::ONE), // int < ext: TIR from outside
        (1.5, 1.0, Vec3::new(0.2, 0.6, 1.0), Vec3::new(0.9, 0.5, 0.1)),
        (1.0, 1.0, Vec3::ONE, Vec3::ONE), // index matched: pure transmission
    ];
    for (int_ior, ext_ior, sr, st) in cases {
        let b = dielectric(int_ior, ext_ior, sr, st);
        let eta = int_ior / ext_ior;
        assert!(b.has_delta_only());
        for &(t, p) in WOS
            .iter()
            .chain(&[(100.0, 30.0), (150.0, 250.0), (179.0, 0.0)])
        {
            let wo = dir(t, p);
            // Relative IOR along the ray and the reference reflectance.
            let eta_it = if wo.z >= 0.0 { eta } else { 1.0 / eta };
            let ci = wo.z.abs() as f64;
            let sin2_t = (1.0 - ci * ci) / (eta_it as f64 * eta_it as f64);
            let f = if sin2_t >= 1.0 {
                1.0
            } else {
                fresnel_reference(ci, C(eta_it as f64, 0.0))
            };
            let mut saw = [false; 2];
            for u_lobe in [0.0, 0.2, 0.5, 0.8, 0.999] {
                let Some(s) = b.sample(wo, u_lobe, Vec2::splat(0.5)) else {
                    panic!("{b:?} wo {wo}: no sample");
                };
                assert!((s.wi.length() - 1.0).abs() < 1e-4);
                match s.lobe {
                    Lobe::SpecularReflection => {
                        saw[0] = true;
                        assert!((s.pdf as f64 - f).abs() < 1e-4, "pdf {} vs F {f}", s.pdf);
                        assert!((s.weight - sr).abs().max_element() < 1e-5);
                        assert!((s.wi - Vec3::new(-wo.x, -wo.y, wo.z)).length() < 1e-6);
                        assert_eq!(s.eta, 1.0);
                    }
                    Lobe::SpecularTransmission => {
                        saw[1] = true;
                        assert!((s.pdf as f64 - (1.0 - f)).abs() < 1e-4);
                        let want = st / (eta_it * eta_it);
                        assert!(
                            (s.weight - want).abs().max_element() < 1e-4,
                            "weight {} vs {want}",
                            s.weight
                        );
                        assert!((s.eta - eta_it).abs() < 1e-6);
                        assert!(s.wi.z * wo.z < 0.0, "opposite side");
                        // Snell: sin θt = sin θi / η, same plane, opposite azimuth.
                        let sin_i = (wo.x * wo.x + wo.y * wo.y).sqrt();
                        let sin_t = (s.wi.x * s.wi.x + s.wi.y * s.wi.y).sqrt();
                        assert!((sin_t * eta_it - sin_i).abs() < 1e-4);
                        assert!(s.wi.x * wo.x + s.wi.y * wo.y <= 1e-6);
                    }
                    other => panic!("unexpected lobe {other:?}"),
                }
                assert_eq!(b.eval(wo, s.wi), Vec3::ZERO);
                assert_eq!(b.pdf(wo, s.wi), 0.0);
            }
            if f > 1e-3 {
                assert!(saw[0], "reflection never chosen for F = {f}");
            }
            if f < 0.999 {
                assert!(saw[1], "transmission never chosen for F = {f}");
            }
            // Energy: weight·pdf sums to R·sr + T·st; lossless (counting both lobes, η² undone).
            let lossless = sr == Vec3::ONE && st == Vec3::ONE;
            check_energy(&b, wo, lossless, true);
            check_lobes(
                &b,
                wo,
                &[
                    (EventType::Reflect, Scatter::Singular),
                    (EventType::Transmit, Scatter::Singular),
                ],
            );
        }
    }
}

// ---- roughconductor ----

fn rough_conductor(d: Distribution, au: f32, av: f32, eta: Vec3, k: Vec3) -> Bsdf {
    Bsdf::RoughConductor(RoughConductor {
        microfacet: Microfacet::new(d, au, av),
        eta,
        k,
        specular_reflectance: Vec3::ONE,
    })
}

const GOLD: (Vec3, Vec3) = (
    Vec3::new(0.143, 0.374, 1.442),
    Vec3::new(3.983, 2.385, 1.603),
);

#[test]
fn roughconductor_chi2_weights_energy_reciprocity_lobes() {
    let mut seed = 1_000;
    for d in [Distribution::Beckmann, Distribution::Ggx] {
        for (au, av, (eta, k)) in [
            (0.2, 0.2, (Vec3::ZERO, Vec3::ONE)),
            (0.5, 0.5, GOLD),
            (0.15, 0.4, GOLD),
        ] {
            let b = rough_conductor(d, au, av, eta, k);
            for &(t, p) in &WOS {
                let wo = dir(t, p);
                seed += 1;
                let pval = chi2_test(&b, wo, 100_000, seed);
                assert!(pval > 1e-4, "{b:?} wo {wo}: chi-square p = {pval}");
                check_energy(&b, wo, false, false);
                check_lobes(&b, wo, &[(EventType::Reflect, Scatter::Glossy)]);
            }
            check_reciprocity(&b);
            assert!(!b.has_delta_only());
            assert_eq!(b.nee_lobes(), &[Lobe::GlossyReflection]);
        }
    }
}

#[test]
fn roughconductor_values() {
    for d in [Distribution::Beckmann, Distribution::Ggx] {
        // A smooth-ish perfect-mirror metal loses little energy at normal incidence
        // (single scattering only), a very rough one more.
        let b = rough_conductor(d, 0.05, 0.05, Vec3::ZERO, Vec3::ONE);
        let (mean, _) = albedo(&b, Vec3::Z, 20_000, 3, false);
        assert!(
            mean.x > 0.97 && mean.x <= 1.0 + 1e-3,
            "{d:?}: albedo {mean}"
        );
        let b = rough_conductor(d, 0.8, 0.8, Vec3::ZERO, Vec3::ONE);
        let (mean, sigma) = albedo(&b, Vec3::Z, 20_000, 3, false);
        // At normal incidence wi = reflect(z, h) stays above the horizon iff θh < 45°, whose
        // probability under D·cos is 1 − exp(−1/α²) (Beckmann), 1/(1 + α²) (GGX); G1 ≤ 1.
        let bound = match d {
            Distribution::Beckmann => 1.0 - (-1.0f32 / 0.64).exp(),
            Distribution::Ggx => 1.0 / 1.64,
        };
        assert!(
            mean.x > 0.6 * bound && mean.x <= bound + 3.0 * sigma.x,
            "{d:?}: albedo {mean} vs bound {bound}"
        );
        // And it equals the quadrature of eval over the hemisphere.
        let (nc, np) = (400, 100);
        let mut q = 0.0f64;
        for i in 0..nc {
            let c = (i as f64 + 0.5) / nc as f64;
            let s = (1.0 - c * c).sqrt();
            for j in 0..np {
                let phi = (j as f64 + 0.5) / np as f64 * 2.0 * PI;
                let wi = Vec3::new((s * phi.cos()) as f32, (s * phi.sin()) as f32, c as f32);
                q += b.eval(Vec3::Z, wi).x as f64;
            }
        }
        let q = q * 2.0 * PI / (nc * np) as f64;
        assert!(
            (mean.x as f64 - q).abs() < 3.0 * sigma.x as f64 + 2e-3,
            "{d:?}: MC albedo {mean} vs quadrature {q}"
        );
        // D is normalized: ∫ D(m) cos θm dω = 1 (midpoint rule in (cos θ, φ)).
        let m = Microfacet::new(d, 0.3, 0.6);
        let (nc, np) = (2_000, 200);
        let mut sum = 0.0f64;
        for i in 0..nc {
            let c = (i as f64 + 0.5) / nc as f64;
            let s = (1.0 - c * c).sqrt();
            for j in 0..np {
                let phi = (j as f64 + 0.5) / np as f64 * 2.0 * PI;
                let h = Vec3::new((s * phi.cos()) as f32, (s * phi.sin()) as f32, c as f32);
                sum += m.d(h) as f64 * c;
            }
        }
        let integral = sum * 2.0 * PI / (nc * np) as f64;
        assert!((integral - 1.0).abs() < 2e-3, "{d:?}: ∫D cos = {integral}");
        // One-sided.
        let b = rough_conductor(d, 0.3, 0.3, GOLD.0, GOLD.1);
        assert!(b.sample(dir(100.0, 0.0), 0.5, Vec2::splat(0.5)).is_none());
        assert_eq!(b.eval(dir(100.0, 0.0), dir(30.0, 0.0)), Vec3::ZERO);
        assert_eq!(b.eval(dir(30.0, 0.0), dir(100.0, 0.0)), Vec3::ZERO);
        // f at the specular configuration: F·D(n)·G/(4 cos²) with D(n) = 1/(π α²).
        let wo = dir(20.0, 0.0);
        let wi = dir(20.0, 180.0);
        let f = b.eval(wo, wi) / wi.z;
        let mf = Microfacet::new(d, 0.3, 0.3);
        let g = mf.g(wi, wo, Vec3::Z) as f64;
        let want = fresnel_reference(wo.z as f64, C(GOLD.0.x as f64, GOLD.1.x as f64)) * g
            / (PI * 0.09 * 4.0 * (wo.z as f64).powi(2));
        assert!(((f.x as f64) - want).abs() < 1e-3 * want, "{f} vs {want}");
    }
}

// ---- roughdielectric ----

fn rough_dielectric(d: Distribution, au: f32, av: f32, int_ior: f32, ext_ior: f32) -> Bsdf {
    Bsdf::RoughDielectric(RoughDielectric::new(
        Microfacet::new(d, au, av),
        int_ior,
        ext_ior,
        Vec3::ONE,
        Vec3::ONE,
    ))
}

#[test]
fn roughdielectric_chi2_weights_energy_reciprocity_lobes() {
    let mut seed = 2_000;
    let wos = [
        (0.0, 0.0),
        (40.0, 45.0),
        (80.0, 200.0),
        (140.0, 120.0),
        (175.0, 30.0),
    ];
    for d in [Distribution::Beckmann, Distribution::Ggx] {
        for (au, av, int_ior, ext_ior) in [
            (0.2, 0.2, 1.5046, 1.000277),
            (0.5, 0.5, 1.33, 1.0),
            (0.15, 0.4, 1.0, 1.5),
        ] {
            let b = rough_dielectric(d, au, av, int_ior, ext_ior);
            for &(t, p) in &wos {
                let wo = dir(t, p);
                seed += 1;
                let pval = chi2_test(&b, wo, 100_000, seed);
                assert!(pval > 1e-4, "{b:?} wo {wo}: chi-square p = {pval}");
                // Radiance-mode 1/η² undone: single scattering loses, never gains.
                check_energy(&b, wo, false, true);
                check_lobes(
                    &b,
                    wo,
                    &[
                        (EventType::Reflect, Scatter::Glossy),
                        (EventType::Transmit, Scatter::Glossy),
                    ],
                );
            }
            check_reciprocity(&b);
            let flipped = rough_dielectric(d, au, av, ext_ior, int_ior);
            check_reciprocity(&flipped);
            assert!(!b.has_delta_only());
            assert_eq!(
                b.nee_lobes(),
                &[Lobe::GlossyReflection, Lobe::GlossyTransmission]
            );
        }
    }
}

#[test]
fn roughdielectric_inside_reflection_is_reciprocal() {
    let b = rough_dielectric(Distribution::Ggx, 0.3, 0.3, 1.5, 1.0);
    let mut rng = Pcg32::new(21);
    for _ in 0..1_000 {
        let a = -square_to_cosine_hemisphere(rng.v2());
        let c = -square_to_cosine_hemisphere(rng.v2());
        if a.z > -1e-3 || c.z > -1e-3 {
            continue;
        }
        let f_ac = b.eval(a, c) / c.z.abs();
        let f_ca = b.eval(c, a) / a.z.abs();
        assert!((f_ac - f_ca).abs().max_element() <= 1e-4 * f_ac.max_element().max(1e-6));
    }
}

#[test]
fn roughdielectric_transmission_scaling_and_limits() {
    for d in [Distribution::Beckmann, Distribution::Ggx] {
        // Radiance-mode transmission is not symmetric; with η_a, η_c the absolute IORs on
        // the sides of a and c, f(a, c)·η_c² = f(c, a)·η_a² (Veach's generalized reciprocity).
        let b = rough_dielectric(d, 0.3, 0.3, 1.5, 1.0);
        let mut rng = Pcg32::new(31);
        for _ in 0..1_000 {
            let a = square_to_cosine_hemisphere(rng.v2());
            let c = -square_to_cosine_hemisphere(rng.v2());
            if a.z < 1e-3 || c.z > -1e-3 {
                continue;
            }
            // a outside (η 1), c inside (η 1.5).
            let f_ac = b.eval(a, c).x / c.z.abs();
            let f_ca = b.eval(c, a).x / a.z.abs();
            let (l, r) = (f_ac * 1.5 * 1.5, f_ca * 1.0);
            assert!((l - r).abs() <= 1e-3 * l.max(r) + 1e-5, "{l} vs {r}");
        }
        // Nearly smooth: the reflection probability approaches the smooth Fresnel term.
        let b = rough_dielectric(d, 0.01, 0.01, 1.5, 1.0);
        let wo = dir(50.0, 0.0);
        let f = fresnel_reference(wo.z as f64, C(1.5, 0.0));
        let mut rng = Pcg32::new(41);
        let n = 20_000;
        let mut refl = 0;
        for _ in 0..n {
            if let Some(s) = b.sample(wo, rng.f32(), rng.v2()) {
                if s.lobe == Lobe::GlossyReflection {
                    refl += 1;
                } else {
                    assert!((s.eta - 1.5).abs() < 1e-6);
                    // Weight ≈ 1/η² (radiance) for a nearly smooth interface.
                    assert!((s.weight.x - 1.0 / 2.25).abs() < 0.05, "{s:?}");
                }
            }
        }
        let p = refl as f64 / n as f64;
        assert!(
            (p - f).abs() < 0.01,
            "{d:?}: reflection fraction {p} vs F {f}"
        );
    }
}

// ---- twosided ----

fn flip_z(w: Vec3) -> Vec3 {
    Vec3::new(w.x, w.y, -w.z)
}

#[test]
fn twosided_mirrors_the_front_side() {
    let inners = [
        diffuse(Vec3::new(0.3, 0.6, 0.9)),
        rough_conductor(Distribution::Ggx, 0.3, 0.3, GOLD.0, GOLD.1),
        rough_conductor(Distribution::Beckmann, 0.2, 0.4, Vec3::ZERO, Vec3::ONE),
        conductor(GOLD.0, GOLD.1, Vec3::ONE),
    ];
    let mut seed = 3_000;
    for inner in inners {
        let b = Bsdf::TwoSided(Box::new(inner.clone()));
        assert_eq!(b.nee_lobes(), inner.nee_lobes());
        assert_eq!(b.has_delta_only(), inner.has_delta_only());
        let allowed: Vec<_> = [
            Lobe::DiffuseReflection,
            Lobe::GlossyReflection,
            Lobe::SpecularReflection,
        ]
        .into_iter()
        .map(Lobe::event)
        .collect();
        for &(t, p) in &[(20.0, 10.0), (70.0, 100.0), (110.0, 200.0), (170.0, 300.0)] {
            let wo = dir(t, p);
            if !b.has_delta_only() {
                seed += 1;
                let pval = chi2_test(&b, wo, 50_000, seed);
                assert!(pval > 1e-4, "{b:?} wo {wo}: chi-square p = {pval}");
            }
            check_energy(&b, wo, false, false);
            check_lobes(&b, wo, &allowed);
            // The back side is the front side mirrored.
            let front = if wo.z < 0.0 { flip_z(wo) } else { wo };
            let mut rng = Pcg32::new(seed);
            for _ in 0..200 {
                let (ul, u) = (rng.f32(), rng.v2());
                let s = b
                    .sample(wo, ul, u)
                    .map(|s| (flip_z(s.wi), s.weight, s.pdf, s.lobe));
                let r = inner.sample(front, ul, u).map(|s| {
                    (
                        if wo.z < 0.0 { s.wi } else { flip_z(s.wi) },
                        s.weight,
                        s.pdf,
                        s.lobe,
                    )
                });
                assert_eq!(s, r);
                let wi = square_to_cosine_hemisphere(rng.v2());
                let wi = if wo.z < 0.0 { flip_z(wi) } else { wi };
                let wi_front = if wo.z < 0.0 { flip_z(wi) } else { wi };
                assert_eq!(b.eval(wo, wi), inner.eval(front, wi_front));
                assert_eq!(b.pdf(wo, wi), inner.pdf(front, wi_front));
                assert!(b.eval(wo, flip_z(wi)) == Vec3::ZERO, "no transmission");
            }
        }
        check_reciprocity(&b);
        // Reciprocity on the back side.
        let mut rng = Pcg32::new(77);
        for _ in 0..500 {
            let x = flip_z(square_to_cosine_hemisphere(rng.v2()));
            let y = flip_z(square_to_cosine_hemisphere(rng.v2()));
            if x.z > -1e-3 || y.z > -1e-3 {
                continue;
            }
            let f_xy = b.eval(x, y) / y.z.abs();
            let f_yx = b.eval(y, x) / x.z.abs();
            assert!((f_xy - f_yx).abs().max_element() <= 1e-4 * f_xy.max_element().max(1e-6));
        }
    }
}

// ---- plastic ----

#[test]
fn diffuse_fresnel_fit_matches_quadrature() {
    for eta in [
        1.33f32,
        1.49,
        1.5046,
        2.0,
        1.0 / 1.33,
        1.0 / 1.49,
        1.0 / 1.5046,
    ] {
        // F_dr(η) = ∫₀¹ F(μ) 2μ dμ, light arriving from the side where the relative IOR is η.
        let n = 20_000;
        let mut q = 0.0f64;
        for i in 0..n {
            let mu = (i as f64 + 0.5) / n as f64;
            q += fresnel_dielectric(mu as f32, eta).r as f64 * 2.0 * mu;
        }
        let q = q / n as f64;
        let fit = fresnel_diffuse_reflectance(eta) as f64;
        assert!(
            (fit - q).abs() < 6e-3 * q.max(0.05),
            "η {eta}: fit {fit} vs {q}"
        );
    }
}

#[test]
fn plastic_chi2_weights_energy_reciprocity_lobes() {
    let cases = [
        (Vec3::ONE, Vec3::ONE, 1.49, 1.000277, false),
        (Vec3::new(0.1, 0.27, 0.36), Vec3::ONE, 1.49, 1.000277, false),
        (Vec3::new(0.8, 0.5, 0.2), Vec3::splat(0.6), 1.9, 1.0, true),
    ];
    let mut seed = 4_000;
    for (dr, sr, int_ior, ext_ior, nonlinear) in cases {
        let b = Bsdf::Plastic(Plastic::new(dr, sr, int_ior, ext_ior, nonlinear));
        assert!(!b.has_delta_only());
        assert_eq!(b.nee_lobes(), &[Lobe::DiffuseReflection]);
        let eta = int_ior / ext_ior;
        for &(t, p) in &WOS {
            let wo = dir(t, p);
            seed += 1;
            let pval = chi2_test(&b, wo, 100_000, seed);
            assert!(pval > 1e-4, "{b:?} wo {wo}: chi-square p = {pval}");
            check_lobes(
                &b,
                wo,
                &[
                    (EventType::Reflect, Scatter::Diffuse),
                    (EventType::Reflect, Scatter::Singular),
                ],
            );
            // White and linear: F + (1 − F)·(1 − F_dr,ext)/(η²(1 − F_dr,int)) = 1 up to the
            // accuracy of the diffuse Fresnel fits (≈ 0.5 %).
            let (mean, sigma) = albedo(&b, wo, 20_000, seed, false);
            let lossless = dr == Vec3::ONE && sr == Vec3::ONE && !nonlinear;
            for c in 0..3 {
                let tol = 3.0 * sigma[c] + 5e-3;
                assert!(mean[c] <= 1.0 + tol, "{b:?} wo {wo}: albedo {mean}");
                if lossless {
                    assert!((mean[c] - 1.0).abs() <= tol, "{b:?} wo {wo}: albedo {mean}");
                }
            }
            // Delta lobe: weight·pdf is the analytic specular_reflectance·F.
            let f = fresnel_reference(wo.z as f64, C(eta as f64, 0.0));
            let mut rng = Pcg32::new(seed);
            let mut saw_delta = false;
            for _ in 0..200 {
                let Some(s) = b.sample(wo, rng.f32(), rng.v2()) else {
                    continue;
                };
                if s.lobe == Lobe::SpecularReflection {
                    saw_delta = true;
                    assert!((s.wi - Vec3::new(-wo.x, -wo.y, wo.z)).length() < 1e-6);
                    let got = s.weight * s.pdf;
                    for c in 0..3 {
                        assert!(
                            ((got[c] as f64) - sr[c] as f64 * f).abs() < 1e-4,
                            "{got} vs F {f}"
                        );
                    }
                }
            }
            assert!(saw_delta, "specular lobe never sampled");
        }
        check_reciprocity(&b);
        assert!(b.sample(dir(100.0, 0.0), 0.5, Vec2::splat(0.5)).is_none());
        assert_eq!(b.eval(dir(100.0, 0.0), dir(20.0, 0.0)), Vec3::ZERO);
    }
}

// ---- roughplastic ----

#[test]
fn roughplastic_chi2_weights_energy_reciprocity_lobes() {
    let cases = [
        (0.1, Vec3::ONE, Vec3::ONE, 1.49, 1.000277, false),
        (
            0.3,
            Vec3::new(0.8, 0.5, 0.2),
            Vec3::splat(0.6),
            1.9,
            1.0,
            true,
        ),
    ];
    let mut seed = 5_000;
    for d in [Distribution::Beckmann, Distribution::Ggx] {
        for (alpha, dr, sr, int_ior, ext_ior, nonlinear) in cases {
            let b = Bsdf::RoughPlastic(RoughPlastic::new(
                Microfacet::new(d, alpha, alpha),
                dr,
                sr,
                int_ior,
                ext_ior,
                nonlinear,
            ));
            assert!(!b.has_delta_only());
            assert_eq!(
                b.nee_lobes(),
                &[Lobe::GlossyReflection, Lobe::DiffuseReflection]
            );
            for &(t, p) in &WOS {
                let wo = dir(t, p);
                seed += 1;
                let pval = chi2_test(&b, wo, 100_000, seed);
                assert!(pval > 1e-4, "{b:?} wo {wo}: chi-square p = {pval}");
                check_lobes(
                    &b,
                    wo,
                    &[
                        (EventType::Reflect, Scatter::Diffuse),
                        (EventType::Reflect, Scatter::Glossy),
                    ],
                );
                // The tables come from a quadrature: allow 0.5 % above 1.
                let (mean, sigma) = albedo(&b, wo, 20_000, seed, false);
                for c in 0..3 {
                    assert!(
                        mean[c] <= 1.0 + 3.0 * sigma[c] + 5e-3,
                        "{b:?} wo {wo}: albedo {mean}"
                    );
                }
                if dr == Vec3::ONE && t < 70.0 {
                    // White: only the coat's single-scattering masking loses energy.
                    assert!(mean.x > 0.9, "{b:?} wo {wo}: albedo {mean}");
                }
            }
            check_reciprocity(&b);
            assert!(b.sample(dir(100.0, 0.0), 0.5, Vec2::splat(0.5)).is_none());
        }
    }
}

#[test]
fn rough_coat_tables_approach_the_smooth_limits() {
    for d in [Distribution::Beckmann, Distribution::Ggx] {
        for eta in [1.49f32, 1.9] {
            let m = Microfacet::new(d, 0.01, 0.01);
            for mu in [0.2f32, 0.5, 0.9, 1.0] {
                let (r, t) = m.dielectric_albedos(mu, eta, 32);
                let f = fresnel_reference(mu as f64, C(eta as f64, 0.0)) as f32;
                assert!(
                    (r - f).abs() < 5e-3 && (t - (1.0 - f)).abs() < 5e-3,
                    "{r} {t} vs F {f}"
                );
            }
            // Rough: energy is lost to masking, never gained.
            let m = Microfacet::new(d, 0.5, 0.5);
            for mu in [0.1f32, 0.5, 1.0] {
                let (r, t) = m.dielectric_albedos(mu, eta, 32);
                assert!(
                    r + t <= 1.0 + 2e-3 && r + t > 0.7,
                    "{d:?} μ {mu}: R {r} T {t}"
                );
            }
            // Internal diffuse reflectance of a nearly smooth coat ≈ the smooth fit.
            let b = RoughPlastic::new(
                Microfacet::new(d, 0.01, 0.01),
                Vec3::splat(0.5),
                Vec3::ONE,
                eta,
                1.0,
                false,
            );
            let smooth = Plastic::new(Vec3::splat(0.5), Vec3::ONE, eta, 1.0, false);
            let (wo, wi) = (dir(30.0, 0.0), dir(50.0, 100.0));
            let (a, c) = (
                b.eval_lobe(Lobe::DiffuseReflection, wo, wi),
                smooth.eval(wo, wi),
            );
            // R_int is the mean over Mitsuba's 64-cosine grid (endpoints included), which
            // resolves the total-internal-reflection edge coarsely: a few percent off the fit.
            assert!(
                (a - c).abs().max_element() < 0.06 * c.max_element(),
                "{d:?} η {eta}: {a} vs {c}"
            );
        }
    }
}

#[test]
fn chi2_harness_rejects_a_wrong_pdf() {
    for d in [Distribution::Beckmann, Distribution::Ggx] {
        let sampler = rough_conductor(d, 0.3, 0.3, Vec3::ZERO, Vec3::ONE);
        let density = rough_conductor(d, 0.33, 0.33, Vec3::ZERO, Vec3::ONE);
        let p = chi2_generic(&sampler, &density, dir(30.0, 0.0), 100_000, 9);
        assert!(p < 1e-4, "{d:?}: wrong pdf accepted, p = {p}");
    }
}

// ---- scene descriptions ----

fn desc(kind: BsdfKind) -> BsdfDesc {
    BsdfDesc {
        id: None,
        label: "m".into(),
        kind,
        at: SrcLoc {
            file: "scene.xml".into(),
            line: 3,
            column: 5,
        },
    }
}

#[test]
fn from_desc_maps_kinds_and_rejects_unsupported() {
    let all = vec![
        desc(BsdfKind::Diffuse {
            reflectance: Vec3::splat(0.5),
        }),
        desc(BsdfKind::Conductor {
            eta: Vec3::ZERO,
            k: Vec3::ONE,
            specular_reflectance: Vec3::ONE,
        }),
        desc(BsdfKind::Dielectric {
            int_ior: 1.5046,
            ext_ior: 1.000277,
            specular_reflectance: Vec3::ONE,
            specular_transmittance: Vec3::ONE,
        }),
        desc(BsdfKind::TwoSided { inner: 0 }),
        desc(BsdfKind::RoughConductor {
            alpha_u: 0.1,
            alpha_v: 0.2,
            distribution: Distribution::Ggx,
            eta: Vec3::ZERO,
            k: Vec3::ONE,
            specular_reflectance: Vec3::ONE,
        }),
    ];
    assert_eq!(
        Bsdf::from_desc(4, &all),
        Ok(Bsdf::RoughConductor(RoughConductor {
            microfacet: Microfacet::new(Distribution::Ggx, 0.1, 0.2),
            eta: Vec3::ZERO,
            k: Vec3::ONE,
            specular_reflectance: Vec3::ONE,
        }))
    );
    assert_eq!(Bsdf::from_desc(0, &all), Ok(diffuse(Vec3::splat(0.5))));
    assert_eq!(
        Bsdf::from_desc(1, &all),
        Ok(conductor(Vec3::ZERO, Vec3::ONE, Vec3::ONE))
    );
    match Bsdf::from_desc(2, &all) {
        Ok(Bsdf::Dielectric(d)) => assert!((d.eta - 1.5046 / 1.000277).abs() < 1e-6),
        other => panic!("{other:?}"),
    }
    assert_eq!(
        Bsdf::from_desc(3, &all),
        Ok(Bsdf::TwoSided(Box::new(diffuse(Vec3::splat(0.5)))))
    );
    let mut all = all;
    all.push(desc(BsdfKind::TwoSided { inner: 2 }));
    all.push(desc(BsdfKind::RoughPlastic {
        alpha: 0.1,
        distribution: Distribution::Beckmann,
        diffuse_reflectance: Vec3::splat(0.5),
        specular_reflectance: Vec3::ONE,
        int_ior: 1.49,
        ext_ior: 1.000277,
        nonlinear: false,
    }));
    let err = Bsdf::from_desc(5, &all).unwrap_err();
    // The text leaves the location to the scene error that wraps it; the error carries it.
    assert_eq!(
        err.to_string(),
        "bsdf \"m\": twosided around a transmissive or twosided bsdf (as in Mitsuba) is not supported by the path tracer"
    );
    assert_eq!(err.at.to_string(), "scene.xml:3:5");
    match Bsdf::from_desc(6, &all) {
        Ok(Bsdf::RoughPlastic(b)) => {
            assert_eq!(
                b.microfacet,
                Microfacet::new(Distribution::Beckmann, 0.1, 0.1)
            );
            assert!((b.eta - 1.49 / 1.000277).abs() < 1e-6);
        }
        other => panic!("{other:?}"),
    }
    all.push(desc(BsdfKind::Plastic {
        diffuse_reflectance: Vec3::splat(0.5),
        specular_reflectance: Vec3::ONE,
        int_ior: 1.49,
        ext_ior: 1.000277,
        nonlinear: false,
    }));
    assert!(matches!(Bsdf::from_desc(7, &all), Ok(Bsdf::Plastic(_))));
}

// ---- the doc snippets load ----

fn xml_snippets(source: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur: Option<String> = None;
    for line in source.lines() {
        let Some(doc) = line.strip_prefix("//!") else {
            continue;
        };
        let doc = doc.trim();
        match (&mut cur, doc) {
            (None, "```xml") => cur = Some(String::new()),
            (Some(s), "```") => {
                out.push(std::mem::take(s));
                cur = None;
            }
            (Some(s), text) => s.push_str(text),
            _ => {}
        }
    }
    out
}

#[test]
fn every_doc_snippet_loads() {
    let files = [
        ("diffuse", include_str!("diffuse.rs")),
        ("conductor", include_str!("conductor.rs")),
        ("dielectric", include_str!("dielectric.rs")),
        ("roughconductor", include_str!("roughconductor.rs")),
        ("roughdielectric", include_str!("roughdielectric.rs")),
        ("twosided", include_str!("twosided.rs")),
        ("plastic", include_str!("plastic.rs")),
        ("roughplastic", include_str!("roughplastic.rs")),
    ];
    let dir = std::env::temp_dir().join(format!("pathlog-bsdf-snippets-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, source) in files {
        let snippets = xml_snippets(source);
        assert_eq!(snippets.len(), 1, "{name}: one xml snippet");
        let path = dir.join(format!("{name}.xml"));
        std::fs::write(
            &path,
            format!(
                "<scene version=\"3.0.0\"><sensor type=\"perspective\"/>{}</scene>",
                snippets[0]
            ),
        )
        .unwrap();
        let scene =
            crate::trace::scene::load_scene(&path, &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(!scene.bsdfs.is_empty());
        let last = scene.bsdfs.len() - 1;
        let b = Bsdf::from_desc(last, &scene.bsdfs).unwrap_or_else(|e| panic!("{name}: {e}"));
        let tag = format!("{b:?}").to_lowercase();
        assert!(tag.starts_with(name), "{name}: {tag}");
        let _ = b.sample(dir_up(), 0.5, Vec2::splat(0.5));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn dir_up() -> Vec3 {
    dir(30.0, 20.0)
}

#[test]
fn beckmann_exact_masking_matches_the_erf_form() {
    // Λ(a) = (erf(a) − 1)/2 + e^(−a²)/(2a√π); at a = 1: Λ = 0.025127, G1 = 0.975490.
    let m = Microfacet::new(Distribution::Beckmann, 1.0, 1.0);
    let v = dir(45.0, 0.0); // tan θ = 1, so a = 1/(α tan θ) = 1
    let g = m.g1_exact(v, Vec3::Z);
    assert!((g - 0.975_490).abs() < 2e-6, "{g}");
    // The rational approximation is within 0.35 % of it, not equal to it.
    let ga = m.g1(v, Vec3::Z);
    assert!(ga != g && ((ga - g) / g).abs() < 3.5e-3, "{ga} vs {g}");
    // GGX's G1 is exact already.
    let m = Microfacet::new(Distribution::Ggx, 0.7, 0.7);
    assert_eq!(m.g1_exact(v, Vec3::Z), m.g1(v, Vec3::Z));
}

/// Mitsuba's rough-coat tables (`eval_reflectance` / `eval_transmittance`) integrate over the
/// exactly sampled visible normals of `wo` with weight F·G1(out): the masking of `wo` is the
/// exact one (erf-based for Beckmann), that of the outgoing direction the rational
/// approximation. With the approximation for both, a Beckmann α 0.6 diamond roughplastic's
/// diffuse base rendered 0.15 % brighter than Mitsuba 3.9.1's (9σ).
#[test]
fn rough_coat_tables_use_the_exact_masking_of_the_incident_direction() {
    let m = Microfacet::new(Distribution::Beckmann, 0.6, 0.6);
    for (mu, eta) in [(0.3f32, 2.419f32), (0.6, 1.0 / 1.49), (0.9, 1.49)] {
        let wo = Vec3::new((1.0 - mu * mu).sqrt(), 0.0, mu);
        // Reference: a fine midpoint grid over the microfacet normal's hemisphere.
        let (nt, np) = (1500usize, 600usize);
        let (mut r, mut t) = (0.0f64, 0.0f64);
        for i in 0..nt {
            let th = (i as f64 + 0.5) / nt as f64 * PI / 2.0;
            for j in 0..np {
                let ph = (j as f64 + 0.5) / np as f64 * 2.0 * PI;
                let h = Vec3::new(
                    (th.sin() * ph.cos()) as f32,
                    (th.sin() * ph.sin()) as f32,
                    th.cos() as f32,
                );
                let wo_h = wo.dot(h);
                if wo_h <= 0.0 {
                    continue;
                }
                let dw = th.sin() * (PI / 2.0 / nt as f64) * (2.0 * PI / np as f64);
                let fr = fresnel_dielectric(wo_h, eta);
                let base = m.d(h) as f64 * m.g1_exact(wo, h) as f64 * wo_h as f64 / mu as f64 * dw;
                let wr = 2.0 * wo_h * h - wo;
                r += fr.r as f64 * m.g1(wr, h) as f64 * base;
                if fr.r < 1.0 {
                    let wt = h * (wo_h * fr.eta_ti + fr.cos_theta_t) - wo * fr.eta_ti;
                    t += (1.0 - fr.r) as f64 * m.g1(wt, h) as f64 * base;
                }
            }
        }
        let (tr, tt) = m.dielectric_albedos(mu, eta, 128);
        assert!(
            ((tr as f64 - r) / r).abs() < 5e-4 && ((tt as f64 - t) / t).abs() < 5e-4,
            "μ {mu} η {eta}: table ({tr}, {tt}), reference ({r}, {t})"
        );
    }
}
