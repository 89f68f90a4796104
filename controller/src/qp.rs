//! `RiccatiQp`: the structured QP inside each SQP iteration — a stage-wise linear-quadratic problem
//! with box constraints on states and inputs and an optional terminal equality — solved first by
//! a primal-dual active-set method on the input boxes (a few Riccati solves with the saturated
//! inputs fixed; most tracking and steering QPs end there), and otherwise by a primal-dual
//! interior point (Mehrotra predictor-corrector) whose Newton systems are solved by a Riccati
//! recursion, so an iteration costs O(N (n + m)³) rather than a sparse factorization.
//!
//! The problem, for stages k = 0 … N (x_0 is fixed at 0: it is a deviation from the SQP iterate):
//!
//! ```text
//! min  Σ_{k<N} ½ [x;u]ᵀ [[Q_k, S_kᵀ], [S_k, R_k]] [x;u] + q_kᵀ x + r_kᵀ u  +  ½ x_Nᵀ Q_N x_N + q_Nᵀ x_N
//! s.t. x_{k+1} = A_k x_k + B_k u_k + c_k,   x_0 = 0,
//!      xl_k ≤ x_k ≤ xu_k (k ≥ 1),  ul_k ≤ u_k ≤ uu_k,   x_N[i] = e_i for i in the terminal set.
//! ```
//!
//! Infinite bounds are absent bounds. Each interior-point Newton system is itself an
//! equality-constrained LQ problem in the *step* (Hessian plus the barrier diagonal, the residuals
//! as gradient and dynamics offsets), which is what a Riccati recursion solves. Working in the
//! step rather than the next iterate matters: the barrier diagonal grows like 1/μ, and `D z` terms
//! would cancel catastrophically. The terminal equality is enforced exactly in every Newton system
//! through its multiplier ν: the map ν → x_N is affine, its slope is computed once per
//! factorization.

use nalgebra::{SMatrix, SVector};
use nrb_core::linalg::SmallCholesky as Chol;

use crate::boxes::Side;

/// One stage's data. Stage N uses only `q`, `qv`, `xl`, `xu`.
#[derive(Debug, Clone, Copy)]
pub struct Stage<const NX: usize, const NU: usize> {
    pub a: SMatrix<f64, NX, NX>,
    pub b: SMatrix<f64, NX, NU>,
    pub c: SVector<f64, NX>,
    pub q: SMatrix<f64, NX, NX>,
    pub r: SMatrix<f64, NU, NU>,
    pub s: SMatrix<f64, NU, NX>,
    pub qv: SVector<f64, NX>,
    pub rv: SVector<f64, NU>,
    pub xl: SVector<f64, NX>,
    pub xu: SVector<f64, NX>,
    pub ul: SVector<f64, NU>,
    pub uu: SVector<f64, NU>,
}

impl<const NX: usize, const NU: usize> Stage<NX, NU> {
    pub fn zeros() -> Self {
        Self {
            a: SMatrix::zeros(),
            b: SMatrix::zeros(),
            c: SVector::zeros(),
            q: SMatrix::zeros(),
            r: SMatrix::zeros(),
            s: SMatrix::zeros(),
            qv: SVector::zeros(),
            rv: SVector::zeros(),
            xl: SVector::repeat(f64::NEG_INFINITY),
            xu: SVector::repeat(f64::INFINITY),
            ul: SVector::repeat(f64::NEG_INFINITY),
            uu: SVector::repeat(f64::INFINITY),
        }
    }
}

/// How a QP solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    Solved,
    MaxIterations,
    /// The terminal constraint is not reachable (its sensitivity is singular), or a Riccati pivot
    /// could not be made positive definite: the problem (as linearized) is infeasible.
    Singular,
    NonFinite,
}

/// Riccati solves the active-set phase may spend before it hands a QP to the interior point.
const ACTIVE_SET_ROUNDS: usize = 8;

/// How [`RiccatiQp::solve`] goes about a QP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpMethod {
    /// The active-set phase (pivots must be positive definite), then the interior point if it
    /// does not finish. The default.
    ActiveSetThenInteriorPoint,
    /// The active-set phase alone, shifting pivots that are not positive definite (a
    /// regularization of that stage's inputs); a QP it does not finish ends `MaxIterations`.
    ShiftedActiveSet,
    /// The interior point alone (for comparisons).
    InteriorPoint,
}

/// How the active-set phase ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ActiveSet {
    Solved,
    /// A Riccati pivot was not positive definite.
    NotConvex,
    /// A state box, an unreachable terminal constraint, non-finite numbers or too many rounds.
    Undecided,
}

fn has_fixed<const NU: usize>(fixed: &SVector<f64, NU>) -> bool {
    fixed.iter().any(|f| *f != 0.0)
}

/// Solution and multipliers of the last solve.
#[derive(Debug, Clone)]
pub struct QpSolution<const NX: usize, const NU: usize> {
    pub x: Vec<SVector<f64, NX>>,
    pub u: Vec<SVector<f64, NU>>,
    /// Multiplier of the dynamics into stage k (index 0: of the initial condition).
    pub pi: Vec<SVector<f64, NX>>,
    /// Bound multipliers `λ_upper − λ_lower` per stage.
    pub bound_x: Vec<SVector<f64, NX>>,
    pub bound_u: Vec<SVector<f64, NU>>,
    /// Terminal equality multipliers (zero where unconstrained).
    pub nu: SVector<f64, NX>,
    pub iterations: usize,
}

/// The solver and its workspaces, sized for horizon `N` at construction; a solve allocates
/// nothing.
#[derive(Debug, Clone)]
pub struct RiccatiQp<const NX: usize, const NU: usize> {
    horizon: usize,
    pub stages: Vec<Stage<NX, NU>>,
    /// Terminal equality: `terminal_mask[i]` ⇒ `x_N[i] = terminal_value[i]`.
    pub terminal_mask: [bool; NX],
    pub terminal_value: SVector<f64, NX>,
    pub tolerance: f64,
    pub max_iterations: usize,
    /// Pivots that needed a shift in the last solve (0 for a convex QP).
    pub regularized: usize,
    /// Refuse (as `Singular`) instead of shifting a pivot that is not positive definite.
    pub strict: bool,
    /// Start the interior point from the last solved QP's multipliers (same bound pattern).
    pub warm_start: bool,
    /// Which of the two methods a solve uses (see [`QpMethod`]).
    pub method: QpMethod,
    warm_valid: bool,
    // Factorization of the current Newton matrix.
    p: Vec<SMatrix<f64, NX, NX>>,
    gain: Vec<SMatrix<f64, NU, NX>>,
    quu_l: Vec<SMatrix<f64, NU, NU>>,
    qux: Vec<SMatrix<f64, NU, NX>>,
    sens_inv: SMatrix<f64, NX, NX>,
    // Barrier diagonal and shifted gradient of the current Newton system.
    dx: Vec<SVector<f64, NX>>,
    du: Vec<SVector<f64, NU>>,
    gx: Vec<SVector<f64, NX>>,
    gu: Vec<SVector<f64, NU>>,
    /// Dynamics defect of the current iterate (the offset of the step's dynamics).
    defect: Vec<SVector<f64, NX>>,
    pv: Vec<SVector<f64, NX>>,
    kv: Vec<SVector<f64, NU>>,
    // Interior-point variables of the boxes, per stage (state boxes of stage 0 are unused:
    // x_0 is fixed).
    xl: Vec<Side<NX>>,
    xu: Vec<Side<NX>>,
    ul: Vec<Side<NU>>,
    uu: Vec<Side<NU>>,
    /// Number of finite bounds.
    bound_count: usize,
    // Newton solution: the primal step, and the dynamics multipliers of the next iterate.
    tx: Vec<SVector<f64, NX>>,
    tu: Vec<SVector<f64, NU>>,
    tpi: Vec<SVector<f64, NX>>,
    /// Active-set phase: per stage and input, −1 fixed at its lower bound, +1 at its upper, 0
    /// free. Kept between solves as the next solve's first guess.
    fixed: Vec<SVector<f64, NU>>,
    /// `Quu[:, F] u_F` of the fixed inputs, per stage (their coupling into the free ones).
    coupling: Vec<SVector<f64, NU>>,
    /// The active-set phase is running: `fixed` applies (the interior point ignores it).
    fixing: bool,
    /// Solves that the active-set phase finished without the interior point (statistics).
    pub active_set_solves: usize,
    pub sol: QpSolution<NX, NU>,
}

impl<const NX: usize, const NU: usize> RiccatiQp<NX, NU> {
    pub fn new(horizon: usize) -> Self {
        let n1 = horizon + 1;
        Self {
            horizon,
            stages: vec![Stage::zeros(); n1],
            terminal_mask: [false; NX],
            terminal_value: SVector::zeros(),
            tolerance: 1e-10,
            max_iterations: 80,
            regularized: 0,
            strict: false,
            warm_start: false,
            method: QpMethod::ActiveSetThenInteriorPoint,
            warm_valid: false,
            p: vec![SMatrix::zeros(); n1],
            gain: vec![SMatrix::zeros(); horizon],
            quu_l: vec![SMatrix::zeros(); horizon],
            qux: vec![SMatrix::zeros(); horizon],
            sens_inv: SMatrix::identity(),
            dx: vec![SVector::zeros(); n1],
            du: vec![SVector::zeros(); horizon],
            gx: vec![SVector::zeros(); n1],
            gu: vec![SVector::zeros(); horizon],
            defect: vec![SVector::zeros(); horizon],
            pv: vec![SVector::zeros(); n1],
            kv: vec![SVector::zeros(); horizon],
            xl: vec![Side::new(true); n1],
            xu: vec![Side::new(false); n1],
            ul: vec![Side::new(true); horizon],
            uu: vec![Side::new(false); horizon],
            bound_count: 0,
            tx: vec![SVector::zeros(); n1],
            tu: vec![SVector::zeros(); horizon],
            tpi: vec![SVector::zeros(); n1],
            fixed: vec![SVector::zeros(); horizon],
            coupling: vec![SVector::zeros(); horizon],
            fixing: false,
            active_set_solves: 0,
            sol: QpSolution {
                x: vec![SVector::zeros(); n1],
                u: vec![SVector::zeros(); horizon],
                pi: vec![SVector::zeros(); n1],
                bound_x: vec![SVector::zeros(); n1],
                bound_u: vec![SVector::zeros(); horizon],
                nu: SVector::zeros(),
                iterations: 0,
            },
        }
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    fn has_terminal(&self) -> bool {
        self.terminal_mask.iter().any(|m| *m)
    }

    /// Loads each stage's bounds into the interior-point sides. The bound pattern of an SQP's
    /// QPs does not change, so the multipliers kept in the sides can warm-start the next solve.
    fn collect_bounds(&mut self) -> bool {
        let n = self.horizon;
        let mut count = 0;
        let mut same = true;
        for k in 0..=n {
            let st = self.stages[k];
            if k > 0 {
                let (before_l, before_u) = (self.xl[k].mask_count(), self.xu[k].mask_count());
                let cl = self.xl[k].set_bounds(&st.xl);
                let cu = self.xu[k].set_bounds(&st.xu);
                same &= cl == before_l && cu == before_u;
                count += cl + cu;
            }
            if k < n {
                let (before_l, before_u) = (self.ul[k].mask_count(), self.uu[k].mask_count());
                let cl = self.ul[k].set_bounds(&st.ul);
                let cu = self.uu[k].set_bounds(&st.uu);
                same &= cl == before_l && cu == before_u;
                count += cl + cu;
            }
        }
        self.bound_count = count;
        same
    }

    /// Backward Riccati factorization of the Newton matrix (Hessian + barrier diagonal).
    fn factorize(&mut self) -> bool {
        let n = self.horizon;
        let mut pn = self.stages[n].q;
        for i in 0..NX {
            pn[(i, i)] += self.dx[n][i];
        }
        self.p[n] = pn;
        self.factorize_below(n)
    }

    /// Stages `top − 1` down to 0 of the factorization, `p[top]` given: the cost-to-go above a
    /// stage does not depend on it, so a change of stages below `top` keeps the rest.
    fn factorize_below(&mut self, top: usize) -> bool {
        for k in (0..top).rev() {
            let st = &self.stages[k];
            let pa = self.p[k + 1] * st.a;
            let pb = self.p[k + 1] * st.b;
            let mut quu = st.r + st.b.transpose() * pb;
            for i in 0..NU {
                quu[(i, i)] += self.du[k][i];
            }
            let qux = st.s + st.b.transpose() * pa;
            let mut qxx = st.q + st.a.transpose() * pa;
            for i in 0..NX {
                qxx[(i, i)] += self.dx[k][i];
            }
            // Inputs fixed at a bound leave the stage problem: their rows and columns of Quu
            // become the identity and their rows of Qux vanish, so the gain leaves them at zero
            // and the linear pass sets them to their bound (`solve_linear`).
            let mut qux_free = qux;
            if self.fixing && has_fixed(&self.fixed[k]) {
                let fix = self.fixed[k];
                let mut value = SVector::<f64, NU>::zeros();
                for i in 0..NU {
                    if fix[i] < 0.0 {
                        value[i] = st.ul[i];
                    } else if fix[i] > 0.0 {
                        value[i] = st.uu[i];
                    }
                }
                self.coupling[k] = quu * value;
                for i in 0..NU {
                    if fix[i] != 0.0 {
                        for j in 0..NU {
                            quu[(i, j)] = 0.0;
                            quu[(j, i)] = 0.0;
                        }
                        quu[(i, i)] = 1.0;
                        for j in 0..NX {
                            qux_free[(i, j)] = 0.0;
                        }
                    }
                }
            }
            let chol = match Chol::new(&quu) {
                Some(c) => c,
                None if self.strict => return false,
                None => {
                    // A nonconvex stage (the SQP passes the exact Lagrangian Hessian): shift this
                    // pivot just enough to be positive definite. Near a solution the barrier terms of
                    // the active bounds make the shift unnecessary, and Newton's step is exact again.
                    // Gershgorin's bound on the smallest eigenvalue (generic in NU, and cheap).
                    let lo = (0..NU)
                        .map(|i| {
                            quu[(i, i)]
                                - (0..NU)
                                    .filter(|&j| j != i)
                                    .map(|j| quu[(i, j)].abs())
                                    .sum::<f64>()
                        })
                        .fold(f64::INFINITY, f64::min);
                    if !lo.is_finite() {
                        return false;
                    }
                    let delta = (-lo).max(0.0) + 1e-8 * quu.amax().max(1.0);
                    for i in 0..NU {
                        quu[(i, i)] += delta;
                    }
                    self.regularized += 1;
                    match Chol::new(&quu) {
                        Some(c) => c,
                        None => return false,
                    }
                }
            };
            let gain = -chol.solve_matrix(&qux_free);
            let mut pk = qxx + qux.transpose() * gain;
            for i in 0..NX {
                for j in (i + 1)..NX {
                    let v = 0.5 * (pk[(i, j)] + pk[(j, i)]);
                    pk[(i, j)] = v;
                    pk[(j, i)] = v;
                }
            }
            self.quu_l[k] = *chol.l();
            self.qux[k] = qux;
            self.gain[k] = gain;
            self.p[k] = pk;
        }
        true
    }

    /// `Quu_k⁻¹ v` from the stored Cholesky factor.
    fn quu_solve(&self, k: usize, v: &SVector<f64, NU>) -> SVector<f64, NU> {
        Chol::from_l(self.quu_l[k]).solve(v)
    }

    /// Linear backward pass and forward rollout into `tx`, `tu`, `tpi`, for the current shifted
    /// gradient (`homogeneous`: zero gradient and offsets) with terminal linear term `+ extra`.
    fn solve_linear(&mut self, extra: &SVector<f64, NX>, homogeneous: bool) {
        let n = self.horizon;
        let zero_x = SVector::<f64, NX>::zeros();
        let zero_u = SVector::<f64, NU>::zeros();
        self.pv[n] = if homogeneous { zero_x } else { self.gx[n] } + extra;
        for k in (0..n).rev() {
            let st = &self.stages[k];
            let c = if homogeneous { zero_x } else { self.defect[k] };
            let pc = self.p[k + 1] * c + self.pv[k + 1];
            let (gx, gu) = if homogeneous {
                (zero_x, zero_u)
            } else {
                (self.gx[k], self.gu[k])
            };
            let mut hu = gu + st.b.transpose() * pc;
            if self.fixing && has_fixed(&self.fixed[k]) {
                // Free inputs see the fixed ones through Quu; a fixed one solves `u_i = bound`
                // (zero in the homogeneous pass). With the full Qux below, `pv` is the exact
                // linear term of the cost-to-go.
                let fix = self.fixed[k];
                for i in 0..NU {
                    if fix[i] == 0.0 {
                        if !homogeneous {
                            hu[i] += self.coupling[k][i];
                        }
                    } else if homogeneous {
                        hu[i] = 0.0;
                    } else {
                        hu[i] = -if fix[i] < 0.0 { st.ul[i] } else { st.uu[i] };
                    }
                }
            }
            let kk = -self.quu_solve(k, &hu);
            self.pv[k] = gx + st.a.transpose() * pc + self.qux[k].transpose() * kk;
            self.kv[k] = kk;
        }
        self.tx[0] = zero_x;
        for k in 0..n {
            let st = &self.stages[k];
            let u = self.gain[k] * self.tx[k] + self.kv[k];
            self.tu[k] = u;
            let c = if homogeneous { zero_x } else { self.defect[k] };
            self.tx[k + 1] = st.a * self.tx[k] + st.b * u + c;
        }
        for k in 0..=n {
            self.tpi[k] = self.p[k] * self.tx[k] + self.pv[k];
        }
    }

    /// Inverse of the terminal sensitivity `∂x_N[mask] / ∂ν[mask]` (identity off the mask).
    fn terminal_sensitivity(&mut self) -> bool {
        if !self.has_terminal() {
            return true;
        }
        let mut sens = SMatrix::<f64, NX, NX>::identity();
        for j in 0..NX {
            if !self.terminal_mask[j] {
                continue;
            }
            let mut e = SVector::<f64, NX>::zeros();
            e[j] = 1.0;
            self.solve_linear(&e, true);
            for i in 0..NX {
                if self.terminal_mask[i] {
                    sens[(i, j)] = self.tx[self.horizon][i];
                }
            }
        }
        match sens.try_inverse() {
            Some(inv) => {
                self.sens_inv = inv;
                true
            }
            None => false,
        }
    }

    /// Newton solve with the terminal equality exact. Returns ν.
    fn solve_newton(&mut self) -> SVector<f64, NX> {
        let zero = SVector::<f64, NX>::zeros();
        self.solve_linear(&zero, false);
        if !self.has_terminal() {
            return zero;
        }
        let xn = self.tx[self.horizon];
        let mut rhs = SVector::<f64, NX>::zeros();
        let current = self.sol.x[self.horizon];
        for i in 0..NX {
            if self.terminal_mask[i] {
                rhs[i] = self.terminal_value[i] - current[i] - xn[i];
            }
        }
        let nu = self.sens_inv * rhs;
        self.solve_linear(&nu, false);
        nu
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

    fn scale(&self) -> f64 {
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

    /// A NaN or infinity anywhere makes the sum non-finite: one pass of additions instead of a
    /// test per element.
    fn newton_is_finite(&self) -> bool {
        let mut sum = 0.0;
        for k in 0..=self.horizon {
            sum += self.tx[k].sum() + self.tpi[k].sum();
            if k < self.horizon {
                sum += self.tu[k].sum();
            }
        }
        sum.is_finite()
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

    /// The active-set phase: a primal-dual active-set method (Hintermüller, Ito & Kunisch) on
    /// the input boxes, each round one Riccati solve with the inputs of the working set fixed at
    /// their bounds. The first round has an empty working set (or, when the bound pattern is
    /// unchanged, the last solve's) and is the equality-constrained minimizer. A round whose free
    /// inputs and states keep their boxes and whose fixed inputs have multipliers of the right
    /// sign is a KKT point of a problem that is strictly convex on the free inputs (every pivot
    /// positive definite), so it is the QP's solution and the interior point is not needed.
    /// Otherwise the working set is updated (violated bounds in, wrong-signed multipliers out).
    /// A state box that the solution would cross, a pivot that is not positive definite, or no
    /// agreement within a few rounds hands the QP to the interior point.
    fn try_active_set(&mut self, warm: bool) -> ActiveSet {
        let n = self.horizon;
        for k in 0..=n {
            let st = &self.stages[k];
            self.dx[k] = SVector::zeros();
            self.gx[k] = st.qv;
            if k < n {
                self.du[k] = SVector::zeros();
                self.gu[k] = st.rv;
                self.defect[k] = st.c;
            }
        }
        if !warm {
            self.forget_active_set();
        }
        let strict = self.strict;
        self.strict = self.method != QpMethod::ShiftedActiveSet;
        let primal_tol = self.tolerance;
        let dual_tol = self.tolerance * self.scale();
        let mut outcome = ActiveSet::Undecided;
        // Stages at and above `top` are factorized already for the current working set.
        let mut top = n + 1;
        for round in 0..ACTIVE_SET_ROUNDS {
            self.fixing = self.fixed.iter().any(has_fixed);
            let factorized = if top > n {
                self.factorize()
            } else {
                self.factorize_below(top)
            };
            if !factorized {
                outcome = ActiveSet::NotConvex;
                break;
            }
            if !self.terminal_sensitivity() {
                break;
            }
            let nu = self.solve_newton();
            if !self.newton_is_finite() {
                break;
            }
            let states_inside = (1..=n).all(|k| {
                let (st, x) = (&self.stages[k], &self.tx[k]);
                (0..NX).all(|i| x[i] >= st.xl[i] - primal_tol && x[i] <= st.xu[i] + primal_tol)
            });
            if !states_inside {
                break;
            }
            let mut changed = false;
            top = 0;
            for k in 0..n {
                let st = &self.stages[k];
                let u = self.tu[k];
                // The Lagrangian's gradient in u_k without the bounds: at a fixed lower bound
                // its multiplier is `g`, at an upper one `−g`.
                let g = st.r * u + st.s * self.tx[k] + st.rv + st.b.transpose() * self.tpi[k + 1];
                let mut bound = SVector::<f64, NU>::zeros();
                for i in 0..NU {
                    let f = self.fixed[k][i];
                    let next = if f < 0.0 {
                        if g[i] >= -dual_tol { -1.0 } else { 0.0 }
                    } else if f > 0.0 {
                        if g[i] <= dual_tol { 1.0 } else { 0.0 }
                    } else if u[i] < st.ul[i] - primal_tol {
                        -1.0
                    } else if u[i] > st.uu[i] + primal_tol {
                        1.0
                    } else {
                        0.0
                    };
                    if f != 0.0 {
                        bound[i] = -g[i];
                    }
                    if next != f {
                        changed = true;
                        top = k + 1;
                    }
                    self.fixed[k][i] = next;
                }
                self.sol.bound_u[k] = bound;
            }
            if !changed {
                for k in 0..=n {
                    self.sol.x[k] = self.tx[k];
                    self.sol.pi[k] = self.tpi[k];
                    self.sol.bound_x[k] = SVector::zeros();
                    if k < n {
                        self.sol.u[k] = self.tu[k];
                    }
                }
                self.sol.nu = nu;
                self.sol.iterations = round;
                outcome = ActiveSet::Solved;
                break;
            }
        }
        self.fixing = false;
        self.strict = strict;
        if outcome != ActiveSet::Solved {
            // Not a guess worth keeping for the next solve.
            self.forget_active_set();
        }
        outcome
    }

    /// The next solve's active-set phase starts from an empty working set: a new problem, whose
    /// solution must not depend on which problems this solver saw before.
    pub fn forget_active_set(&mut self) {
        self.fixed.fill(SVector::zeros());
    }

    /// The receding-horizon shift of the working set (stage k + 1 becomes stage k).
    pub fn shift_active_set(&mut self) {
        if let Some(&last) = self.fixed.last() {
            self.fixed.rotate_left(1);
            if let Some(end) = self.fixed.last_mut() {
                *end = last;
            }
        }
    }

    /// The interior point's active input bounds (multiplier above slack) become the working set
    /// the next solve's active-set phase starts from: the next QP of an SQP (or its second-order
    /// correction) is usually solved by it in one round, where the bare Hessian of the first
    /// round would not even be positive definite without the saturated inputs fixed.
    fn keep_active_set(&mut self) {
        for k in 0..self.horizon {
            let (lo, up) = (&self.ul[k], &self.uu[k]);
            for i in 0..NU {
                self.fixed[k][i] = if lo.is_active(i) {
                    -1.0
                } else if up.is_active(i) {
                    1.0
                } else {
                    0.0
                };
            }
        }
    }

    /// The QP's objective at `self.sol`.
    pub fn objective(&self) -> f64 {
        let n = self.horizon;
        (0..=n)
            .map(|k| {
                let (st, x) = (&self.stages[k], self.sol.x[k]);
                let mut j = 0.5 * x.dot(&(st.q * x)) + st.qv.dot(&x);
                if k < n {
                    let u = self.sol.u[k];
                    j += 0.5 * u.dot(&(st.r * u)) + st.rv.dot(&u) + u.dot(&(st.s * x));
                }
                j
            })
            .sum()
    }

    /// Solves the QP. The solution and multipliers are in `self.sol`.
    pub fn solve(&mut self) -> QpStatus {
        let n = self.horizon;
        self.regularized = 0;
        let same_pattern = self.collect_bounds();
        for k in 0..=n {
            self.sol.x[k] = SVector::zeros();
            self.sol.pi[k] = SVector::zeros();
            if k < n {
                self.sol.u[k] = SVector::zeros();
            }
        }
        self.sol.nu = SVector::zeros();
        if self.method != QpMethod::InteriorPoint {
            match self.try_active_set(same_pattern) {
                ActiveSet::Solved => {
                    self.active_set_solves += 1;
                    // The sides keep the last interior-point multipliers, which no longer
                    // describe this solution.
                    self.warm_valid = false;
                    return QpStatus::Solved;
                }
                // A strict solve refuses a Hessian that is not positive definite on the free
                // inputs; the interior point's barrier terms could hide that for a while, but
                // the caller convexifies instead.
                ActiveSet::NotConvex if self.strict => return QpStatus::Singular,
                _ if self.method == QpMethod::ShiftedActiveSet => return QpStatus::MaxIterations,
                _ => {}
            }
        }
        self.regularized = 0;
        // z = 0 is the SQP iterate, inside its bounds: slacks at the distance to each bound, kept
        // off zero. Multipliers start at 1, or (warm start) at the previous QP's, so that bounds
        // that were active start with a large barrier term and the first Newton systems already
        // see the curvature the active set adds.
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
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A double integrator with a box on the input and on the position: the QP solution must be
    /// feasible, satisfy the dynamics and meet the KKT conditions with non-negative multipliers.
    #[test]
    fn double_integrator_with_bounds() {
        let n = 20;
        let mut qp = RiccatiQp::<2, 1>::new(n);
        for k in 0..=n {
            let st = &mut qp.stages[k];
            st.a = SMatrix::<f64, 2, 2>::new(1.0, 0.1, 0.0, 1.0);
            st.b = SMatrix::<f64, 2, 1>::new(0.005, 0.1);
            st.c = SVector::<f64, 2>::new(0.0, 0.0);
            if k == 0 {
                // Start at position −1 (as an offset through the first dynamics step).
                st.c = SVector::<f64, 2>::new(-1.0, 0.0);
            }
            st.q = SMatrix::<f64, 2, 2>::identity() * 2.0;
            st.r = SMatrix::<f64, 1, 1>::identity() * 0.02;
            st.qv = SVector::<f64, 2>::new(-2.0, 0.0); // target position 1
            st.ul = SVector::<f64, 1>::new(-1.0);
            st.uu = SVector::<f64, 1>::new(1.0);
            st.xl = SVector::<f64, 2>::new(f64::NEG_INFINITY, -0.3);
            st.xu = SVector::<f64, 2>::new(f64::INFINITY, 0.3);
        }
        assert_eq!(qp.solve(), QpStatus::Solved);
        let sol = &qp.sol;
        for k in 0..n {
            assert!(sol.u[k][0] >= -1.0 - 1e-9 && sol.u[k][0] <= 1.0 + 1e-9);
            assert!(sol.x[k + 1][1].abs() <= 0.3 + 1e-9);
        }
        // The speed limit is active somewhere and its multiplier has the right sign.
        let active = (1..=n).any(|k| (sol.x[k][1] - 0.3).abs() < 1e-6 && sol.bound_x[k][1] > 1e-6);
        assert!(active, "speed bound never active");
        assert!(sol.iterations < 40, "{} iterations", sol.iterations);
    }

    #[test]
    fn terminal_equality_is_exact() {
        let n = 15;
        let mut qp = RiccatiQp::<2, 1>::new(n);
        for st in qp.stages.iter_mut() {
            st.a = SMatrix::<f64, 2, 2>::new(1.0, 0.1, 0.0, 1.0);
            st.b = SMatrix::<f64, 2, 1>::new(0.005, 0.1);
            st.q = SMatrix::<f64, 2, 2>::identity() * 0.1;
            st.r = SMatrix::<f64, 1, 1>::identity();
            st.ul = SVector::<f64, 1>::new(-5.0);
            st.uu = SVector::<f64, 1>::new(5.0);
        }
        qp.terminal_mask = [true, true];
        qp.terminal_value = SVector::<f64, 2>::new(0.5, 0.0);
        assert_eq!(qp.solve(), QpStatus::Solved);
        let xn = qp.sol.x[n];
        assert!((xn[0] - 0.5).abs() < 1e-9 && xn[1].abs() < 1e-9, "{xn:?}");
    }

    /// A unicycle-like linearization (heading couples into the position through the speed) with
    /// input boxes tight enough to be active at several stages: the active-set phase must find
    /// the interior point's solution, with multipliers of the right sign, and reuse its working
    /// set on a perturbed copy (the next SQP iteration).
    #[test]
    fn active_set_matches_the_interior_point() {
        let n = 30;
        let build = |qp: &mut RiccatiQp<3, 2>, shift: f64| {
            for k in 0..=n {
                let st = &mut qp.stages[k];
                let th = 0.3 + 0.02 * k as f64;
                st.a = SMatrix::<f64, 3, 3>::new(
                    1.0,
                    0.0,
                    -0.2 * th.sin(),
                    0.0,
                    1.0,
                    0.2 * th.cos(),
                    0.0,
                    0.0,
                    1.0,
                );
                st.b =
                    SMatrix::<f64, 3, 2>::new(0.2 * th.cos(), 0.0, 0.2 * th.sin(), 0.0, 0.0, 0.2);
                st.c = SVector::<f64, 3>::new(0.01, -0.02, 0.0) * (k % 3) as f64;
                st.q = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::<f64, 3>::new(2.0, 2.0, 0.2));
                st.r = SMatrix::<f64, 2, 2>::identity() * 2.0;
                st.qv = SVector::<f64, 3>::new(-4.0 - shift, 3.0, 0.5);
                st.rv = SVector::<f64, 2>::new(0.1, -0.2);
                st.ul = SVector::<f64, 2>::new(-0.3, -0.5);
                st.uu = SVector::<f64, 2>::new(0.4 + shift, 0.5);
            }
        };
        let mut ipm = RiccatiQp::<3, 2>::new(n);
        ipm.method = QpMethod::InteriorPoint;
        let mut ours = RiccatiQp::<3, 2>::new(n);
        for (round, shift) in [0.0, 0.05].into_iter().enumerate() {
            build(&mut ipm, shift);
            build(&mut ours, shift);
            assert_eq!(ipm.solve(), QpStatus::Solved);
            assert_eq!(ours.solve(), QpStatus::Solved);
            assert_eq!(
                ours.active_set_solves,
                round + 1,
                "the active set finished it"
            );
            // Our solution is an exact KKT point: dynamics, stationarity with its multipliers.
            let sol = &ours.sol;
            for k in 0..=n {
                let st = &ours.stages[k];
                let x = sol.x[k];
                if k < n {
                    let u = sol.u[k];
                    let defect = st.a * x + st.b * u + st.c - sol.x[k + 1];
                    assert!(defect.amax() < 1e-12, "stage {k}: defect {defect}");
                    let gu = st.r * u
                        + st.s * x
                        + st.rv
                        + st.b.transpose() * sol.pi[k + 1]
                        + sol.bound_u[k];
                    assert!(gu.amax() < 1e-10, "stage {k}: ∇u {gu}");
                }
                if k > 0 {
                    let mut gx = st.q * x + st.qv - sol.pi[k];
                    if k < n {
                        gx += st.s.transpose() * sol.u[k] + st.a.transpose() * sol.pi[k + 1];
                    }
                    assert!(gx.amax() < 1e-10, "stage {k}: ∇x {gx}");
                }
            }
            let (jo, ji) = (ours.objective(), ipm.objective());
            assert!((jo - ji).abs() <= 1e-8 * ji.abs(), "objective {jo} vs {ji}");
            let mut active = 0;
            for k in 0..n {
                let d = (ours.sol.u[k] - ipm.sol.u[k]).amax();
                assert!(d < 1e-6, "round {round} stage {k}: inputs differ by {d:e}");
                let m = ours.sol.bound_u[k];
                let st = &ours.stages[k];
                for i in 0..2 {
                    let u = ours.sol.u[k][i];
                    assert!(u >= st.ul[i] - 1e-12 && u <= st.uu[i] + 1e-12);
                    if m[i] != 0.0 {
                        active += 1;
                        // λ_upper − λ_lower: positive at the upper bound, negative at the lower.
                        assert!(if u == st.uu[i] {
                            m[i] > 0.0
                        } else {
                            u == st.ul[i] && m[i] < 0.0
                        });
                    }
                }
                let dm = (m - ipm.sol.bound_u[k]).amax();
                assert!(
                    dm < 1e-5,
                    "round {round} stage {k}: multipliers differ by {dm:e}"
                );
            }
            assert!(
                active >= 3,
                "only {active} active bounds: not a test of the active set"
            );
            for k in 0..=n {
                assert!((ours.sol.x[k] - ipm.sol.x[k]).amax() < 1e-6);
                assert!((ours.sol.pi[k] - ipm.sol.pi[k]).amax() < 1e-5);
            }
            if round == 1 {
                assert!(
                    ours.sol.iterations <= 1,
                    "{} rounds from the kept working set",
                    ours.sol.iterations
                );
            }
        }
    }
}
