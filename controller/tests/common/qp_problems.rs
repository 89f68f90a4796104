//! Structured QPs of the NMPC's shape, and the same QP handed to clarabel as one sparse problem:
//! the independent solver the Riccati QP is checked against (`tests/clarabel.rs`) and measured
//! against (`benches/qp.rs`).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, SMatrix, SVector};
use nrb_controller::qp::RiccatiQp;
use nrb_core::math;

/// A unicycle-like linearization along a turning path: heading couples into the position
/// through the speed, input boxes tight enough to saturate, and (with `walls`) position bounds
/// that the unconstrained solution would cross.
pub fn unicycle_qp(n: usize, seed: u64, walls: bool) -> RiccatiQp<3, 2> {
    let mut rng = nrb_core::Rng::seed_from_u64(seed);
    let mut qp = RiccatiQp::<3, 2>::new(n);
    let pull = rng.uniform_in(-6.0, 6.0);
    let side = rng.uniform_in(-3.0, 3.0);
    for k in 0..=n {
        let st = &mut qp.stages[k];
        let th = rng.uniform_in(-0.5, 0.5) + 0.03 * k as f64;
        let v = rng.uniform_in(0.1, 0.5);
        st.a = SMatrix::<f64, 3, 3>::new(
            1.0,
            0.0,
            -0.2 * v * math::sin(th),
            0.0,
            1.0,
            0.2 * v * math::cos(th),
            0.0,
            0.0,
            1.0,
        );
        st.b =
            SMatrix::<f64, 3, 2>::new(0.2 * math::cos(th), 0.0, 0.2 * math::sin(th), 0.0, 0.0, 0.2);
        st.c = SVector::<f64, 3>::new(
            rng.uniform_in(-0.02, 0.02),
            rng.uniform_in(-0.02, 0.02),
            rng.uniform_in(-0.01, 0.01),
        );
        st.q = SMatrix::<f64, 3, 3>::from_diagonal(&SVector::<f64, 3>::new(2.0, 2.0, 0.02));
        st.r = SMatrix::<f64, 2, 2>::identity() * 2.0;
        st.qv = SVector::<f64, 3>::new(pull, side, rng.uniform_in(-0.1, 0.1));
        st.rv = SVector::<f64, 2>::new(rng.uniform_in(-0.2, 0.2), rng.uniform_in(-0.2, 0.2));
        st.ul = SVector::<f64, 2>::new(-0.5 - v, -3.0);
        st.uu = SVector::<f64, 2>::new(0.5 - v, 3.0);
        if walls {
            st.xl = SVector::<f64, 3>::new(-0.3, -0.2, f64::NEG_INFINITY);
            st.xu = SVector::<f64, 3>::new(0.3, 0.2, f64::INFINITY);
        }
    }
    qp
}

/// The solution of the same QP by clarabel: states x₁ … x_N, inputs u₀ … u_{N−1}, and the
/// objective.
#[derive(Debug)]
pub struct Reference {
    pub x: Vec<Vec<f64>>,
    pub u: Vec<Vec<f64>>,
    pub objective: f64,
    pub solved: bool,
}

/// Columns: x₁ … x_N (3 each) then u₀ … u_{N−1} (2 each); x₀ = 0 is not a variable.
pub fn solve_with_clarabel(qp: &RiccatiQp<3, 2>) -> Reference {
    let n = qp.horizon();
    let (nx, nu) = (3usize, 2usize);
    let xi = |k: usize, i: usize| (k - 1) * nx + i;
    let ui = |k: usize, i: usize| n * nx + k * nu + i;
    let dim = n * (nx + nu);
    let mut p = DMatrix::<f64>::zeros(dim, dim);
    let mut q = vec![0.0; dim];
    for k in 0..=n {
        let st = &qp.stages[k];
        if k >= 1 {
            for i in 0..nx {
                q[xi(k, i)] += st.qv[i];
                for j in 0..nx {
                    p[(xi(k, i), xi(k, j))] += st.q[(i, j)];
                }
            }
        }
        if k < n {
            for i in 0..nu {
                q[ui(k, i)] += st.rv[i];
                for j in 0..nu {
                    p[(ui(k, i), ui(k, j))] += st.r[(i, j)];
                }
                if k >= 1 {
                    for j in 0..nx {
                        p[(ui(k, i), xi(k, j))] += st.s[(i, j)];
                        p[(xi(k, j), ui(k, i))] += st.s[(i, j)];
                    }
                }
            }
        }
    }
    // Equalities x_{k+1} − A x_k − B u_k = c_k, then the boxes as `row · z ≤ bound`.
    let mut rows: Vec<Vec<(usize, f64)>> = Vec::new();
    let mut b = Vec::new();
    for k in 0..n {
        let st = &qp.stages[k];
        for i in 0..nx {
            let mut row = vec![(xi(k + 1, i), 1.0)];
            if k >= 1 {
                for j in 0..nx {
                    row.push((xi(k, j), -st.a[(i, j)]));
                }
            }
            for j in 0..nu {
                row.push((ui(k, j), -st.b[(i, j)]));
            }
            rows.push(row);
            b.push(st.c[i]);
        }
    }
    let equalities = rows.len();
    let mut bound = |col: usize, lo: f64, hi: f64, rows: &mut Vec<Vec<(usize, f64)>>| {
        if hi.is_finite() {
            rows.push(vec![(col, 1.0)]);
            b.push(hi);
        }
        if lo.is_finite() {
            rows.push(vec![(col, -1.0)]);
            b.push(-lo);
        }
    };
    for k in 0..=n {
        let st = &qp.stages[k];
        if k >= 1 {
            for i in 0..nx {
                bound(xi(k, i), st.xl[i], st.xu[i], &mut rows);
            }
        }
        if k < n {
            for i in 0..nu {
                bound(ui(k, i), st.ul[i], st.uu[i], &mut rows);
            }
        }
    }
    let mut a = DMatrix::<f64>::zeros(rows.len(), dim);
    for (r, row) in rows.iter().enumerate() {
        for &(c, v) in row {
            a[(r, c)] += v;
        }
    }
    let csc = |m: &DMatrix<f64>, upper: bool| {
        let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
        for c in 0..m.ncols() {
            for r in 0..m.nrows() {
                if m[(r, c)] != 0.0 && (!upper || r <= c) {
                    rowval.push(r);
                    nzval.push(m[(r, c)]);
                }
            }
            colptr.push(rowval.len());
        }
        CscMatrix::new(m.nrows(), m.ncols(), colptr, rowval, nzval)
    };
    let cones = [
        SupportedConeT::ZeroConeT(equalities),
        SupportedConeT::NonnegativeConeT(rows.len() - equalities),
    ];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .build()
        .unwrap();
    let mut solver =
        DefaultSolver::new(&csc(&p, true), &q, &csc(&a, false), &b, &cones, settings).unwrap();
    solver.solve();
    let z = &solver.solution.x;
    Reference {
        x: (1..=n)
            .map(|k| (0..nx).map(|i| z[xi(k, i)]).collect())
            .collect(),
        u: (0..n)
            .map(|k| (0..nu).map(|i| z[ui(k, i)]).collect())
            .collect(),
        objective: solver.solution.obj_val,
        solved: matches!(solver.solution.status, SolverStatus::Solved),
    }
}
