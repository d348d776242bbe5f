//! Helpers shared by the benchmarks (deterministic pseudo-random numbers).

/// A 64-bit finaliser (MurmurHash3's fmix64): well-mixed bits from any key.
pub fn hash(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51_afd7_ed55_8ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    x ^ (x >> 33)
}

/// A uniform number in [0, 1) from `x`.
pub fn unit(x: u64) -> f32 {
    (hash(x) >> 40) as f32 / (1u64 << 24) as f32
}
