//! Deterministic, low-discrepancy random numbers keyed by (seed, pixel, sample index).
//!
//! Every number a sample uses is a pure function of the render seed, the pixel, the sample
//! index and the dimension, so rendering the samples `[a, b)` of a pixel gives exactly that
//! slice of a full render, whatever the thread count or tile order.
//!
//! The points are Owen-scrambled (0,2)-sequences: dimensions are consumed in pairs (and
//! singles), each drawn from the first two dimensions of the Sobol sequence — van der Corput
//! and the Sobol second dimension — with the sample index shuffled and the result scrambled by
//! hash-based nested uniform (Owen) scrambling, seeded per (seed, pixel, dimension). This is the
//! construction of B. Burley, "Practical Hash-based Owen Scrambling", JCGT 9(4), 2020: any
//! aligned power-of-two run of sample indices of one pixel is a (0,m,2)-net in every pair of
//! dimensions, and different dimensions and pixels are decorrelated.

/// SplitMix64 finaliser: a good 64-bit mixing function.
#[inline]
fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The Laine–Karras style permutation with Burley's constants: each output bit depends only
/// on the input bits at or below it.
#[inline]
fn lk_permute(mut x: u32, seed: u32) -> u32 {
    x ^= x.wrapping_mul(0x3d20_adea);
    x = x.wrapping_add(seed);
    x = x.wrapping_mul((seed >> 16) | 1);
    x ^= x.wrapping_mul(0x0552_6c56);
    x ^= x.wrapping_mul(0x53a2_2864);
    x
}

/// Nested uniform (Owen) scrambling of a base-2 fraction in 0.32 fixed point: each bit is
/// flipped by a hash of the bits above it.
#[cfg(test)]
fn owen_scramble(x: u32, seed: u32) -> u32 {
    lk_permute(x.reverse_bits(), seed).reverse_bits()
}

/// Sobol dimension 0 (van der Corput) in 0.32 fixed point.
#[cfg(test)]
fn sobol0(i: u32) -> u32 {
    i.reverse_bits()
}

/// Sobol dimension 1 in 0.32 fixed point, bit by bit (direction numbers
/// v_k = v_{k-1} ^ (v_{k-1} >> 1)).
const fn sobol1_slow(mut i: u32) -> u32 {
    let mut v = 1u32 << 31;
    let mut r = 0u32;
    while i != 0 {
        if i & 1 != 0 {
            r ^= v;
        }
        i >>= 1;
        v ^= v >> 1;
    }
    r
}

/// The generator is linear over GF(2): the XOR of the images of each byte of the index.
#[cfg(test)]
const SOBOL1_TABLES: [[u32; 256]; 4] = {
    let mut t = [[0u32; 256]; 4];
    let mut b = 0;
    while b < 4 {
        let mut v = 0;
        while v < 256 {
            t[b][v] = sobol1_slow((v as u32) << (8 * b));
            v += 1;
        }
        b += 1;
    }
    t
};

/// Sobol dimension 1 in 0.32 fixed point.
#[cfg(test)]
fn sobol1(i: u32) -> u32 {
    let t = &SOBOL1_TABLES;
    t[0][(i & 255) as usize]
        ^ t[1][((i >> 8) & 255) as usize]
        ^ t[2][((i >> 16) & 255) as usize]
        ^ t[3][(i >> 24) as usize]
}

/// `sobol1` seen through bit reversal on both sides, `r ↦ rev(sobol1(rev(r)))`: linear over
/// GF(2) too (reversal permutes bits), so also the XOR of per-byte images.
const SOBOL1_REV_TABLES: [[u32; 256]; 4] = {
    let mut t = [[0u32; 256]; 4];
    let mut b = 0;
    while b < 4 {
        let mut v = 0;
        while v < 256 {
            t[b][v] = sobol1_slow(((v as u32) << (8 * b)).reverse_bits()).reverse_bits();
            v += 1;
        }
        b += 1;
    }
    t
};

/// `rev(sobol1(rev(r)))`.
#[inline]
fn sobol1_rev(r: u32) -> u32 {
    let t = &SOBOL1_REV_TABLES;
    t[0][(r & 255) as usize]
        ^ t[1][((r >> 8) & 255) as usize]
        ^ t[2][((r >> 16) & 255) as usize]
        ^ t[3][(r >> 24) as usize]
}

/// 0.32 fixed point to a float in [0, 1).
#[inline]
fn to_unit(x: u32) -> f32 {
    // 24 bits so that the result is exactly representable and below 1.
    (x >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
}

/// The key of pixel `pixel` of render `seed`, from which every dimension's seeds are hashed.
#[inline]
fn pixel_key(seed: u64, pixel: u32) -> u64 {
    mix64(seed ^ mix64(u64::from(pixel).wrapping_add(0x5851_F42D_4C95_7F2D)))
}

/// The scrambling seeds (shuffle, first, second) of dimension `dim` under `key`.
#[inline]
fn dim_seeds(key: u64, dim: u32) -> [u32; 3] {
    let h = mix64(key ^ u64::from(dim).wrapping_mul(0xD6E8_FEB8_6659_FD93));
    let h2 = mix64(h);
    [h as u32, (h >> 32) as u32, h2 as u32]
}

/// The per-dimension seeds of one pixel's first dimensions. They do not depend on the sample
/// index, so a pixel's samples share them ([`Sampler::with_seeds`]) instead of hashing them
/// again; dimensions beyond those cached are hashed as they are drawn.
#[derive(Debug, Clone, Default)]
pub struct PixelSeeds {
    key: u64,
    seeds: Vec<[u32; 3]>,
}

impl PixelSeeds {
    /// Makes these the seeds of pixel `pixel` of render `seed`, `dims` dimensions cached
    /// (reusing the allocation).
    pub fn fill(&mut self, seed: u64, pixel: u32, dims: u32) {
        self.key = pixel_key(seed, pixel);
        self.seeds.clear();
        self.seeds.extend((0..dims).map(|d| dim_seeds(self.key, d)));
    }
}

/// The random numbers of one sample of one pixel.
#[derive(Debug, Clone)]
pub struct Sampler<'a> {
    key: u64,
    /// Seeds of the first dimensions, if cached.
    seeds: &'a [[u32; 3]],
    /// The sample index, bit-reversed (the form the scrambling works on).
    index_rev: u32,
    dim: u32,
}

impl Sampler<'static> {
    /// The sampler of sample `index` of pixel `pixel` (row-major id) for render `seed`.
    pub fn new(seed: u64, pixel: u32, index: u32) -> Sampler<'static> {
        Sampler {
            key: pixel_key(seed, pixel),
            seeds: &[],
            index_rev: index.reverse_bits(),
            dim: 0,
        }
    }
}

impl<'a> Sampler<'a> {
    /// The same numbers as [`Sampler::new`] for the pixel of `seeds`, sample `index`.
    pub fn with_seeds(seeds: &'a PixelSeeds, index: u32) -> Sampler<'a> {
        Sampler {
            key: seeds.key,
            seeds: &seeds.seeds,
            index_rev: index.reverse_bits(),
            dim: 0,
        }
    }

    #[inline]
    fn dim_seeds(&mut self) -> (u32, u32, u32) {
        let [a, b, c] = match self.seeds.get(self.dim as usize) {
            Some(&s) => s,
            None => dim_seeds(self.key, self.dim),
        };
        self.dim += 1;
        (a, b, c)
    }

    // With `i = owen_scramble(index, shuffle)` the shuffled index, the points are
    // `owen_scramble(sobol0(i), s0)` and `owen_scramble(sobol1(i), s1)` (see `reference`
    // in the tests). As `sobol0` is bit reversal and `owen_scramble(x, s)` is
    // `rev(lk_permute(rev(x), s))`, the reversals pair up and cancel:
    //   r = rev(i) = lk_permute(rev(index), shuffle),
    //   x = rev(lk_permute(i, s0)),  y = rev(lk_permute(sobol1_rev(r), s1)).

    /// The next number in [0, 1).
    #[inline]
    pub fn next_1d(&mut self) -> f32 {
        let (shuffle, s0, _) = self.dim_seeds();
        let r = lk_permute(self.index_rev, shuffle);
        to_unit(lk_permute(r.reverse_bits(), s0).reverse_bits())
    }

    /// The next pair of numbers in [0, 1)², stratified together.
    #[inline]
    pub fn next_2d(&mut self) -> (f32, f32) {
        let (shuffle, s0, s1) = self.dim_seeds();
        let r = lk_permute(self.index_rev, shuffle);
        (
            to_unit(lk_permute(r.reverse_bits(), s0).reverse_bits()),
            to_unit(lk_permute(sobol1_rev(r), s1).reverse_bits()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_in_range() {
        let mut a = Sampler::new(7, 123, 45);
        let mut b = Sampler::new(7, 123, 45);
        for _ in 0..100 {
            let x = a.next_1d();
            assert_eq!(x, b.next_1d());
            assert!((0.0..1.0).contains(&x));
            let (u, v) = a.next_2d();
            assert_eq!((u, v), b.next_2d());
            assert!((0.0..1.0).contains(&u) && (0.0..1.0).contains(&v));
        }
        assert_ne!(
            Sampler::new(8, 123, 45).next_1d(),
            Sampler::new(7, 123, 45).next_1d()
        );
        assert_ne!(
            Sampler::new(7, 124, 45).next_1d(),
            Sampler::new(7, 123, 45).next_1d()
        );
    }

    /// The sampler's numbers by the construction's definition, reversals and all.
    fn reference(seed: u64, pixel: u32, index: u32, dims: u32) -> Vec<(f32, f32, f32)> {
        let mut s = Sampler::new(seed, pixel, index);
        (0..dims)
            .map(|_| {
                let (shuffle, s0, s1) = s.dim_seeds();
                let i = owen_scramble(index, shuffle);
                (
                    to_unit(owen_scramble(sobol0(i), s0)),
                    to_unit(owen_scramble(sobol0(i), s0)),
                    to_unit(owen_scramble(sobol1(i), s1)),
                )
            })
            .collect()
    }

    #[test]
    fn cached_seeds_give_the_same_numbers() {
        let mut seeds = PixelSeeds::default();
        for dims in [0, 3, 64] {
            seeds.fill(5, 77, dims);
            for index in [0, 1, 17, 1000] {
                let mut a = Sampler::new(5, 77, index);
                let mut b = Sampler::with_seeds(&seeds, index);
                for _ in 0..50 {
                    assert_eq!(a.next_1d(), b.next_1d());
                    assert_eq!(a.next_2d(), b.next_2d());
                }
            }
        }
    }

    #[test]
    fn fast_path_equals_the_definition() {
        for (seed, pixel, index) in [(0, 0, 0), (7, 123, 45), (u64::MAX, 99_999, 1 << 20)] {
            for index in [index, index + 1, index + 63, u32::MAX - index] {
                let want = reference(seed, pixel, index, 16);
                let mut s = Sampler::new(seed, pixel, index);
                for (k, &(x1, x2, y2)) in want.iter().enumerate() {
                    if k % 2 == 0 {
                        assert_eq!(s.next_1d(), x1, "dim {k}");
                    } else {
                        assert_eq!(s.next_2d(), (x2, y2), "dim {k}");
                    }
                }
            }
        }
    }

    #[test]
    fn sobol1_rev_is_sobol1_under_reversal() {
        let mut x = 0x8765_4321u32;
        for _ in 0..10_000 {
            x = x.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
            assert_eq!(sobol1_rev(x), sobol1(x.reverse_bits()).reverse_bits());
        }
    }

    #[test]
    fn sobol1_table_matches_bitwise() {
        let mut x = 0x1234_5678u32;
        for _ in 0..10_000 {
            x = x.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
            assert_eq!(sobol1(x), sobol1_slow(x));
        }
    }

    #[test]
    fn sobol1_first_points() {
        // The second Sobol dimension (direction numbers 1/2, 3/4, 5/8, ...).
        let want = [0.0, 0.5, 0.75, 0.25, 0.625, 0.125, 0.375, 0.875];
        for (i, w) in want.iter().enumerate() {
            assert_eq!(sobol1(i as u32) as f64 / 2f64.powi(32), *w, "point {i}");
        }
    }

    /// A power-of-two run of samples is a (0,m,2)-net: every elementary interval of area
    /// 1/n holds exactly one point, for every shape of interval.
    #[test]
    fn aligned_runs_are_nets() {
        for pixel in [0u32, 17, 999] {
            let m = 6;
            let n = 1u32 << m;
            for dim in 0..4 {
                let pts: Vec<(f32, f32)> = (0..n)
                    .map(|i| {
                        let mut s = Sampler::new(3, pixel, i);
                        for _ in 0..dim {
                            s.next_2d();
                        }
                        s.next_2d()
                    })
                    .collect();
                for bx in 0..=m {
                    let by = m - bx;
                    let mut seen = vec![false; n as usize];
                    for &(u, v) in &pts {
                        let cx = (u * (1u32 << bx) as f32) as u32;
                        let cy = (v * (1u32 << by) as f32) as u32;
                        let cell = (cy << bx | cx) as usize;
                        assert!(!seen[cell], "pixel {pixel} dim {dim}: cell {bx}x{by} twice");
                        seen[cell] = true;
                    }
                }
            }
        }
    }

    #[test]
    fn one_d_runs_are_stratified_and_mean_is_half() {
        let n = 256u32;
        let mut seen = vec![false; n as usize];
        for i in 0..n {
            let mut s = Sampler::new(11, 5, i);
            s.next_2d();
            let x = s.next_1d();
            let cell = (x * n as f32) as usize;
            assert!(!seen[cell]);
            seen[cell] = true;
        }
        // Different pixels give different (decorrelated) first numbers: their mean is ~1/2.
        let mean: f64 = (0..10_000)
            .map(|p| f64::from(Sampler::new(1, p, 0).next_1d()))
            .sum::<f64>()
            / 10_000.0;
        assert!((mean - 0.5).abs() < 0.01, "mean {mean}");
    }
}
