//! Newton systems of an outer nonlinear interior point on `RiccatiQp`'s Riccati recursion: the
//! equality-constrained LQ problem in the step, with a caller's diagonal (barrier terms plus an
//! inertia correction), gradient and dynamics offsets, and no boxes or terminal equality.
//!
//! The factorization is strict: a pivot `Quu_k` that is not positive definite makes it fail
//! instead of being shifted, because the caller reads that as the wrong inertia of the KKT
//! matrix (the reduced Hessian is positive definite exactly when every pivot is) and corrects
//! the whole Hessian itself.

use nalgebra::SVector;

use super::RiccatiQp;

impl<const NX: usize, const NU: usize> RiccatiQp<NX, NU> {
    /// Factorizes the stages' Hessian blocks plus the diagonals `diag_x[k]` (states, k ≥ 1) and
    /// `diag_u[k]`. False: some pivot is not positive definite (or not finite).
    pub fn newton_factorize(
        &mut self,
        diag_x: &[SVector<f64, NX>],
        diag_u: &[SVector<f64, NU>],
    ) -> bool {
        let n = self.horizon;
        self.fixing = false;
        self.terminal_mask = [false; NX];
        self.dx[0] = SVector::zeros();
        self.dx[1..=n].copy_from_slice(&diag_x[1..=n]);
        self.du.copy_from_slice(&diag_u[..n]);
        let strict = std::mem::replace(&mut self.strict, true);
        let ok = self.factorize();
        self.strict = strict;
        ok
    }

    /// Solves the factorized system for the gradients `grad_x[k]` (k ≥ 1), `grad_u[k]` and the
    /// dynamics offsets `defect[k]` (`dx_{k+1} = A dx_k + B du_k + defect_k`, `dx_0 = 0`). The
    /// step is in `sol.x`, `sol.u`; the dynamics multipliers of the solution (not their step) in
    /// `sol.pi`. False if the solution is not finite.
    pub fn newton_solve(
        &mut self,
        grad_x: &[SVector<f64, NX>],
        grad_u: &[SVector<f64, NU>],
        defect: &[SVector<f64, NX>],
    ) -> bool {
        let n = self.horizon;
        self.gx[0] = SVector::zeros();
        self.gx[1..=n].copy_from_slice(&grad_x[1..=n]);
        self.gu.copy_from_slice(&grad_u[..n]);
        self.defect.copy_from_slice(&defect[..n]);
        self.solve_newton();
        if !self.newton_is_finite() {
            return false;
        }
        self.sol.x.copy_from_slice(&self.tx);
        self.sol.u.copy_from_slice(&self.tu);
        self.sol.pi.copy_from_slice(&self.tpi);
        true
    }
}
