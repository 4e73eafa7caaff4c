//! A tiny deterministic pseudo-random number generator (SplitMix64).
//!
//! Robust fitting, the simulator's noise and the tests' and benchmarks' data must be
//! reproducible for a given seed across platforms and crate versions, so the generator is
//! written out here, once, instead of depending on `rand`. SplitMix64 (Steele, Lea & Flood 2014) passes BigCrush, has a
//! 64-bit state and a period of 2^64, which is ample for sampling.
//!
//! Recurrence: `s += 0x9E3779B97F4A7C15`, output `z = mix(s)` with
//! `z = (z ^ z>>30)·0xBF58476D1CE4E5B9; z = (z ^ z>>27)·0x94D049BB133111EB; z ^ z>>31`.

/// Golden-ratio increment of SplitMix64 (Weyl sequence step).
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;
/// First multiplier of the SplitMix64 output mix.
const MIX_MUL_1: u64 = 0xBF58_476D_1CE4_E5B9;
/// Second multiplier of the SplitMix64 output mix.
const MIX_MUL_2: u64 = 0x94D0_49BB_1331_11EB;
/// Number of mantissa bits of an f64 (including the implicit bit).
const F64_MANTISSA_BITS: u32 = 53;

/// SplitMix64 generator. Cheap to clone; equal seeds give equal streams.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// Creates a generator from a seed (any value, including 0, is fine).
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// Next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(MIX_MUL_1);
        z = (z ^ (z >> 27)).wrapping_mul(MIX_MUL_2);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 53 bits of resolution.
    pub fn next_f64(&mut self) -> f64 {
        let scale = 1.0 / (1u64 << F64_MANTISSA_BITS) as f64;
        (self.next_u64() >> (64 - F64_MANTISSA_BITS)) as f64 * scale
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Unbiased uniform integer in `0..n` (Lemire's multiply-and-reject).
    /// Returns 0 when `n == 0` so that callers never see a panic.
    pub fn below(&mut self, n: usize) -> usize {
        if n <= 1 {
            return 0;
        }
        let n64 = n as u64;
        let mut m = u128::from(self.next_u64()) * u128::from(n64);
        // Rejecting the low-word values below 2^64 mod n removes the modulo bias.
        if (m as u64) < n64 {
            let threshold = n64.wrapping_neg() % n64;
            while (m as u64) < threshold {
                m = u128::from(self.next_u64()) * u128::from(n64);
            }
        }
        (m >> 64) as usize
    }

    /// Standard normal deviate by the Box–Muller transform:
    /// `sqrt(-2 ln u1) · cos(2π u2)` with `u1 ∈ (0, 1]`, `u2 ∈ [0, 1)`.
    pub fn gaussian(&mut self) -> f64 {
        // 1 - [0,1) lies in (0,1], so the logarithm is always finite.
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_different_seed_differs() {
        let mut a = SplitMix64::new(42);
        let mut b = SplitMix64::new(42);
        let mut c = SplitMix64::new(43);
        let va: Vec<u64> = (0..16).map(|_| a.next_u64()).collect();
        let vb: Vec<u64> = (0..16).map(|_| b.next_u64()).collect();
        let vc: Vec<u64> = (0..16).map(|_| c.next_u64()).collect();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
    }

    #[test]
    fn known_first_output_for_seed_zero() {
        // Reference value of SplitMix64 seeded with 0 (from the published C code).
        assert_eq!(SplitMix64::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn below_stays_in_range_and_covers_it() {
        let mut r = SplitMix64::new(7);
        let mut seen = [false; 5];
        for _ in 0..1000 {
            let k = r.below(5);
            assert!(k < 5);
            seen[k] = true;
        }
        assert!(seen.iter().all(|&s| s));
        assert_eq!(r.below(0), 0);
        assert_eq!(r.below(1), 0);
    }

    #[test]
    fn gaussian_moments() {
        // 20 000 samples: the standard error of the mean is 0.007 and of the
        // variance about 0.01, so 0.03 / 0.05 bounds are > 4 sigma.
        let mut r = SplitMix64::new(1);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| r.gaussian()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
        assert!(xs.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn unit_interval() {
        let mut r = SplitMix64::new(9);
        for _ in 0..1000 {
            let u = r.next_f64();
            assert!((0.0..1.0).contains(&u));
        }
    }
}
