//! Elementary functions that give the same bits on every host: what the stack computes with
//! instead of `f64::sin` and the like (a lint refuses those, `clippy.toml`).
//!
//! `f64::sin`, `exp`, `ln`, `powf`, … call the platform's C library, and glibc picks one of
//! several builds of each at run time by CPU (`__sincos_fma`, `__sincos_sse2`, …) that differ in
//! the last bit on some arguments: the same plan, run with glibc told to ignore FMA
//! (`GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA,-AVX2`, as on a CPU without them), came out different
//! (`tests/tests/host_independence.rs`). Other C libraries and versions differ again. These are
//! the `libm` crate's, a Rust port of musl's: no CPU dispatch (its only hardware paths, `sqrt` and
//! `fma`, are exactly rounded whichever of their paths runs), and Rust never fuses a multiply and an
//! add unasked, so one build gives one result on every host with SSE2 or NEON (every x86-64 and
//! aarch64; 32-bit x86 without SSE2 gets x87 code for `exp`). Their error is under one unit in the
//! last place, as glibc's; `sincos` was also about 1.3× faster than glibc's here (BENCHMARKS.md).
//!
//! `sqrt`, `abs`, `floor` and the like are exactly rounded by IEEE 754 and stay `f64`'s.

/// `sin x`.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

/// `cos x`.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// `(sin x, cos x)`, evaluated together.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// `tan x`.
#[inline]
pub fn tan(x: f64) -> f64 {
    libm::tan(x)
}

/// `atan x`, in (−π/2, π/2).
#[inline]
pub fn atan(x: f64) -> f64 {
    libm::atan(x)
}

/// The angle of the point `(x, y)`, `atan2(y, x)` in (−π, π] (`f64::atan2`'s argument order:
/// `y` first).
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

/// `acos x`, in [0, π].
#[inline]
pub fn acos(x: f64) -> f64 {
    libm::acos(x)
}

/// `eˣ`.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}

/// The natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

/// `xʸ`.
#[inline]
pub fn powf(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}

/// The complementary error function `1 − erf x`, accurate in the far tail (the Gaussian risk
/// bounds).
#[inline]
pub fn erfc(x: f64) -> f64 {
    libm::erfc(x)
}

/// `√(x² + y²)` without overflow or underflow in between.
#[inline]
pub fn hypot(x: f64, y: f64) -> f64 {
    libm::hypot(x, y)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against `f64`'s (the platform's) on a sweep: the same functions, within a unit or two in
    /// the last place, so nothing here swapped an argument or a function.
    #[test]
    #[allow(clippy::disallowed_methods)]
    fn they_are_the_functions_they_name() {
        let ulps = |a: f64, b: f64| {
            if a == b {
                0.0
            } else {
                (a - b).abs() / (f64::EPSILON * a.abs().max(b.abs()).max(f64::MIN_POSITIVE))
            }
        };
        for i in 0..20_000 {
            let x = (i as f64 - 10_000.0) * 1.37e-3 * (1.0 + (i % 7) as f64);
            let (s, c) = sin_cos(x);
            assert!(
                ulps(s, x.sin()) <= 2.0 && ulps(sin(x), x.sin()) <= 2.0,
                "sin {x}"
            );
            assert!(
                ulps(c, x.cos()) <= 2.0 && ulps(cos(x), x.cos()) <= 2.0,
                "cos {x}"
            );
            assert!(ulps(tan(x), x.tan()) <= 2.0, "tan {x}");
            assert!(ulps(atan(x), x.atan()) <= 2.0, "atan {x}");
            let y = 0.7 - x * 0.3;
            assert!(ulps(atan2(y, x), y.atan2(x)) <= 2.0, "atan2 {y} {x}");
            assert!(ulps(hypot(x, y), x.hypot(y)) <= 2.0, "hypot {x} {y}");
            let t = (x / 150.0).clamp(-1.0, 1.0);
            assert!(ulps(acos(t), t.acos()) <= 2.0, "acos {t}");
            assert!(ulps(exp(x / 20.0), (x / 20.0).exp()) <= 2.0, "exp {x}");
            let p = x.abs() + 1e-3;
            assert!(ulps(ln(p), p.ln()) <= 2.0, "ln {p}");
            assert!(ulps(powf(p, y), p.powf(y)) <= 2.0, "powf {p} {y}");
        }
    }
}
