//! The active-set phase of `RiccatiQp`: a primal-dual active-set method on the input boxes, each
//! round a Riccati solve with the saturated inputs fixed (most tracking and steering QPs end
//! there), and its working set, kept between the QPs of one SQP solve, shifted with the receding
//! horizon and forgotten for a new problem.

use nalgebra::SVector;

use super::{QpMethod, RiccatiQp, has_fixed};

/// Riccati solves the active-set phase may spend before it hands a QP to the interior point.
const ACTIVE_SET_ROUNDS: usize = 8;

/// How the active-set phase ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ActiveSet {
    Solved,
    /// A Riccati pivot was not positive definite.
    NotConvex,
    /// A state box, an unreachable terminal constraint, non-finite numbers or too many rounds.
    Undecided,
}

impl<const NX: usize, const NU: usize> RiccatiQp<NX, NU> {
    /// The active-set phase: a primal-dual active-set method (Hintermüller, Ito & Kunisch) on
    /// the input boxes, each round one Riccati solve with the inputs of the working set fixed at
    /// their bounds. The first round has an empty working set (or, when the bound pattern is
    /// unchanged, the one the last solved QP ended with, or shifted from the last tracking step:
    /// a phase that does not finish puts back the set it started from) and is the
    /// equality-constrained minimizer. A round whose free
    /// inputs and states keep their boxes and whose fixed inputs have multipliers of the right
    /// sign is a KKT point of a problem that is strictly convex on the free inputs (every pivot
    /// positive definite), so it is the QP's solution and the interior point is not needed.
    /// Otherwise the working set is updated (violated bounds in, wrong-signed multipliers out).
    /// A state box that the solution would cross, a pivot that is not positive definite, or no
    /// agreement within a few rounds hands the QP to the interior point.
    pub(super) fn try_active_set(&mut self, warm: bool) -> ActiveSet {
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
        self.fixed_start.copy_from_slice(&self.fixed);
        let strict = self.strict;
        self.strict = self.method != QpMethod::ShiftedActiveSet;
        let primal_tol = self.tolerance;
        let dual_tol = self.tolerance * self.scale();
        let mut outcome = ActiveSet::Undecided;
        // Stages at and above `top` are factorized already for the current working set.
        let mut top = n + 1;
        let mut rounds = 0;
        for round in 0..ACTIVE_SET_ROUNDS {
            rounds = round + 1;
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
            // What this phase ended with is no guess worth keeping, but the set it started from
            // (usually the one the last solved QP ended with) is: the SQP's exact-Hessian QP fails in
            // over half of the bicycle's iterations, and the convexified QP of the same
            // linearization that follows it then found the saturated inputs again from an empty
            // set (5 Riccati solves per QP on average, 2.9 from the restored set).
            self.fixed.copy_from_slice(&self.fixed_start);
            // The Riccati solves it spent (a solved QP counts the rounds after the first), not
            // the count an earlier QP left: the statistics of a solve must not depend on which
            // problems the solver saw before.
            self.sol.iterations = rounds;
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
    pub(super) fn keep_active_set(&mut self) {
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
}
