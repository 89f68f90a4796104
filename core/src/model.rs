//! Motion models: `RobotModel` (unicycle, kinematic bicycle) and `JointModel`, the robot plus the
//! tracked obstacles (static or constant velocity), Euler-discretized, with exact Jacobians.
//!
//! All functions read slices and write into caller-owned slices, so that fixed-size (`SVector`)
//! and preallocated dynamic callers alike evaluate the model without allocating. Jacobians are
//! written column-major (nalgebra's layout): element (i, j) at `out[i + j * rows]`.

use crate::math;
use serde::Serialize;

/// The robot's own dynamics (paper eqs. for the unicycle and the kinematic bicycle).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RobotModel {
    /// State `[x, y, θ]`, input `[v, ω]`.
    Unicycle,
    /// State `[x, y, ψ, v]`, input `[a, δ]`; `ψ̇ = v tan(δ) / L`.
    Bicycle { wheelbase_m: f64 },
}

impl RobotModel {
    pub const fn state_dim(&self) -> usize {
        match self {
            RobotModel::Unicycle => 3,
            RobotModel::Bicycle { .. } => 4,
        }
    }

    pub const fn input_dim(&self) -> usize {
        2
    }

    pub const fn name(&self) -> &'static str {
        match self {
            RobotModel::Unicycle => "unicycle",
            RobotModel::Bicycle { .. } => "bicycle",
        }
    }

    /// Names of the state components, for messages and JSON.
    pub const fn state_names(&self) -> &'static [&'static str] {
        match self {
            RobotModel::Unicycle => &["x", "y", "theta"],
            RobotModel::Bicycle { .. } => &["x", "y", "psi", "v"],
        }
    }

    pub const fn input_names(&self) -> &'static [&'static str] {
        match self {
            RobotModel::Unicycle => &["v", "omega"],
            RobotModel::Bicycle { .. } => &["a", "delta"],
        }
    }

    /// `x⁺ = x + dt · f_c(x, u)`. Writes `state_dim` values.
    #[inline]
    pub fn step(&self, dt: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        self.step_prepared(dt, x, &self.prepare(u), out);
    }

    /// The input-only terms of a step (`tan δ`), for applying one input to many states (sigma
    /// points, shooting nodes) without recomputing them.
    #[inline]
    pub fn prepare(&self, u: &[f64]) -> PreparedInput {
        PreparedInput {
            u: [u[0], u[1]],
            turn_rate_per_speed: match *self {
                RobotModel::Unicycle => 0.0,
                RobotModel::Bicycle { wheelbase_m } => math::tan(u[1]) / wheelbase_m,
            },
        }
    }

    /// [`RobotModel::step`] with the input terms computed by [`RobotModel::prepare`].
    #[inline]
    pub fn step_prepared(&self, dt: f64, x: &[f64], p: &PreparedInput, out: &mut [f64]) {
        let u = p.u;
        match *self {
            RobotModel::Unicycle => {
                let (s, c) = math::sin_cos(x[2]);
                out[0] = x[0] + dt * u[0] * c;
                out[1] = x[1] + dt * u[0] * s;
                out[2] = x[2] + dt * u[1];
            }
            RobotModel::Bicycle { .. } => {
                let (s, c) = math::sin_cos(x[2]);
                out[0] = x[0] + dt * x[3] * c;
                out[1] = x[1] + dt * x[3] * s;
                out[2] = x[2] + dt * x[3] * p.turn_rate_per_speed;
                out[3] = x[3] + dt * u[0];
            }
        }
    }

    /// `∂x⁺/∂x` (column-major, `n × n`, identity included).
    #[inline]
    pub fn jacobian_x(&self, dt: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        let n = self.state_dim();
        out[..n * n].fill(0.0);
        for i in 0..n {
            out[i + i * n] = 1.0;
        }
        match *self {
            RobotModel::Unicycle => {
                let (s, c) = math::sin_cos(x[2]);
                out[2 * n] = -dt * u[0] * s;
                out[1 + 2 * n] = dt * u[0] * c;
            }
            RobotModel::Bicycle { wheelbase_m } => {
                let (s, c) = math::sin_cos(x[2]);
                out[2 * n] = -dt * x[3] * s;
                out[1 + 2 * n] = dt * x[3] * c;
                out[3 * n] = dt * c;
                out[1 + 3 * n] = dt * s;
                out[2 + 3 * n] = dt * math::tan(u[1]) / wheelbase_m;
            }
        }
    }

    /// Second derivatives of `λᵀ x⁺(x, u)`: `∂²/∂x²` (`n × n`), `∂²/∂u∂x` (`m × n`) and `∂²/∂u²`
    /// (`m × m`), column-major. This is the dynamics' curvature in the Hessian of an SQP
    /// Lagrangian with multiplier `λ` on `f(x, u) − x⁺`.
    pub fn hessian_contracted(
        &self,
        dt: f64,
        x: &[f64],
        u: &[f64],
        lambda: &[f64],
    ) -> ContractedHessian {
        let n = self.state_dim();
        let m = self.input_dim();
        let mut h = ContractedHessian::default();
        let (hxx, hux, huu) = (&mut h.xx, &mut h.ux, &mut h.uu);
        let (s, c) = math::sin_cos(x[2]);
        match *self {
            RobotModel::Unicycle => {
                // x⁺ = x + dt v cos θ, y⁺ = y + dt v sin θ.
                hxx[2 + 2 * n] = -dt * u[0] * (lambda[0] * c + lambda[1] * s);
                // (v, θ): row 0 of the m × n block, column 2.
                hux[2 * m] = dt * (-lambda[0] * s + lambda[1] * c);
            }
            RobotModel::Bicycle { wheelbase_m } => {
                let v = x[3];
                hxx[2 + 2 * n] = -dt * v * (lambda[0] * c + lambda[1] * s);
                let psi_v = dt * (-lambda[0] * s + lambda[1] * c);
                hxx[2 + 3 * n] = psi_v;
                hxx[3 + 2 * n] = psi_v;
                let sec = 1.0 / math::cos(u[1]);
                let sec2 = sec * sec;
                // ψ⁺ = ψ + dt v tan δ / L: (δ, v) and (δ, δ).
                hux[1 + 3 * m] = lambda[2] * dt * sec2 / wheelbase_m;
                huu[1 + m] = lambda[2] * dt * v * 2.0 * sec2 * math::tan(u[1]) / wheelbase_m;
            }
        }
        h
    }

    /// Everything an SQP iteration needs of one stage at once — the step, both Jacobians and
    /// the contracted Hessian — with each trigonometric function evaluated once (separately,
    /// the four calls evaluate `sin`/`cos` of the heading four times). Its step is
    /// [`RobotModel::step`]'s bit for bit: an SQP reads the defects at its iterate off the QP
    /// built from it.
    pub fn linearize(&self, dt: f64, x: &[f64], u: &[f64], lambda: &[f64]) -> Linearization {
        let n = self.state_dim();
        let m = self.input_dim();
        let mut out = Linearization::default();
        for i in 0..n {
            out.jx[i + i * n] = 1.0;
        }
        let Linearization {
            step,
            jx,
            ju,
            hessian: h,
        } = &mut out;
        let (s, c) = math::sin_cos(x[2]);
        match *self {
            RobotModel::Unicycle => {
                step[0] = x[0] + dt * u[0] * c;
                step[1] = x[1] + dt * u[0] * s;
                step[2] = x[2] + dt * u[1];
                jx[2 * n] = -dt * u[0] * s;
                jx[1 + 2 * n] = dt * u[0] * c;
                ju[0] = dt * c;
                ju[1] = dt * s;
                ju[2 + n] = dt;
                h.xx[2 + 2 * n] = -dt * u[0] * (lambda[0] * c + lambda[1] * s);
                h.ux[2 * m] = dt * (-lambda[0] * s + lambda[1] * c);
            }
            RobotModel::Bicycle { wheelbase_m } => {
                let v = x[3];
                let cd = math::cos(u[1]);
                let tan = math::tan(u[1]);
                let sec2 = 1.0 / (cd * cd);
                step[0] = x[0] + dt * v * c;
                step[1] = x[1] + dt * v * s;
                // Associated as `step_prepared` does, so the two agree bit for bit.
                step[2] = x[2] + dt * v * (tan / wheelbase_m);
                step[3] = x[3] + dt * u[0];
                jx[2 * n] = -dt * v * s;
                jx[1 + 2 * n] = dt * v * c;
                jx[3 * n] = dt * c;
                jx[1 + 3 * n] = dt * s;
                jx[2 + 3 * n] = dt * tan / wheelbase_m;
                ju[3] = dt;
                ju[2 + n] = dt * v * sec2 / wheelbase_m;
                h.xx[2 + 2 * n] = -dt * v * (lambda[0] * c + lambda[1] * s);
                let psi_v = dt * (-lambda[0] * s + lambda[1] * c);
                h.xx[2 + 3 * n] = psi_v;
                h.xx[3 + 2 * n] = psi_v;
                h.ux[1 + 3 * m] = lambda[2] * dt * sec2 / wheelbase_m;
                h.uu[1 + m] = lambda[2] * dt * v * 2.0 * sec2 * tan / wheelbase_m;
            }
        }
        out
    }

    /// `∂x⁺/∂u` (column-major, `n × 2`).
    #[inline]
    pub fn jacobian_u(&self, dt: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        let n = self.state_dim();
        out[..n * 2].fill(0.0);
        match *self {
            RobotModel::Unicycle => {
                let (s, c) = math::sin_cos(x[2]);
                out[0] = dt * c;
                out[1] = dt * s;
                out[2 + n] = dt;
            }
            RobotModel::Bicycle { wheelbase_m } => {
                let sec = 1.0 / math::cos(u[1]);
                out[3] = dt;
                out[2 + n] = dt * x[3] * sec * sec / wheelbase_m;
            }
        }
    }
}

/// The blocks of [`RobotModel::hessian_contracted`], column-major in the model's sizes (the arrays
/// have room for the largest model).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContractedHessian {
    pub xx: [f64; 16],
    pub ux: [f64; 8],
    pub uu: [f64; 4],
}

/// One stage of [`RobotModel::linearize`], column-major in the model's sizes.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Linearization {
    pub step: [f64; 4],
    /// `∂x⁺/∂x` (`n × n`).
    pub jx: [f64; 16],
    /// `∂x⁺/∂u` (`n × m`).
    pub ju: [f64; 8],
    pub hessian: ContractedHessian,
}

/// An input with its derived terms; see [`RobotModel::prepare`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PreparedInput {
    u: [f64; 2],
    /// `tan δ / L` for the bicycle (0 for the unicycle).
    turn_rate_per_speed: f64,
}

/// The environmental state `Z = [x; X_O]` of the paper: the robot state followed by the position
/// `(x, y)` of each tracked obstacle, which moves at a known constant velocity (zero when static).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointModel {
    pub robot: RobotModel,
    pub dt_s: f64,
    /// Velocity of each tracked obstacle, in joint-state order.
    pub obstacle_velocities_mps: Vec<[f64; 2]>,
}

impl JointModel {
    pub fn robot_dim(&self) -> usize {
        self.robot.state_dim()
    }

    pub fn input_dim(&self) -> usize {
        self.robot.input_dim()
    }

    pub fn tracked_obstacles(&self) -> usize {
        self.obstacle_velocities_mps.len()
    }

    /// `n_z = n + 2 F`.
    pub fn state_dim(&self) -> usize {
        self.robot_dim() + 2 * self.tracked_obstacles()
    }

    /// Index in `Z` of the x coordinate of tracked obstacle `k`.
    pub fn obstacle_index(&self, k: usize) -> usize {
        self.robot_dim() + 2 * k
    }

    /// `f̃(Z, u)` (paper eq. env_st_dynamics) without noise.
    #[inline]
    pub fn step(&self, z: &[f64], u: &[f64], out: &mut [f64]) {
        self.step_prepared(z, &self.robot.prepare(u), out);
    }

    /// [`JointModel::step`] with the input prepared once by [`RobotModel::prepare`].
    #[inline]
    pub fn step_prepared(&self, z: &[f64], u: &PreparedInput, out: &mut [f64]) {
        let n = self.robot_dim();
        self.robot
            .step_prepared(self.dt_s, &z[..n], u, &mut out[..n]);
        for (k, v) in self.obstacle_velocities_mps.iter().enumerate() {
            let i = n + 2 * k;
            out[i] = z[i] + self.dt_s * v[0];
            out[i + 1] = z[i + 1] + self.dt_s * v[1];
        }
    }

    /// `∂f̃/∂Z` (column-major, `n_z × n_z`).
    pub fn jacobian_z(&self, z: &[f64], u: &[f64], out: &mut [f64]) {
        let nz = self.state_dim();
        let n = self.robot_dim();
        out[..nz * nz].fill(0.0);
        for i in n..nz {
            out[i + i * nz] = 1.0;
        }
        // The robot block is the top-left n × n corner; copy it in column by column.
        let mut block = [0.0; 16];
        self.robot.jacobian_x(self.dt_s, &z[..n], u, &mut block);
        for j in 0..n {
            out[j * nz..j * nz + n].copy_from_slice(&block[j * n..j * n + n]);
        }
    }

    /// `∂f̃/∂u` (column-major, `n_z × m`); obstacle rows are zero.
    pub fn jacobian_u(&self, z: &[f64], u: &[f64], out: &mut [f64]) {
        let nz = self.state_dim();
        let n = self.robot_dim();
        let m = self.input_dim();
        out[..nz * m].fill(0.0);
        let mut block = [0.0; 8];
        self.robot.jacobian_u(self.dt_s, &z[..n], u, &mut block);
        for j in 0..m {
            out[j * nz..j * nz + n].copy_from_slice(&block[j * n..j * n + n]);
        }
    }

    /// Position of the robot in `Z`.
    pub fn robot_position(z: &[f64]) -> [f64; 2] {
        [z[0], z[1]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Central differences, the independent check on the hand-written Jacobians.
    fn fd_jacobian(f: &dyn Fn(&[f64], &mut [f64]), x: &[f64], rows: usize) -> Vec<f64> {
        let h = 1e-6;
        let mut out = vec![0.0; rows * x.len()];
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        let (mut fp, mut fm) = (vec![0.0; rows], vec![0.0; rows]);
        for j in 0..x.len() {
            xp[j] = x[j] + h;
            xm[j] = x[j] - h;
            f(&xp, &mut fp);
            f(&xm, &mut fm);
            for i in 0..rows {
                out[i + j * rows] = (fp[i] - fm[i]) / (2.0 * h);
            }
            xp[j] = x[j];
            xm[j] = x[j];
        }
        out
    }

    fn joint(robot: RobotModel) -> JointModel {
        JointModel {
            robot,
            dt_s: 0.2,
            obstacle_velocities_mps: vec![[0.1, -0.2], [0.0, 0.0]],
        }
    }

    proptest! {
        #[test]
        fn jacobians_match_finite_differences(
            bicycle in any::<bool>(),
            zs in prop::collection::vec(-3.0f64..3.0, 8),
            u0 in -2.0f64..2.0,
            u1 in -1.0f64..1.0,
        ) {
            let robot = if bicycle { RobotModel::Bicycle { wheelbase_m: 2.9 } } else { RobotModel::Unicycle };
            let m = joint(robot);
            let nz = m.state_dim();
            let z = &zs[..nz];
            let u = [u0, u1];
            let mut jz = vec![0.0; nz * nz];
            m.jacobian_z(z, &u, &mut jz);
            let fd = fd_jacobian(&|zz, out| m.step(zz, &u, out), z, nz);
            for (a, b) in jz.iter().zip(&fd) {
                prop_assert!((a - b).abs() < 1e-7, "dz: {a} vs {b}");
            }
            let mut ju = vec![0.0; nz * 2];
            m.jacobian_u(z, &u, &mut ju);
            let fdu = fd_jacobian(&|uu, out| m.step(z, uu, out), &u, nz);
            for (a, b) in ju.iter().zip(&fdu) {
                prop_assert!((a - b).abs() < 1e-7, "du: {a} vs {b}");
            }
        }
    }

    proptest! {
        /// The contracted Hessian equals finite differences of `λᵀ J(x, u)`.
        #[test]
        fn contracted_hessian_matches_finite_differences(
            bicycle in any::<bool>(),
            xs in prop::collection::vec(-2.0f64..2.0, 4),
            u0 in -2.0f64..2.0, u1 in -1.0f64..1.0,
            lambda in prop::collection::vec(-3.0f64..3.0, 4),
        ) {
            let robot = if bicycle { RobotModel::Bicycle { wheelbase_m: 2.9 } } else { RobotModel::Unicycle };
            let n = robot.state_dim();
            let m = robot.input_dim();
            let dt = 0.2;
            let x = &xs[..n];
            let u = [u0, u1];
            let lam = &lambda[..n];
            let h = robot.hessian_contracted(dt, x, &u, lam);
            let (hxx, hux, huu) = (h.xx, h.ux, h.uu);
            // Gradient of λᵀ f with respect to (x, u), from the exact Jacobians.
            let grad = |x: &[f64], u: &[f64]| {
                let (mut jx, mut ju) = (vec![0.0; 16], vec![0.0; 8]);
                robot.jacobian_x(dt, x, u, &mut jx);
                robot.jacobian_u(dt, x, u, &mut ju);
                let gx: Vec<f64> = (0..n).map(|j| (0..n).map(|i| lam[i] * jx[i + j * n]).sum()).collect();
                let gu: Vec<f64> = (0..m).map(|j| (0..n).map(|i| lam[i] * ju[i + j * n]).sum()).collect();
                (gx, gu)
            };
            let h = 1e-6;
            for j in 0..n {
                let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
                xp[j] += h;
                xm[j] -= h;
                let (gp, gup) = grad(&xp, &u);
                let (gm, gum) = grad(&xm, &u);
                for i in 0..n {
                    let fd = (gp[i] - gm[i]) / (2.0 * h);
                    prop_assert!((hxx[i + j * n] - fd).abs() < 1e-6, "xx ({i},{j}) {} vs {fd}", hxx[i + j * n]);
                }
                for i in 0..m {
                    let fd = (gup[i] - gum[i]) / (2.0 * h);
                    prop_assert!((hux[i + j * m] - fd).abs() < 1e-6, "ux ({i},{j}) {} vs {fd}", hux[i + j * m]);
                }
            }
            for j in 0..m {
                let (mut up, mut um) = (u, u);
                up[j] += h;
                um[j] -= h;
                let (_, gp) = grad(x, &up);
                let (_, gm) = grad(x, &um);
                for i in 0..m {
                    let fd = (gp[i] - gm[i]) / (2.0 * h);
                    prop_assert!((huu[i + j * m] - fd).abs() < 1e-5, "uu ({i},{j}) {} vs {fd}", huu[i + j * m]);
                }
            }
        }
    }

    #[test]
    fn obstacles_move_at_their_velocity() {
        let m = joint(RobotModel::Unicycle);
        let z = [0.0, 0.0, 0.0, 1.0, 1.0, 2.0, 2.0];
        let mut out = [0.0; 7];
        m.step(&z, &[0.5, 0.0], &mut out);
        assert_eq!(out[0], 0.1);
        assert!((out[3] - 1.02).abs() < 1e-15 && (out[4] - 0.96).abs() < 1e-15);
        assert_eq!(&out[5..], &[2.0, 2.0]);
    }

    proptest! {
        /// `linearize` gives what the four separate functions give, its step bit for bit.
        #[test]
        fn linearize_equals_the_separate_functions(
            x in prop::array::uniform4(-3.0..3.0_f64),
            u in prop::array::uniform2(-1.0..1.0_f64),
            lambda in prop::array::uniform4(-50.0..50.0_f64),
        ) {
            for model in [RobotModel::Unicycle, RobotModel::Bicycle { wheelbase_m: 2.9 }] {
                let n = model.state_dim();
                let (dt, x, lambda) = (0.2, &x[..n], &lambda[..n]);
                let l = model.linearize(dt, x, &u, lambda);
                let (f, jx, ju, h) = (l.step, l.jx, l.ju, l.hessian);
                let (mut f2, mut jx2, mut ju2) = ([0.0; 4], [0.0; 16], [0.0; 8]);
                model.step(dt, x, &u, &mut f2);
                model.jacobian_x(dt, x, &u, &mut jx2);
                model.jacobian_u(dt, x, &u, &mut ju2);
                let h2 = model.hessian_contracted(dt, x, &u, lambda);
                let close = |a: &[f64], b: &[f64]| {
                    a.iter().zip(b).all(|(p, q)| (p - q).abs() <= 1e-14 * (1.0 + q.abs()))
                };
                prop_assert_eq!(&f[..n], &f2[..n]);
                prop_assert!(close(&jx[..n * n], &jx2[..n * n]));
                prop_assert!(close(&ju[..2 * n], &ju2[..2 * n]));
                prop_assert!(close(&h.xx, &h2.xx) && close(&h.ux, &h2.ux) && close(&h.uu, &h2.uu));
            }
        }
    }
}
