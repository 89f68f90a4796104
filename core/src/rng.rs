//! `Rng`: the project's own seeded pseudo-random generator (xoshiro256**) with uniform, standard
//! normal and exponential draws.
//!
//! Owning the generator (rather than depending on `rand`) pins the bit stream: the same seed gives the
//! same samples in every build, on every dependency upgrade, in one process or many. That is what the
//! replay tests and the per-trial Monte Carlo seeds rely on.

use crate::math;

/// xoshiro256** (Blackman & Vigna), seeded through SplitMix64 so that any `u64` seed is usable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator whose whole stream is determined by `seed`.
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut sm = seed;
        let mut next = || {
            sm = sm.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = sm;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
        }
    }

    /// An independent stream for a sub-task (a trial, a process), derived from `seed` and `index`.
    /// It never equals `seed_from_u64(seed)` itself, and different indices give different streams.
    pub fn derive(seed: u64, index: u64) -> Self {
        let mut base = Self::seed_from_u64(seed);
        let salt = base.next_u64();
        Self::seed_from_u64(salt ^ (index.wrapping_add(1)).wrapping_mul(0xD1B5_4A32_D192_ED03))
    }

    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in (0, 1]: safe to take the logarithm of.
    pub fn uniform_open0(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n). `n` must be positive.
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0);
        // Lemire's multiply-shift; the tiny bias (< n / 2^64) is irrelevant for sampling.
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }

    /// One standard normal draw (Marsaglia's polar method; rejection keeps it exact).
    pub fn standard_normal(&mut self) -> f64 {
        loop {
            let a = 2.0 * self.uniform() - 1.0;
            let b = 2.0 * self.uniform() - 1.0;
            let s = a * a + b * b;
            if s > 0.0 && s < 1.0 {
                return a * (-2.0 * math::ln(s) / s).sqrt();
            }
        }
    }

    /// One draw of Exp(1).
    pub fn exponential(&mut self) -> f64 {
        -math::ln(self.uniform_open0())
    }

    /// One draw of Gamma(shape, 1) for `shape ≥ 1` (Marsaglia and Tsang, 2000: exact by
    /// rejection).
    pub fn gamma(&mut self, shape: f64) -> f64 {
        debug_assert!(shape >= 1.0);
        let d = shape - 1.0 / 3.0;
        let c = 1.0 / (9.0 * d).sqrt();
        loop {
            let x = self.standard_normal();
            let v = 1.0 + c * x;
            if v <= 0.0 {
                continue;
            }
            let v = v * v * v;
            let u = self.uniform_open0();
            if math::ln(u) < 0.5 * x * x + d - d * v + d * math::ln(v) {
                return d * v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_different_seeds_differ() {
        let mut a = Rng::seed_from_u64(7);
        let mut b = Rng::seed_from_u64(7);
        let mut c = Rng::seed_from_u64(8);
        let xs: Vec<u64> = (0..16).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..16).map(|_| b.next_u64()).collect();
        let zs: Vec<u64> = (0..16).map(|_| c.next_u64()).collect();
        assert_eq!(xs, ys);
        assert_ne!(xs, zs);
    }

    #[test]
    fn derived_streams_differ_from_the_base_and_each_other() {
        let base: Vec<u64> = {
            let mut r = Rng::seed_from_u64(5);
            (0..4).map(|_| r.next_u64()).collect()
        };
        let mut firsts = std::collections::BTreeSet::new();
        for i in 0..100 {
            let mut r = Rng::derive(5, i);
            let s: Vec<u64> = (0..4).map(|_| r.next_u64()).collect();
            assert_ne!(s, base);
            firsts.insert(s[0]);
        }
        assert_eq!(firsts.len(), 100);
    }

    #[test]
    fn stream_is_pinned() {
        // A change of algorithm would silently change every recorded run: pin the first outputs.
        let mut r = Rng::seed_from_u64(0);
        let first: Vec<u64> = (0..3).map(|_| r.next_u64()).collect();
        assert_eq!(
            first,
            vec![
                11091344671253066420,
                13793997310169335082,
                1900383378846508768
            ]
        );
    }

    #[test]
    fn moments_of_draws() {
        let mut r = Rng::seed_from_u64(42);
        let n = 200_000;
        let (mut su, mut sn, mut sn2, mut se) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            su += r.uniform();
            let z = r.standard_normal();
            sn += z;
            sn2 += z * z;
            se += r.exponential();
        }
        let n = n as f64;
        assert!((su / n - 0.5).abs() < 0.005);
        assert!((sn / n).abs() < 0.01);
        assert!((sn2 / n - 1.0).abs() < 0.02);
        assert!((se / n - 1.0).abs() < 0.01);
    }
}
