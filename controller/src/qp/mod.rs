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
//! Infinite bounds are absent bounds.
//!
//! This file holds the types, the workspaces and the `solve` driver; the methods are in
//! `riccati` (the Riccati recursion that solves the linear systems of both methods),
//! `active_set` (the active-set phase and its working set) and `interior_point` (Mehrotra's
//! interior point).

mod active_set;
mod interior_point;
mod newton;
mod riccati;

use nalgebra::{SMatrix, SVector};

use crate::boxes::Side;

use active_set::ActiveSet;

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
    /// The working set an active-set phase started from, restored when it does not finish.
    fixed_start: Vec<SVector<f64, NU>>,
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
            fixed_start: vec![SVector::zeros(); horizon],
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
        self.interior_point(same_pattern)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nrb_core::math;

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
                    -0.2 * math::sin(th),
                    0.0,
                    1.0,
                    0.2 * math::cos(th),
                    0.0,
                    0.0,
                    1.0,
                );
                st.b = SMatrix::<f64, 3, 2>::new(
                    0.2 * math::cos(th),
                    0.0,
                    0.2 * math::sin(th),
                    0.0,
                    0.0,
                    0.2,
                );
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
