//! `Side`: the interior-point variables of one side (lower or upper) of a box constraint on one
//! stage's state or input vector — bound, mask, slack, multiplier and their directions — as
//! fixed-size vectors, so the QP's barrier bookkeeping is a handful of vector operations per
//! stage instead of a loop over scalar entries.
//!
//! Components without a finite bound have mask 0, slack 1 and multiplier 0, and contribute
//! nothing anywhere.

use nalgebra::SVector;

/// Largest barrier diagonal `λ/s` used in a Newton system: an active bound's slack heads for zero
/// and `λ/s` would overflow long after the bound is, for all purposes, an equality.
const MAX_BARRIER: f64 = 1e16;

/// Fraction to the boundary.
pub(crate) const TAU: f64 = 0.995;

#[derive(Debug, Clone, Copy)]
pub(crate) struct Side<const D: usize> {
    /// `true`: `z ≥ bound`; `false`: `z ≤ bound`.
    lower: bool,
    /// Finite bound values (0 where absent).
    bound: SVector<f64, D>,
    mask: SVector<f64, D>,
    pub slack: SVector<f64, D>,
    pub mult: SVector<f64, D>,
    ds: SVector<f64, D>,
    dl: SVector<f64, D>,
    corr: SVector<f64, D>,
}

impl<const D: usize> Side<D> {
    pub fn new(lower: bool) -> Self {
        Self {
            lower,
            bound: SVector::zeros(),
            mask: SVector::zeros(),
            slack: SVector::repeat(1.0),
            mult: SVector::zeros(),
            ds: SVector::zeros(),
            dl: SVector::zeros(),
            corr: SVector::zeros(),
        }
    }

    /// Takes the bounds (infinite: absent). Returns the number of finite ones. Multipliers are
    /// kept for a warm start; everything else is reset.
    pub fn set_bounds(&mut self, bounds: &SVector<f64, D>) -> usize {
        let mut count = 0;
        for i in 0..D {
            if bounds[i].is_finite() {
                self.bound[i] = bounds[i];
                self.mask[i] = 1.0;
                count += 1;
            } else {
                self.bound[i] = 0.0;
                self.mask[i] = 0.0;
                self.slack[i] = 1.0;
                self.mult[i] = 0.0;
            }
        }
        self.ds = SVector::zeros();
        self.dl = SVector::zeros();
        self.corr = SVector::zeros();
        count
    }

    /// Starting point at `z = 0`: slacks at the distance to the bound (at least `floor`),
    /// multipliers `1` (cold) or the kept ones (at least `floor`, warm).
    pub fn start(&mut self, warm: bool, floor: f64) {
        for i in 0..D {
            if self.mask[i] == 0.0 {
                continue;
            }
            let dist = if self.lower {
                -self.bound[i]
            } else {
                self.bound[i]
            };
            if warm {
                self.slack[i] = dist.max(floor);
                self.mult[i] = self.mult[i].max(floor);
            } else {
                self.slack[i] = dist.max(1e-2);
                self.mult[i] = 1.0;
            }
        }
    }

    /// `z − s − l` (lower) or `u − z − s` (upper), zero where absent.
    #[inline]
    pub fn residual(&self, z: &SVector<f64, D>) -> SVector<f64, D> {
        let r = if self.lower {
            z - self.slack - self.bound
        } else {
            self.bound - z - self.slack
        };
        r.component_mul(&self.mask)
    }

    /// Adds this side's barrier diagonal to `diag` and its gradient shift to `grad`:
    /// `∓ (σμ − corr)/s ± (λ/s) r` (lower: −, +; upper: +, −).
    #[inline]
    pub fn add_to_newton(
        &self,
        z: &SVector<f64, D>,
        sigma_mu: f64,
        with_correction: bool,
        diag: &mut SVector<f64, D>,
        grad: &mut SVector<f64, D>,
    ) {
        let r = self.residual(z);
        for i in 0..D {
            if self.mask[i] == 0.0 {
                continue;
            }
            let s = self.slack[i];
            let d = (self.mult[i] / s).min(MAX_BARRIER);
            let target = sigma_mu - if with_correction { self.corr[i] } else { 0.0 };
            diag[i] += d;
            grad[i] += if self.lower {
                -target / s + d * r[i]
            } else {
                target / s - d * r[i]
            };
        }
    }

    /// Slack and multiplier directions for the primal step `dz`; returns the largest step in
    /// (0, `alpha`] keeping both positive.
    #[inline]
    pub fn directions(
        &mut self,
        z: &SVector<f64, D>,
        dz: &SVector<f64, D>,
        sigma_mu: f64,
        with_correction: bool,
        mut alpha: f64,
    ) -> f64 {
        let r = self.residual(z);
        for i in 0..D {
            if self.mask[i] == 0.0 {
                continue;
            }
            let ds = if self.lower {
                dz[i] + r[i]
            } else {
                r[i] - dz[i]
            };
            let (s, l) = (self.slack[i], self.mult[i]);
            let target = sigma_mu - if with_correction { self.corr[i] } else { 0.0 };
            let dl = (target - s * l - l * ds) / s;
            self.ds[i] = ds;
            self.dl[i] = dl;
            if ds < 0.0 {
                alpha = alpha.min(-TAU * s / ds);
            }
            if dl < 0.0 {
                alpha = alpha.min(-TAU * l / dl);
            }
        }
        alpha
    }

    /// `Σ s λ` (absent components contribute 0).
    #[inline]
    pub fn complementarity(&self) -> f64 {
        self.slack.component_mul(&self.mult).dot(&self.mask)
    }

    /// `Σ (s + α ds)(λ + α dl)`, and stores Mehrotra's correction `ds dl`.
    #[inline]
    pub fn affine_complementarity(&mut self, alpha: f64) -> f64 {
        self.corr = self.ds.component_mul(&self.dl);
        (self.slack + self.ds * alpha)
            .component_mul(&(self.mult + self.dl * alpha))
            .dot(&self.mask)
    }

    #[inline]
    pub fn step(&mut self, alpha: f64) {
        self.slack += self.ds * alpha;
        self.mult += self.dl * alpha;
    }

    /// This side's multiplier with the sign it has in the Lagrangian's gradient (−λ lower, +λ upper).
    #[inline]
    pub fn signed_multiplier(&self) -> SVector<f64, D> {
        let m = self.mult.component_mul(&self.mask);
        if self.lower { -m } else { m }
    }

    /// Whether component `i` is a finite bound that the interior point holds active (its
    /// multiplier has overtaken its slack).
    pub fn is_active(&self, i: usize) -> bool {
        self.mask[i] != 0.0 && self.mult[i] > self.slack[i]
    }

    /// Number of finite bounds currently loaded.
    pub fn mask_count(&self) -> usize {
        self.mask.iter().filter(|m| **m != 0.0).count()
    }

    /// The smallest slack and multiplier (`+∞` without finite bounds).
    pub fn smallest(&self) -> (f64, f64) {
        let (mut s, mut l) = (f64::INFINITY, f64::INFINITY);
        for i in 0..D {
            if self.mask[i] != 0.0 {
                s = s.min(self.slack[i]);
                l = l.min(self.mult[i]);
            }
        }
        (s, l)
    }

    /// Adds `ds` to every slack and `dl` to every multiplier of a finite bound; returns
    /// `(Σ s λ, Σ s, Σ λ)` after.
    pub fn shift(&mut self, ds: f64, dl: f64) -> (f64, f64, f64) {
        let (mut sl, mut ss, mut ll) = (0.0, 0.0, 0.0);
        for i in 0..D {
            if self.mask[i] != 0.0 {
                self.slack[i] += ds;
                self.mult[i] += dl;
                sl += self.slack[i] * self.mult[i];
                ss += self.slack[i];
                ll += self.mult[i];
            }
        }
        (sl, ss, ll)
    }

    /// `Σ s + Σ λ`: finite exactly when every slack and multiplier is.
    pub fn finite_sum(&self) -> f64 {
        self.slack.sum() + self.mult.sum()
    }
}
