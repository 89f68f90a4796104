//! The NLP of [`Nmpc`] solved by a primal-dual interior point with a filter line search — the
//! algorithm of IPOPT (Wächter & Biegler, Math. Program. 106, 2006) with IPOPT's default
//! parameters where it has them, on this problem's Riccati structure — for steering from a cold
//! guess.
//!
//! Why a second method beside the SQP: from the straight line at rest, the first SQP steps choose
//! the manoeuvre (the direction of turn and of driving) in a linearization where the heading has
//! no effect on the position yet, and on 28–39% of the bicycle's random problems of the planner's
//! class they chose another one than IPOPT's, a local minimum worse by up to several percent
//! (issue 17 saw 0.04–8.9%). The interior point follows the central path from a large barrier
//! parameter instead: the early iterates solve a smoothed problem in which the bounds' barrier
//! keeps the inputs off their limits, and the manoeuvre is chosen as that smoothing is taken away,
//! as IPOPT chooses it.
//!
//! What is IPOPT's here: the gradient-based objective scaling (a gradient of at most 100 at the
//! start), each bounded variable's bound carried by a slack (`x_j − s_j = 0`, as IPOPT has for
//! CasADi's bounded constraints: the variables themselves may leave their bounds until the end),
//! the bound push (1e-2), bound multipliers of 1 and least-squares multipliers refused above 1000
//! (x₀'s own, a variable for IPOPT, counted), μ₀ = 0.1 and the monotone (Fiacco–McCormick)
//! barrier update, the fraction to the boundary, the inertia correction of the Hessian (a pivot
//! of the Riccati recursion that is not positive definite is the wrong inertia), the filter with
//! its switching condition and Armijo test, up to four second-order corrections, and the
//! safeguard on the bound multipliers.
//!
//! What is not: IPOPT's restoration phase — where it would enter it, the rollout of the current
//! inputs is tried (up to three times a solve), and a line search it does not rescue ends the
//! solve as `Stalled` (`Nmpc::solve_interior_point` then hands the problem to the SQP); its
//! watchdog, acceptable-level termination, `bound_relax_factor`, damping of one-sided bounds,
//! scaling floor, `obj_max_inc` and the Newton update of the bound multipliers after a
//! restoration; its tiny-step rule accepts a step without forcing a barrier decrease, and x₀'s
//! multipliers do not enter the optimality error's scaling. `MIN_STEP` and `MAX_RESTORATIONS` are
//! this module's own.

use nalgebra::{SMatrix, SVector};
use nrb_core::math;

use super::{Nmpc, SolveStatus};

const BOUND_PUSH: f64 = 1e-2;
const BOUND_FRAC: f64 = 1e-2;
const MU_INIT: f64 = 0.1;
const KAPPA_MU: f64 = 0.2;
const THETA_MU: f64 = 1.5;
const KAPPA_EPSILON: f64 = 10.0;
const TAU_MIN: f64 = 0.99;
const S_MAX: f64 = 100.0;
const KAPPA_SIGMA: f64 = 1e10;
const GAMMA_THETA: f64 = 1e-5;
const GAMMA_PHI: f64 = 1e-8;
const SWITCH_DELTA: f64 = 1.0;
const S_THETA: f64 = 1.1;
const S_PHI: f64 = 2.3;
const ETA_PHI: f64 = 1e-8;
const GAMMA_ALPHA: f64 = 0.05;
const MAX_SOC: usize = 4;
const KAPPA_SOC: f64 = 0.99;
const DELTA_FIRST: f64 = 1e-4;
const DELTA_MIN: f64 = 1e-20;
const DELTA_MAX: f64 = 1e40;
const KAPPA_INC_FIRST: f64 = 100.0;
const KAPPA_INC: f64 = 8.0;
const KAPPA_DEC: f64 = 1.0 / 3.0;
const MAX_GRADIENT: f64 = 100.0;
const MULTIPLIER_INIT_MAX: f64 = 1e3;
/// The shortest step the line search tries.
const MIN_STEP: f64 = 1e-16;
/// After a restoration, the bound multipliers go back to their start if any is above this
/// (IPOPT's `bound_mult_reset_threshold`).
const MULTIPLIER_RESET: f64 = 1e3;
/// Restorations (by rollout) allowed in one solve.
const MAX_RESTORATIONS: usize = 3;

/// The interior point's iterate and workspaces. The primal variables are flat, stage by stage
/// `[u_0, x_1, u_1, x_2, …, u_{N−1}, x_N]`; each one with a finite bound has a slack `s` that
/// carries the bound (`x_j − s_j = 0`, multiplier `yd_j`) and the slack's bound multipliers
/// `vl`, `vh`, as IPOPT has for CasADi's bounded constraints.
#[derive(Debug, Clone, Default)]
pub(super) struct Barrier<const NX: usize, const NU: usize> {
    w: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    s: Vec<f64>,
    vl: Vec<f64>,
    vh: Vec<f64>,
    yd: Vec<f64>,
    /// Scaled gradient of the objective at `w`.
    grad: Vec<f64>,
    /// The right-hand side's gradient of the reduced Newton system.
    rhs: Vec<f64>,
    /// `x_j − s_j` of the bounded variables, or its second-order correction.
    resid: Vec<f64>,
    resid_soc: Vec<f64>,
    dw: Vec<f64>,
    ds: Vec<f64>,
    dvl: Vec<f64>,
    dvh: Vec<f64>,
    yd_plus: Vec<f64>,
    trial_w: Vec<f64>,
    trial_s: Vec<f64>,
    /// Dynamics multipliers: `lam[k]` of `x_k = f(x_{k−1}, u_{k−1})` (index 0 unused).
    lam: Vec<SVector<f64, NX>>,
    /// The Newton step's multipliers (the next iterate's at a full step).
    lam_plus: Vec<SVector<f64, NX>>,
    diag_x: Vec<SVector<f64, NX>>,
    diag_u: Vec<SVector<f64, NU>>,
    grad_x: Vec<SVector<f64, NX>>,
    grad_u: Vec<SVector<f64, NU>>,
    defect: Vec<SVector<f64, NX>>,
    soc: Vec<SVector<f64, NX>>,
    filter: Vec<(f64, f64)>,
    /// The inertia correction of the current factorization.
    delta: f64,
    /// The guess the solve started from, for the SQP where the interior point fails.
    pub(super) guess_x: Vec<SVector<f64, NX>>,
    pub(super) guess_u: Vec<SVector<f64, NU>>,
}

impl<const NX: usize, const NU: usize> Barrier<NX, NU> {
    /// Workspaces for `horizon` stages and up to `max_iterations` iterations (the filter gains
    /// at most an entry per iteration and per restoration).
    pub(super) fn new(horizon: usize, max_iterations: usize) -> Self {
        let nv = horizon * (NX + NU);
        let n1 = horizon + 1;
        let flat = || vec![0.0; nv];
        Self {
            w: flat(),
            lo: flat(),
            hi: flat(),
            s: flat(),
            vl: flat(),
            vh: flat(),
            yd: flat(),
            grad: flat(),
            rhs: flat(),
            resid: flat(),
            resid_soc: flat(),
            dw: flat(),
            ds: flat(),
            dvl: flat(),
            dvh: flat(),
            yd_plus: flat(),
            trial_w: flat(),
            trial_s: flat(),
            lam: vec![SVector::zeros(); n1],
            lam_plus: vec![SVector::zeros(); n1],
            diag_x: vec![SVector::zeros(); n1],
            diag_u: vec![SVector::zeros(); horizon],
            grad_x: vec![SVector::zeros(); n1],
            grad_u: vec![SVector::zeros(); horizon],
            defect: vec![SVector::zeros(); horizon],
            soc: vec![SVector::zeros(); horizon],
            filter: Vec::with_capacity(max_iterations + MAX_RESTORATIONS + 1),
            delta: 0.0,
            guess_x: vec![SVector::zeros(); n1],
            guess_u: vec![SVector::zeros(); horizon],
        }
    }

    /// Whether `(theta, phi)` is acceptable to the filter: not dominated by an entry.
    fn filter_accepts(&self, theta: f64, phi: f64) -> bool {
        !self.filter.iter().any(|&(ft, fp)| theta >= ft && phi >= fp)
    }

    /// Adds the entry of an iterate with `(theta, phi)`, dropping those it dominates.
    fn filter_add(&mut self, theta: f64, phi: f64) {
        let entry = ((1.0 - GAMMA_THETA) * theta, phi - GAMMA_PHI * theta);
        self.filter
            .retain(|&(ft, fp)| !(ft >= entry.0 && fp >= entry.1));
        self.filter.push(entry);
    }

    /// The iterate moved by `alpha` along `(dw, ds)` into `trial_w`, `trial_s`.
    fn set_trial(&mut self, alpha: f64) {
        for j in 0..self.w.len() {
            self.trial_w[j] = self.w[j] + alpha * self.dw[j];
            self.trial_s[j] = self.s[j] + alpha * self.ds[j];
        }
    }

    /// IPOPT's start for the bound multipliers: 1 on each finite bound, 0 where there is none.
    fn reset_bound_multipliers(&mut self) {
        for j in 0..self.w.len() {
            self.vl[j] = if self.lo[j].is_finite() { 1.0 } else { 0.0 };
            self.vh[j] = if self.hi[j].is_finite() { 1.0 } else { 0.0 };
        }
    }

    #[inline]
    fn bounded(&self, j: usize) -> bool {
        self.lo[j].is_finite() || self.hi[j].is_finite()
    }

    /// The slack's barrier Hessian `v_L / (s − l) + v_U / (u − s)`.
    #[inline]
    fn sigma(&self, j: usize) -> f64 {
        let mut v = 0.0;
        if self.lo[j].is_finite() {
            v += self.vl[j] / (self.s[j] - self.lo[j]);
        }
        if self.hi[j].is_finite() {
            v += self.vh[j] / (self.hi[j] - self.s[j]);
        }
        v
    }

    /// `v` pushed inside the bounds of variable `j` (IPOPT's `bound_push`, `bound_frac`).
    fn pushed(&self, j: usize, v: f64) -> f64 {
        let (lo, hi) = (self.lo[j], self.hi[j]);
        let range = hi - lo;
        let mut s = v;
        if lo.is_finite() {
            s = s.max(lo + (BOUND_PUSH * lo.abs().max(1.0)).min(BOUND_FRAC * range));
        }
        if hi.is_finite() {
            s = s.min(hi - (BOUND_PUSH * hi.abs().max(1.0)).min(BOUND_FRAC * range));
        }
        s
    }

    /// The reduced Newton matrix's diagonal term of variable `j`.
    #[inline]
    fn newton_diagonal(&self, j: usize, delta: f64) -> f64 {
        if self.bounded(j) {
            2.0 * delta + self.sigma(j)
        } else {
            delta
        }
    }

    /// The barrier's gradient in the slack, `−μ / (s − l) + μ / (u − s)`.
    #[inline]
    fn barrier_gradient(&self, j: usize, mu: f64) -> f64 {
        let mut g = 0.0;
        if self.lo[j].is_finite() {
            g -= mu / (self.s[j] - self.lo[j]);
        }
        if self.hi[j].is_finite() {
            g += mu / (self.hi[j] - self.s[j]);
        }
        g
    }

    /// Largest deviation of the slacks' complementarity from `mu`.
    fn complementarity(&self, mu: f64) -> f64 {
        let mut worst = 0.0_f64;
        for j in 0..self.w.len() {
            if self.lo[j].is_finite() {
                worst = worst.max((self.vl[j] * (self.s[j] - self.lo[j]) - mu).abs());
            }
            if self.hi[j].is_finite() {
                worst = worst.max((self.vh[j] * (self.hi[j] - self.s[j]) - mu).abs());
            }
        }
        worst
    }

    /// The largest step in (0, 1] along `ds` that keeps every slack at least `1 − τ` of its
    /// distance from its bounds.
    fn slack_step(&self, tau: f64) -> f64 {
        let mut alpha = 1.0_f64;
        for j in 0..self.s.len() {
            let d = self.ds[j];
            if d < 0.0 && self.lo[j].is_finite() {
                alpha = alpha.min(-tau * (self.s[j] - self.lo[j]) / d);
            } else if d > 0.0 && self.hi[j].is_finite() {
                alpha = alpha.min(tau * (self.hi[j] - self.s[j]) / d);
            }
        }
        alpha
    }

    /// The same for the bound multipliers, which stay positive.
    fn multiplier_step(&self, tau: f64) -> f64 {
        let mut alpha = 1.0_f64;
        for j in 0..self.s.len() {
            for (z, d) in [(self.vl[j], self.dvl[j]), (self.vh[j], self.dvh[j])] {
                if d < 0.0 && z > 0.0 {
                    alpha = alpha.min(-tau * z / d);
                }
            }
        }
        alpha
    }
}

/// Offset of `u_k` in the flat vector; `x_{k+1}` follows it.
#[inline]
const fn at<const NX: usize, const NU: usize>(k: usize) -> usize {
    k * (NX + NU)
}

/// The filter's test against the current iterate `(theta, phi)`: enough less infeasible, or
/// enough less costly.
fn sufficient_decrease(theta_t: f64, phi_t: f64, theta: f64, phi: f64) -> bool {
    theta_t <= (1.0 - GAMMA_THETA) * theta || phi_t <= phi - GAMMA_PHI * theta
}

/// Where a trial point stands against the filter and the current iterate.
enum Verdict {
    Refused,
    /// Accepted by the Armijo condition on the barrier function (the filter is not augmented).
    Armijo,
    /// Accepted by a sufficient decrease of the constraint violation or the barrier function
    /// (the filter is augmented with the current iterate).
    Filter,
}

impl<const NX: usize, const NU: usize> Nmpc<NX, NU> {
    /// `x_1 … x_N`, `u_0 … u_{N−1}` from the flat vector `w` into `x`, `u` (with `x_0` kept).
    fn unpack(w: &[f64], x: &mut [SVector<f64, NX>], u: &mut [SVector<f64, NU>]) {
        for k in 0..u.len() {
            let o = at::<NX, NU>(k);
            u[k] = SVector::from_column_slice(&w[o..o + NU]);
            x[k + 1] = SVector::from_column_slice(&w[o + NU..o + NU + NX]);
        }
    }

    /// The constraint violation θ (ℓ1: the dynamics defects and the slacks' residuals) and the
    /// barrier function φ at the trial point (unpacked into `trial_x`, `trial_u`).
    fn barrier_merit(&mut self, b: &Barrier<NX, NU>, scale: f64, mu: f64) -> (f64, f64) {
        self.trial_x[0] = self.x[0];
        Self::unpack(&b.trial_w, &mut self.trial_x, &mut self.trial_u);
        let (mut theta, _) = self.defects(&self.trial_x, &self.trial_u);
        let mut phi = scale * self.stage_cost(&self.trial_x, &self.trial_u);
        for j in 0..b.w.len() {
            if b.bounded(j) {
                theta += (b.trial_w[j] - b.trial_s[j]).abs();
            }
            if b.lo[j].is_finite() {
                phi -= mu * math::ln(b.trial_s[j] - b.lo[j]);
            }
            if b.hi[j].is_finite() {
                phi -= mu * math::ln(b.hi[j] - b.trial_s[j]);
            }
        }
        (theta, if phi.is_nan() { f64::INFINITY } else { phi })
    }

    /// Linearizes at the iterate (`x`, `u`, with the multipliers `lam`): the QP stages hold the
    /// Jacobians and the Hessian of the scaled Lagrangian, `b.defect` the defects, `b.grad` the
    /// scaled gradient of the objective.
    fn barrier_linearize(&mut self, b: &mut Barrier<NX, NU>, scale: f64) {
        let c = &self.config;
        let n = self.horizon;
        for k in 0..n {
            let (x, u) = (self.x[k], self.u[k]);
            let l =
                self.model
                    .linearize(c.dt_s, x.as_slice(), u.as_slice(), b.lam[k + 1].as_slice());
            let h = l.hessian;
            let st = &mut self.qp.stages[k];
            st.a = SMatrix::from_column_slice(&l.jx[..NX * NX]);
            st.b = SMatrix::from_column_slice(&l.ju[..NX * NU]);
            b.defect[k] = SVector::<f64, NX>::from_column_slice(&l.step[..NX]) - self.x[k + 1];
            st.q =
                c.q * (2.0 * scale) + SMatrix::<f64, NX, NX>::from_column_slice(&h.xx[..NX * NX]);
            st.s = SMatrix::from_column_slice(&h.ux[..NU * NX]);
            st.r =
                c.r * (2.0 * scale) + SMatrix::<f64, NU, NU>::from_column_slice(&h.uu[..NU * NU]);
            let o = at::<NX, NU>(k);
            let gu = c.r * (u - self.input_reference[k]) * (2.0 * scale);
            b.grad[o..o + NU].copy_from_slice(gu.as_slice());
            let weight = if k + 1 == n { &c.q_terminal } else { &c.q };
            let gx = weight * (self.x[k + 1] - self.reference[k + 1]) * (2.0 * scale);
            b.grad[o + NU..o + NU + NX].copy_from_slice(gx.as_slice());
        }
        self.qp.stages[n].q = c.q_terminal * (2.0 * scale);
    }

    /// Largest component of the Lagrangian's gradient at the linearized iterate: in the
    /// variables `∇f + J_cᵀλ + y_d`, in the slacks `−y_d − v_L + v_U`.
    fn barrier_dual_infeasibility(&self, b: &Barrier<NX, NU>) -> f64 {
        let n = self.horizon;
        let mut worst = 0.0_f64;
        let mut check = |j: usize, jacobian_term: f64| {
            let mut r = b.grad[j] + jacobian_term;
            if b.bounded(j) {
                r += b.yd[j];
                worst = worst.max((-b.yd[j] - b.vl[j] + b.vh[j]).abs());
            }
            worst = worst.max(r.abs());
        };
        for k in 0..n {
            let o = at::<NX, NU>(k);
            let st = &self.qp.stages[k];
            let gu = st.b.transpose() * b.lam[k + 1];
            for i in 0..NU {
                check(o + i, gu[i]);
            }
            let mut gx = -b.lam[k + 1];
            if k + 1 < n {
                gx += self.qp.stages[k + 1].a.transpose() * b.lam[k + 2];
            }
            for i in 0..NX {
                check(o + NU + i, gx[i]);
            }
        }
        worst
    }

    /// Factorizes the reduced Newton matrix: the Lagrangian's Hessian plus `delta` on every
    /// variable and, on a bounded one, its slack's barrier term plus `delta` (the slack
    /// eliminated through `x_j − s_j = 0`). False: the wrong inertia.
    fn barrier_factorize(&mut self, b: &mut Barrier<NX, NU>, delta: f64) -> bool {
        let n = self.horizon;
        b.delta = delta;
        for k in 0..n {
            let o = at::<NX, NU>(k);
            for i in 0..NU {
                b.diag_u[k][i] = b.newton_diagonal(o + i, delta);
            }
            for i in 0..NX {
                b.diag_x[k + 1][i] = b.newton_diagonal(o + NU + i, delta);
            }
        }
        self.qp.newton_factorize(&b.diag_x, &b.diag_u)
    }

    /// The factorized system solved for the gradient `b.rhs` and the dynamics offsets (`soc`:
    /// `b.soc`, else the defects): the variables' step into `b.dw`, the multipliers into
    /// `b.lam_plus`.
    fn barrier_newton(&mut self, b: &mut Barrier<NX, NU>, soc: bool) -> bool {
        let n = self.horizon;
        for k in 0..n {
            let o = at::<NX, NU>(k);
            b.grad_u[k] = SVector::from_column_slice(&b.rhs[o..o + NU]);
            b.grad_x[k + 1] = SVector::from_column_slice(&b.rhs[o + NU..o + NU + NX]);
        }
        let offsets = if soc { &b.soc } else { &b.defect };
        if !self.qp.newton_solve(&b.grad_x, &b.grad_u, offsets) {
            return false;
        }
        for k in 0..n {
            let o = at::<NX, NU>(k);
            b.dw[o..o + NU].copy_from_slice(self.qp.sol.u[k].as_slice());
            b.dw[o + NU..o + NU + NX].copy_from_slice(self.qp.sol.x[k + 1].as_slice());
        }
        b.lam_plus.copy_from_slice(&self.qp.sol.pi);
        true
    }

    /// Solves the factorized system for the search direction (`soc`: with the second-order
    /// correction's offsets): the step of the variables into `dw` and of the slacks into `ds`,
    /// the next multipliers into `lam_plus`, `yd_plus`, and the bound multipliers' step.
    fn barrier_direction(&mut self, b: &mut Barrier<NX, NU>, mu: f64, soc: bool) -> bool {
        let nv = b.w.len();
        for j in 0..nv {
            let mut g = b.grad[j];
            if b.bounded(j) {
                let r = if soc { b.resid_soc[j] } else { b.resid[j] };
                g += (b.sigma(j) + b.delta) * r + b.barrier_gradient(j, mu);
            }
            b.rhs[j] = g;
        }
        if !self.barrier_newton(b, soc) {
            return false;
        }
        for j in 0..nv {
            b.ds[j] = 0.0;
            b.dvl[j] = 0.0;
            b.dvh[j] = 0.0;
            b.yd_plus[j] = 0.0;
            if !b.bounded(j) {
                continue;
            }
            let r = if soc { b.resid_soc[j] } else { b.resid[j] };
            let ds = b.dw[j] + r;
            b.ds[j] = ds;
            b.yd_plus[j] = (b.sigma(j) + b.delta) * ds + b.barrier_gradient(j, mu);
            if b.lo[j].is_finite() {
                let gap = b.s[j] - b.lo[j];
                b.dvl[j] = mu / gap - b.vl[j] - b.vl[j] / gap * ds;
            }
            if b.hi[j].is_finite() {
                let gap = b.hi[j] - b.s[j];
                b.dvh[j] = mu / gap - b.vh[j] + b.vh[j] / gap * ds;
            }
        }
        true
    }

    /// Runs the interior point from the current guess with `x_0 = x0`; the free terminal state
    /// only. Returns the status, the iterations and the factorizations; the iterate is left in
    /// `x`, `u`, and the multipliers (unscaled) in the QP solution, where
    /// [`Nmpc::kkt_residual`] reads them.
    pub(super) fn barrier_solve(
        &mut self,
        x0: &SVector<f64, NX>,
        deadline: &mut dyn FnMut() -> bool,
    ) -> (SolveStatus, usize, usize) {
        let mut b = std::mem::take(&mut self.barrier);
        let out = self.barrier_run(&mut b, x0, deadline);
        self.barrier = b;
        out
    }

    /// IPOPT's starting point: the slacks pushed into their bounds' interior, bound multipliers
    /// of 1, least-squares dynamics and slack multipliers. Returns the objective's scale.
    fn barrier_start(&mut self, b: &mut Barrier<NX, NU>) -> f64 {
        let n = self.horizon;
        let nv = b.w.len();
        {
            let c = &self.config;
            for k in 0..n {
                let o = at::<NX, NU>(k);
                for i in 0..NU {
                    b.w[o + i] = self.u[k][i];
                    b.lo[o + i] = c.u_min[i];
                    b.hi[o + i] = c.u_max[i];
                }
                for i in 0..NX {
                    b.w[o + NU + i] = self.x[k + 1][i];
                    b.lo[o + NU + i] = c.x_min[i];
                    b.hi[o + NU + i] = c.x_max[i];
                }
            }
        }
        for j in 0..nv {
            b.s[j] = b.pushed(j, b.w[j]);
        }
        b.reset_bound_multipliers();
        b.yd.fill(0.0);
        b.lam.fill(SVector::zeros());
        b.filter.clear();
        // The objective scaled so that its gradient at the start is at most 100 (x_0's part, a
        // variable for IPOPT, included).
        self.barrier_linearize(b, 1.0);
        let g0 = self.config.q * (self.x[0] - self.reference[0]) * 2.0;
        let gmax = b.grad.iter().fold(g0.amax(), |m, v| m.max(v.abs()));
        let scale = if gmax > MAX_GRADIENT {
            MAX_GRADIENT / gmax
        } else {
            1.0
        };
        for g in b.grad.iter_mut() {
            *g *= scale;
        }
        // Least-squares multipliers: the system [[I, Jᵀ], [J, 0]] with the slacks eliminated, the
        // costate of an LQ problem with an identity Hessian (2 on a bounded variable, its slack's
        // 1 added) and no offsets.
        for k in 0..=n {
            let st = &mut self.qp.stages[k];
            st.q = SMatrix::identity();
            st.s = SMatrix::zeros();
            st.r = SMatrix::identity();
        }
        for k in 0..n {
            let o = at::<NX, NU>(k);
            for i in 0..NU {
                b.diag_u[k][i] = if b.bounded(o + i) { 1.0 } else { 0.0 };
            }
            for i in 0..NX {
                b.diag_x[k + 1][i] = if b.bounded(o + NU + i) { 1.0 } else { 0.0 };
            }
        }
        for j in 0..nv {
            b.rhs[j] = b.grad[j] - b.vl[j] + b.vh[j];
        }
        b.soc.fill(SVector::zeros());
        if self.qp.newton_factorize(&b.diag_x, &b.diag_u) && self.barrier_newton(b, true) {
            let mut big = b
                .lam_plus
                .iter()
                .skip(1)
                .fold(0.0_f64, |m, v| m.max(v.amax()));
            for j in 0..nv {
                b.yd_plus[j] = 0.0;
                if b.bounded(j) {
                    b.yd_plus[j] = b.dw[j] - b.vl[j] + b.vh[j];
                    big = big.max(b.yd_plus[j].abs());
                }
            }
            // IPOPT's x_0 is a variable fixed by an equality, whose multiplier takes up the
            // gradient there: −(∇f(x_0) + A_0ᵀλ_1). It counts toward the limit too.
            let y0 = -(g0 * scale + self.qp.stages[0].a.transpose() * b.lam_plus[1]);
            big = big.max(y0.amax());
            if big <= MULTIPLIER_INIT_MAX {
                b.lam.copy_from_slice(&b.lam_plus);
                b.yd.copy_from_slice(&b.yd_plus);
            }
        }
        scale
    }

    /// In place of IPOPT's restoration phase, after a line search that found no acceptable
    /// step: the rollout of the current inputs from `x_0` (no dynamics defects), the slacks
    /// pushed inside their bounds at the rolled-out values, taken if the filter (augmented with
    /// the current iterate) accepts it. The multipliers restart as IPOPT's do after its
    /// restoration: the dynamics and slack multipliers at zero, and the bound multipliers back at
    /// their start if any has grown above 1000.
    fn barrier_restore(
        &mut self,
        b: &mut Barrier<NX, NU>,
        scale: f64,
        mu: f64,
        theta: f64,
        phi: f64,
    ) -> bool {
        let n = self.horizon;
        self.trial_u.copy_from_slice(&self.u);
        // Leaving the bounds is allowed here: the slacks carry them, and θ counts the excess.
        self.roll_out_trial(f64::INFINITY);
        for k in 0..n {
            let o = at::<NX, NU>(k);
            b.trial_w[o..o + NU].copy_from_slice(self.trial_u[k].as_slice());
            b.trial_w[o + NU..o + NU + NX].copy_from_slice(self.trial_x[k + 1].as_slice());
        }
        for j in 0..b.w.len() {
            b.trial_s[j] = b.pushed(j, b.trial_w[j]);
        }
        let (theta_r, phi_r) = self.barrier_merit(b, scale, mu);
        b.filter_add(theta, phi);
        let acceptable = theta_r.is_finite()
            && phi_r.is_finite()
            && b.filter_accepts(theta_r, phi_r)
            && sufficient_decrease(theta_r, phi_r, theta, phi);
        if !acceptable {
            return false;
        }
        b.w.copy_from_slice(&b.trial_w);
        b.s.copy_from_slice(&b.trial_s);
        b.lam.fill(SVector::zeros());
        b.yd.fill(0.0);
        if b.vl
            .iter()
            .chain(b.vh.iter())
            .any(|v| *v > MULTIPLIER_RESET)
        {
            b.reset_bound_multipliers();
        }
        Self::unpack(&b.w, &mut self.x, &mut self.u);
        true
    }

    fn barrier_run(
        &mut self,
        b: &mut Barrier<NX, NU>,
        x0: &SVector<f64, NX>,
        deadline: &mut dyn FnMut() -> bool,
    ) -> (SolveStatus, usize, usize) {
        let n = self.horizon;
        let nv = b.w.len();
        // A tolerance that is not positive would take μ to zero and the slacks onto their bounds.
        let tol = self.config.tolerance.max(1e-14);
        self.x[0] = *x0;
        let scale = self.barrier_start(b);
        if (0..nv).any(|j| {
            b.bounded(j) && b.hi[j].partial_cmp(&b.lo[j]) != Some(std::cmp::Ordering::Greater)
        }) {
            // A fixed variable has no interior for a barrier: the SQP's.
            return (SolveStatus::Infeasible, 0, 0);
        }
        if b.filter.capacity() < self.config.max_iterations + MAX_RESTORATIONS + 1 {
            // Only where the cap was raised after construction.
            b.filter
                .reserve(self.config.max_iterations + MAX_RESTORATIONS + 1);
        }
        let mut factorizations = 1;
        let bound_count = (0..nv)
            .map(|j| usize::from(b.lo[j].is_finite()) + usize::from(b.hi[j].is_finite()))
            .sum::<usize>()
            .max(1);
        let multipliers = n * NX + (0..nv).filter(|&j| b.bounded(j)).count() + bound_count;
        let mut restorations = 0;
        let mut mu = MU_INIT;
        let mut delta_last = 0.0_f64;
        let (mut theta_min, mut theta_max) = (0.0, f64::INFINITY);
        let mut status = SolveStatus::MaxIterations;
        let mut iterations = 0;
        for it in 0..self.config.max_iterations {
            iterations = it;
            if it > 0 && deadline() {
                status = SolveStatus::TimeLimit;
                break;
            }
            self.barrier_linearize(b, scale);
            for j in 0..nv {
                b.resid[j] = if b.bounded(j) { b.w[j] - b.s[j] } else { 0.0 };
            }
            let primal = b
                .defect
                .iter()
                .fold(0.0_f64, |m, v| m.max(v.amax()))
                .max(b.resid.iter().fold(0.0_f64, |m, v| m.max(v.abs())));
            let dual = self.barrier_dual_infeasibility(b);
            if !(primal.is_finite() && dual.is_finite()) {
                status = SolveStatus::NonFinite;
                break;
            }
            let lam_sum: f64 = b.lam.iter().skip(1).map(|v| v.lp_norm(1)).sum();
            let v_sum: f64 = b.vl.iter().chain(b.vh.iter()).map(|v| v.abs()).sum();
            let yd_sum: f64 = b.yd.iter().map(|v| v.abs()).sum();
            let s_d = S_MAX.max((lam_sum + yd_sum + v_sum) / multipliers as f64) / S_MAX;
            let s_c = S_MAX.max(v_sum / bound_count as f64) / S_MAX;
            let error = |b: &Barrier<NX, NU>, mu: f64| {
                (dual / s_d).max(primal).max(b.complementarity(mu) / s_c)
            };
            if error(b, 0.0) <= tol {
                status = SolveStatus::Converged;
                break;
            }
            // The monotone barrier update, as often as the barrier problem is solved well enough.
            while mu > tol / 10.0 && error(b, mu) <= KAPPA_EPSILON * mu {
                mu = (tol / 10.0).max((KAPPA_MU * mu).min(math::powf(mu, THETA_MU)));
                b.filter.clear();
            }
            let tau = TAU_MIN.max(1.0 - mu);
            // Inertia correction: the reduced Hessian must be positive definite.
            factorizations += 1;
            if !self.barrier_factorize(b, 0.0) {
                let mut delta = if delta_last == 0.0 {
                    DELTA_FIRST
                } else {
                    (KAPPA_DEC * delta_last).max(DELTA_MIN)
                };
                loop {
                    factorizations += 1;
                    if self.barrier_factorize(b, delta) {
                        break;
                    }
                    delta *= if delta_last == 0.0 {
                        KAPPA_INC_FIRST
                    } else {
                        KAPPA_INC
                    };
                    if delta > DELTA_MAX {
                        break;
                    }
                }
                if delta > DELTA_MAX {
                    // No shift makes the pivots positive definite: they are not finite.
                    status = SolveStatus::NonFinite;
                    break;
                }
                delta_last = delta;
            }
            if !self.barrier_direction(b, mu, false) {
                status = SolveStatus::NonFinite;
                break;
            }
            let (theta, phi) = {
                b.trial_w.copy_from_slice(&b.w);
                b.trial_s.copy_from_slice(&b.s);
                self.barrier_merit(b, scale, mu)
            };
            if it == 0 {
                theta_max = 1e4 * theta.max(1.0);
                theta_min = 1e-4 * theta.max(1.0);
            }
            // The filter line search on the barrier function φ and the constraint violation θ.
            let slope: f64 = (0..nv)
                .map(|j| {
                    let mut d = b.grad[j] * b.dw[j];
                    if b.bounded(j) {
                        d += b.barrier_gradient(j, mu) * b.ds[j];
                    }
                    d
                })
                .sum();
            let alpha_max = b.slack_step(tau);
            let mut alpha_z = b.multiplier_step(tau);
            let alpha_min = if slope < 0.0 {
                let mut m = GAMMA_THETA.min(-GAMMA_PHI * theta / slope);
                if theta <= theta_min {
                    m = m
                        .min(SWITCH_DELTA * math::powf(theta, S_THETA) / math::powf(-slope, S_PHI));
                }
                // At a feasible iterate (θ = 0) the formula gives 0, and halving would never
                // stop short of it.
                (GAMMA_ALPHA * m).max(MIN_STEP)
            } else {
                GAMMA_ALPHA * GAMMA_THETA
            };
            let tiny = (0..nv).all(|j| {
                b.dw[j].abs() <= 10.0 * f64::EPSILON * (1.0 + b.w[j].abs())
                    && b.ds[j].abs() <= 10.0 * f64::EPSILON * (1.0 + b.s[j].abs())
            });
            let verdict = |b: &Barrier<NX, NU>, theta_t: f64, phi_t: f64, alpha: f64| {
                if !(theta_t.is_finite() && phi_t.is_finite()) || theta_t > theta_max {
                    return Verdict::Refused;
                }
                if !b.filter_accepts(theta_t, phi_t) {
                    return Verdict::Refused;
                }
                let switching = slope < 0.0
                    && alpha * math::powf(-slope, S_PHI)
                        > SWITCH_DELTA * math::powf(theta, S_THETA);
                if switching && theta <= theta_min {
                    if phi_t <= phi + ETA_PHI * alpha * slope {
                        Verdict::Armijo
                    } else {
                        Verdict::Refused
                    }
                } else if sufficient_decrease(theta_t, phi_t, theta, phi) {
                    Verdict::Filter
                } else {
                    Verdict::Refused
                }
            };
            let mut alpha = alpha_max;
            let mut outcome = None;
            loop {
                b.set_trial(alpha);
                if tiny {
                    outcome = Some(Verdict::Armijo);
                    break;
                }
                let (theta_t, phi_t) = self.barrier_merit(b, scale, mu);
                let v = verdict(b, theta_t, phi_t, alpha);
                if !matches!(v, Verdict::Refused) {
                    outcome = Some(v);
                    break;
                }
                if alpha == alpha_max && theta_t >= theta {
                    // Second-order corrections: the offsets bent by the trial point's
                    // violation, the same matrix.
                    let mut theta_old = theta_t;
                    let mut alpha_soc = alpha;
                    b.soc.copy_from_slice(&b.defect);
                    b.resid_soc.copy_from_slice(&b.resid);
                    let mut found = None;
                    for p in 0..MAX_SOC {
                        for k in 0..n {
                            let d = self.step_model(&self.trial_x[k], &self.trial_u[k])
                                - self.trial_x[k + 1];
                            b.soc[k] = b.soc[k] * alpha_soc + d;
                        }
                        for j in 0..nv {
                            if b.bounded(j) {
                                b.resid_soc[j] =
                                    b.resid_soc[j] * alpha_soc + (b.trial_w[j] - b.trial_s[j]);
                            }
                        }
                        if !self.barrier_direction(b, mu, true) {
                            break;
                        }
                        alpha_soc = b.slack_step(tau);
                        b.set_trial(alpha_soc);
                        let (ts, ps) = self.barrier_merit(b, scale, mu);
                        let v = verdict(b, ts, ps, alpha);
                        if !matches!(v, Verdict::Refused) {
                            found = Some(v);
                            break;
                        }
                        if p + 1 < MAX_SOC && ts > KAPPA_SOC * theta_old {
                            break;
                        }
                        theta_old = ts;
                    }
                    if let Some(v) = found {
                        alpha = alpha_soc;
                        alpha_z = b.multiplier_step(tau);
                        outcome = Some(v);
                        break;
                    }
                    // Back to the step's own direction for backtracking.
                    if !self.barrier_direction(b, mu, false) {
                        break;
                    }
                }
                alpha *= 0.5;
                if alpha < alpha_min {
                    break;
                }
            }
            let Some(verdict) = outcome else {
                if restorations < MAX_RESTORATIONS && self.barrier_restore(b, scale, mu, theta, phi)
                {
                    restorations += 1;
                    iterations = it + 1;
                    continue;
                }
                status = SolveStatus::Stalled;
                break;
            };
            if matches!(verdict, Verdict::Filter) {
                b.filter_add(theta, phi);
            }
            b.w.copy_from_slice(&b.trial_w);
            b.s.copy_from_slice(&b.trial_s);
            for k in 1..=n {
                let step = (b.lam_plus[k] - b.lam[k]) * alpha;
                b.lam[k] += step;
            }
            for j in 0..nv {
                if !b.bounded(j) {
                    continue;
                }
                b.yd[j] += alpha * (b.yd_plus[j] - b.yd[j]);
                if b.lo[j].is_finite() {
                    let gap = b.s[j] - b.lo[j];
                    let z = b.vl[j] + alpha_z * b.dvl[j];
                    b.vl[j] = z.min(KAPPA_SIGMA * mu / gap).max(mu / (KAPPA_SIGMA * gap));
                }
                if b.hi[j].is_finite() {
                    let gap = b.hi[j] - b.s[j];
                    let z = b.vh[j] + alpha_z * b.dvh[j];
                    b.vh[j] = z.min(KAPPA_SIGMA * mu / gap).max(mu / (KAPPA_SIGMA * gap));
                }
            }
            Self::unpack(&b.w, &mut self.x, &mut self.u);
            iterations = it + 1;
        }
        // The multipliers of the unscaled problem, where the KKT residual reads them.
        let sol = &mut self.qp.sol;
        sol.nu = SVector::zeros();
        sol.pi[0] = SVector::zeros();
        sol.bound_x[0] = SVector::zeros();
        for k in 0..n {
            let o = at::<NX, NU>(k);
            sol.pi[k + 1] = b.lam[k + 1] / scale;
            for i in 0..NU {
                sol.bound_u[k][i] = b.yd[o + i] / scale;
            }
            for i in 0..NX {
                sol.bound_x[k + 1][i] = b.yd[o + NU + i] / scale;
            }
        }
        (status, iterations, factorizations)
    }
}
