//! The Riccati recursion of `RiccatiQp`: the backward factorization of a Newton matrix (the
//! Hessian plus the interior point's barrier diagonal, with the active-set phase's fixed inputs
//! taken out), the linear backward pass and forward rollout, and the terminal equality.
//!
//! The terminal equality is enforced exactly in every Newton system through its multiplier ν: the
//! map ν → x_N is affine, its slope is computed once per factorization.

use nalgebra::{SMatrix, SVector};
use nrb_core::linalg::SmallCholesky as Chol;

use super::{RiccatiQp, has_fixed};

impl<const NX: usize, const NU: usize> RiccatiQp<NX, NU> {
    /// Backward Riccati factorization of the Newton matrix (Hessian + barrier diagonal).
    pub(super) fn factorize(&mut self) -> bool {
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
    pub(super) fn factorize_below(&mut self, top: usize) -> bool {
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
    pub(super) fn terminal_sensitivity(&mut self) -> bool {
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
    pub(super) fn solve_newton(&mut self) -> SVector<f64, NX> {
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

    /// A NaN or infinity anywhere makes the sum non-finite: one pass of additions instead of a
    /// test per element.
    pub(super) fn newton_is_finite(&self) -> bool {
        let mut sum = 0.0;
        for k in 0..=self.horizon {
            sum += self.tx[k].sum() + self.tpi[k].sum();
            if k < self.horizon {
                sum += self.tu[k].sum();
            }
        }
        sum.is_finite()
    }
}
