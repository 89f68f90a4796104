//! The interior point of `RiccatiQp`: a primal-dual interior point (Mehrotra predictor-corrector)
//! on the state and input boxes, its slacks and multipliers in `crate::boxes::Side`.
//!
//! Each interior-point Newton system is itself an equality-constrained LQ problem in the *step*
//! (Hessian plus the barrier diagonal, the residuals as gradient and dynamics offsets), which is
//! what a Riccati recursion solves. Working in the step rather than the next iterate matters: the
//! barrier diagonal grows like 1/μ, and `D z` terms would cancel catastrophically.

use nalgebra::SVector;

use super::{QpStatus, RiccatiQp};

impl<const NX: usize, const NU: usize> RiccatiQp<NX, NU> {
    /// The interior point, from `z = 0` (the SQP iterate), with Mehrotra's predictor-corrector
    /// steps until the residuals and the complementarity meet the tolerance.
    pub(super) fn interior_point(&mut self, same_pattern: bool) -> QpStatus {
        let n = self.horizon;
        self.regularized = 0;
        // z = 0 is the SQP iterate, inside its bounds: slacks at the distance to each bound, kept
        // off zero. A warm start takes the previous QP's multipliers, so that bounds that were
        // active start with a large barrier term and the first Newton systems already see the
        // curvature the active set adds; a cold one moves from multipliers of 1 to Mehrotra's
        // starting point.
        let warm = self.warm_start && self.warm_valid && same_pattern;
        for k in 0..=n {
            if k > 0 {
                self.xl[k].start(warm, 1e-6);
                self.xu[k].start(warm, 1e-6);
            }
            if k < n {
                self.ul[k].start(warm, 1e-6);
                self.uu[k].start(warm, 1e-6);
            }
        }
        if !warm && self.bound_count > 0 {
            self.mehrotra_start();
        }
        let scale = self.scale();
        let tol = self.tolerance * scale;
        for it in 0..self.max_iterations {
            self.sol.iterations = it;
            let mu = self.complementarity();
            let (primal, dual) = self.residuals();
            if !(primal.is_finite() && dual.is_finite() && mu.is_finite() && self.sides_finite()) {
                return QpStatus::NonFinite;
            }
            if primal <= self.tolerance.max(1e-14) * 10.0 && dual <= tol && mu <= tol {
                self.warm_valid = true;
                self.keep_active_set();
                return QpStatus::Solved;
            }
            // Predictor (σ = 0).
            self.newton_system(0.0, false);
            if !self.factorize() || !self.terminal_sensitivity() {
                return QpStatus::Singular;
            }
            self.solve_newton();
            if !self.newton_is_finite() {
                return self.stalled();
            }
            let alpha_aff = self.directions(0.0, false);
            // Mehrotra: centring σ = (μ_aff / μ)³ and the second-order correction Δs Δλ.
            let sigma_mu = if self.bound_count > 0 {
                let mu_aff = self.affine_complementarity(alpha_aff);
                (mu_aff / mu).powi(3).min(1.0) * mu
            } else {
                0.0
            };
            // Same matrix, new gradient: the factorization is reused.
            self.newton_system(sigma_mu, true);
            let nu = self.solve_newton();
            if !self.newton_is_finite() {
                return self.stalled();
            }
            let alpha = self.directions(sigma_mu, true);
            if !alpha.is_finite() {
                return self.stalled();
            }
            self.take_step(alpha, &nu);
        }
        self.record_bound_multipliers();
        self.warm_valid = false;
        QpStatus::MaxIterations
    }

    /// Barrier diagonal `λ/s` per variable, and the gradient and offsets of the Newton system for
    /// the step: `g̃ = H z + g ∓ (σμ − corr)/s ± (λ/s) r` per bound (lower: −, +; upper: +, −), the
    /// current dynamics defects; the multipliers come out whole (`Eᵀπ` moved to the unknowns).
    fn newton_system(&mut self, sigma_mu: f64, with_correction: bool) {
        let n = self.horizon;
        for k in 0..=n {
            let st = &self.stages[k];
            let x = self.sol.x[k];
            self.dx[k] = SVector::zeros();
            if k < n {
                let u = self.sol.u[k];
                self.gx[k] = st.qv + st.q * x + st.s.transpose() * u;
                self.du[k] = SVector::zeros();
                self.gu[k] = st.rv + st.r * u + st.s * x;
                self.defect[k] = st.a * x + st.b * u + st.c - self.sol.x[k + 1];
            } else {
                self.gx[k] = st.qv + st.q * x;
            }
        }
        for k in 0..=n {
            let x = self.sol.x[k];
            if k > 0 {
                self.xl[k].add_to_newton(
                    &x,
                    sigma_mu,
                    with_correction,
                    &mut self.dx[k],
                    &mut self.gx[k],
                );
                self.xu[k].add_to_newton(
                    &x,
                    sigma_mu,
                    with_correction,
                    &mut self.dx[k],
                    &mut self.gx[k],
                );
            }
            if k < n {
                let u = self.sol.u[k];
                self.ul[k].add_to_newton(
                    &u,
                    sigma_mu,
                    with_correction,
                    &mut self.du[k],
                    &mut self.gu[k],
                );
                self.uu[k].add_to_newton(
                    &u,
                    sigma_mu,
                    with_correction,
                    &mut self.du[k],
                    &mut self.gu[k],
                );
            }
        }
    }

    /// Slack and multiplier directions for the Newton solution in `tx`/`tu`, and the largest step
    /// in (0, 1] that keeps them positive (fraction to the boundary).
    fn directions(&mut self, sigma_mu: f64, with_correction: bool) -> f64 {
        let n = self.horizon;
        let mut alpha = 1.0_f64;
        for k in 0..=n {
            if k > 0 {
                let (x, dx) = (self.sol.x[k], self.tx[k]);
                alpha = self.xl[k].directions(&x, &dx, sigma_mu, with_correction, alpha);
                alpha = self.xu[k].directions(&x, &dx, sigma_mu, with_correction, alpha);
            }
            if k < n {
                let (u, du) = (self.sol.u[k], self.tu[k]);
                alpha = self.ul[k].directions(&u, &du, sigma_mu, with_correction, alpha);
                alpha = self.uu[k].directions(&u, &du, sigma_mu, with_correction, alpha);
            }
        }
        alpha
    }

    /// Mean complementarity `Σ s λ / m`.
    fn complementarity(&self) -> f64 {
        if self.bound_count == 0 {
            return 0.0;
        }
        let mut sum = 0.0;
        for k in 0..=self.horizon {
            if k > 0 {
                sum += self.xl[k].complementarity() + self.xu[k].complementarity();
            }
            if k < self.horizon {
                sum += self.ul[k].complementarity() + self.uu[k].complementarity();
            }
        }
        sum / self.bound_count as f64
    }

    /// Mean complementarity after a step `alpha` along the predictor, storing Mehrotra's
    /// corrections.
    fn affine_complementarity(&mut self, alpha: f64) -> f64 {
        let mut sum = 0.0;
        for k in 0..=self.horizon {
            if k > 0 {
                sum += self.xl[k].affine_complementarity(alpha)
                    + self.xu[k].affine_complementarity(alpha);
            }
            if k < self.horizon {
                sum += self.ul[k].affine_complementarity(alpha)
                    + self.uu[k].affine_complementarity(alpha);
            }
        }
        sum / self.bound_count.max(1) as f64
    }

    fn sides_finite(&self) -> bool {
        let mut sum = 0.0;
        for k in 0..=self.horizon {
            sum += self.xl[k].finite_sum() + self.xu[k].finite_sum();
            if k < self.horizon {
                sum += self.ul[k].finite_sum() + self.uu[k].finite_sum();
            }
        }
        sum.is_finite()
    }

    /// Writes `λ_upper − λ_lower` per variable into `sol.bound_x` / `sol.bound_u`.
    fn record_bound_multipliers(&mut self) {
        for k in 0..=self.horizon {
            self.sol.bound_x[k] = if k > 0 {
                self.xl[k].signed_multiplier() + self.xu[k].signed_multiplier()
            } else {
                SVector::zeros()
            };
            if k < self.horizon {
                self.sol.bound_u[k] =
                    self.ul[k].signed_multiplier() + self.uu[k].signed_multiplier();
            }
        }
    }

    /// Largest primal residual (bounds, dynamics, terminal equality) and stationarity residual of
    /// the QP's Lagrangian at the current iterate.
    fn residuals(&mut self) -> (f64, f64) {
        let n = self.horizon;
        self.record_bound_multipliers();
        let mut primal = 0.0_f64;
        for k in 0..=n {
            if k > 0 {
                let x = self.sol.x[k];
                primal = primal
                    .max(self.xl[k].residual(&x).amax())
                    .max(self.xu[k].residual(&x).amax());
            }
            if k < n {
                let u = self.sol.u[k];
                primal = primal
                    .max(self.ul[k].residual(&u).amax())
                    .max(self.uu[k].residual(&u).amax());
            }
        }
        let mut dual = 0.0_f64;
        let sol = &self.sol;
        for k in 0..=n {
            let st = &self.stages[k];
            let x = sol.x[k];
            if k > 0 {
                let mut g = st.q * x + st.qv - sol.pi[k] + sol.bound_x[k];
                if k < n {
                    g += st.s.transpose() * sol.u[k] + st.a.transpose() * sol.pi[k + 1];
                } else {
                    for i in 0..NX {
                        if self.terminal_mask[i] {
                            g[i] += sol.nu[i];
                            primal = primal.max((x[i] - self.terminal_value[i]).abs());
                        }
                    }
                }
                dual = dual.max(g.amax());
            }
            if k < n {
                let u = sol.u[k];
                let g =
                    st.r * u + st.s * x + st.rv + st.b.transpose() * sol.pi[k + 1] + sol.bound_u[k];
                dual = dual.max(g.amax());
                let defect = st.a * x + st.b * u + st.c - sol.x[k + 1];
                primal = primal.max(defect.amax());
            }
        }
        (primal, dual)
    }

    pub(super) fn scale(&self) -> f64 {
        let mut s = 1.0_f64;
        for (k, st) in self.stages.iter().enumerate() {
            s = s.max(st.qv.amax());
            if k < self.horizon {
                s = s.max(st.rv.amax());
            }
        }
        s
    }

    /// Moves the iterate by `alpha` along the Newton direction (primal to the trial point, slacks
    /// and multipliers along `ds`, `dl`).
    fn take_step(&mut self, alpha: f64, nu: &SVector<f64, NX>) {
        let n = self.horizon;
        for k in 0..=n {
            self.sol.x[k] += self.tx[k] * alpha;
            let dpi = (self.tpi[k] - self.sol.pi[k]) * alpha;
            self.sol.pi[k] += dpi;
            if k < n {
                self.sol.u[k] += self.tu[k] * alpha;
            }
        }
        self.sol.nu += (nu - self.sol.nu) * alpha;
        for k in 0..=n {
            if k > 0 {
                self.xl[k].step(alpha);
                self.xu[k].step(alpha);
            }
            if k < n {
                self.ul[k].step(alpha);
                self.uu[k].step(alpha);
            }
        }
    }

    /// Mehrotra's starting point (in Gertz & Wright's form): the full affine-scaling step from the
    /// plain start, then every slack and multiplier shifted to be positive and the two shifted
    /// toward each other, so that the iterations start near the central path on the problem's
    /// own scale. From slacks at the bound distances and multipliers of 1, a QP whose multipliers
    /// are of order 1e4 (the bicycle's steering) spent most of its iterations on tiny steps.
    /// Falls back to the plain start if the step cannot be computed.
    fn mehrotra_start(&mut self) {
        let n = self.horizon;
        self.newton_system(0.0, false);
        let computed = self.factorize() && self.terminal_sensitivity() && {
            let nu = self.solve_newton();
            self.newton_is_finite() && {
                self.directions(0.0, false);
                self.take_step(1.0, &nu);
                true
            }
        };
        let (mut s_min, mut l_min) = (f64::INFINITY, f64::INFINITY);
        for k in 0..=n {
            let mut sides = [(f64::INFINITY, f64::INFINITY); 4];
            if k > 0 {
                sides[0] = self.xl[k].smallest();
                sides[1] = self.xu[k].smallest();
            }
            if k < n {
                sides[2] = self.ul[k].smallest();
                sides[3] = self.uu[k].smallest();
            }
            for (s, l) in sides {
                s_min = s_min.min(s);
                l_min = l_min.min(l);
            }
        }
        let (sl, ss, ll) = if computed {
            self.shift_sides((-1.5 * s_min).max(0.0), (-1.5 * l_min).max(0.0))
        } else {
            (f64::NAN, f64::NAN, f64::NAN)
        };
        if sl > 0.0 && ss > 0.0 && ll > 0.0 && (sl + ss + ll).is_finite() {
            self.shift_sides(0.5 * sl / ll, 0.5 * sl / ss);
            return;
        }
        for k in 0..=n {
            self.sol.x[k] = SVector::zeros();
            self.sol.pi[k] = SVector::zeros();
            if k > 0 {
                self.xl[k].start(false, 1e-6);
                self.xu[k].start(false, 1e-6);
            }
            if k < n {
                self.sol.u[k] = SVector::zeros();
                self.ul[k].start(false, 1e-6);
                self.uu[k].start(false, 1e-6);
            }
        }
        self.sol.nu = SVector::zeros();
    }

    /// [`Side::shift`] on every side; the sums over all of them.
    fn shift_sides(&mut self, ds: f64, dl: f64) -> (f64, f64, f64) {
        let mut total = (0.0, 0.0, 0.0);
        let mut add = |(a, b, c): (f64, f64, f64)| {
            total.0 += a;
            total.1 += b;
            total.2 += c;
        };
        for k in 0..=self.horizon {
            if k > 0 {
                add(self.xl[k].shift(ds, dl));
                add(self.xu[k].shift(ds, dl));
            }
            if k < self.horizon {
                add(self.ul[k].shift(ds, dl));
                add(self.uu[k].shift(ds, dl));
            }
        }
        total
    }

    /// The Newton system broke down (barrier terms overflow when a slack reaches the underflow
    /// range, long after the solution is accurate). The current iterate is finite and is kept:
    /// `Solved` if it meets a tolerance a thousand times looser, `MaxIterations` otherwise.
    fn stalled(&mut self) -> QpStatus {
        let mu = self.complementarity();
        let (primal, dual) = self.residuals();
        let loose = 1e3 * self.tolerance * self.scale();
        if primal <= 1e3 * self.tolerance.max(1e-14) * 10.0 && dual <= loose && mu <= loose {
            self.warm_valid = true;
            QpStatus::Solved
        } else {
            self.warm_valid = false;
            QpStatus::MaxIterations
        }
    }
}
