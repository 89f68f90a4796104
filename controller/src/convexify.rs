//! Convexification of the SQP's stage blocks: the fallback when the QP on the exact Hessian (pivots
//! shifted where they are not positive definite) cannot be solved by the active-set phase. Each
//! stage Hessian `[[Q, Sᵀ], [S, R]]` that is not positive definite gets its negative eigenvalues
//! mirrored at a share of their magnitude ([`MIRROR_SHARE`], a tenth) and its tiny ones lifted to
//! a floor, one connected component of its nonzero pattern at a time (1 × 1, 2 × 2 and 3 × 3
//! blocks in closed form, larger ones by a small symmetric eigendecomposition).

use nalgebra::{SMatrix, SymmetricEigen};
use nrb_core::math;

/// Largest stage block handled by [`convexify`] (state + input dimension).
const MAX_STAGE: usize = 8;

/// Makes the stage Hessian `[[Q, Sᵀ], [S, R]]` positive definite: unchanged when it already is
/// (a Cholesky factorization succeeds), otherwise negative eigenvalues are mirrored (at a share
/// of their magnitude, [`MIRROR_SHARE`]) and tiny ones lifted to a floor.
pub(crate) fn convexify<const NX: usize, const NU: usize>(
    q: &mut SMatrix<f64, NX, NX>,
    s: &mut SMatrix<f64, NU, NX>,
    r: &mut SMatrix<f64, NU, NU>,
) {
    debug_assert!(NX + NU <= MAX_STAGE);
    let mut h = SMatrix::<f64, MAX_STAGE, MAX_STAGE>::identity();
    for i in 0..NX {
        for j in 0..NX {
            h[(i, j)] = q[(i, j)];
        }
        for j in 0..NU {
            h[(NX + j, i)] = s[(j, i)];
            h[(i, NX + j)] = s[(j, i)];
        }
    }
    for i in 0..NU {
        for j in 0..NU {
            h[(NX + i, NX + j)] = r[(i, j)];
        }
    }
    // On the stage's own block: the identity that pads it to `MAX_STAGE` cannot change the
    // answer, but factorizing it too more than doubled the work of a stage (64 times that of
    // the first stage's input block).
    if nrb_core::linalg::SmallCholesky::leading_block_is_positive_definite(&h, NX + NU) {
        return;
    }
    let scale = h.amax().max(1.0);
    let floor = 1e-8 * scale;
    mirror_by_components(&mut h, NX + NU, floor);
    for i in 0..NX {
        for j in 0..NX {
            q[(i, j)] = h[(i, j)];
        }
        for j in 0..NU {
            s[(j, i)] = 0.5 * (h[(NX + j, i)] + h[(i, NX + j)]);
        }
    }
    for i in 0..NU {
        for j in 0..NU {
            r[(i, j)] = h[(NX + i, NX + j)];
        }
    }
}

/// The share of a negative eigenvalue's magnitude that its mirror image keeps. The whole
/// magnitude keeps steps short where the exact Hessian is indefinite (the steering problems'
/// flat heading valleys) and the SQP crawls; a tenth of it cut the unicycle's mean SQP iterations
/// from 11.3 to 9.1 and the bicycle's from 46 to 27 on the IPOPT comparison problems (a
/// twentieth did about as well; a hundredth failed that test on the bicycle).
const MIRROR_SHARE: f64 = 0.1;

/// The convexified eigenvalue: positive ones kept, negative ones mirrored at `MIRROR_SHARE` of
/// their magnitude, none below `floor`; a NaN passed on.
fn lift(l: f64, floor: f64) -> f64 {
    if l.is_nan() {
        // `max` would turn it into the floor and hide it from the QP's non-finite check.
        l
    } else if l >= 0.0 {
        l.max(floor)
    } else {
        (MIRROR_SHARE * -l).max(floor)
    }
}

/// Replaces the leading `n × n` block of `h` by `V lift(Λ) Vᵀ` (see [`lift`]), one
/// connected component of its nonzero pattern at a time: the curvature of the dynamics couples
/// only a few variables, so the blocks are mostly 1 × 1, 2 × 2 (the unicycle's heading and speed)
/// and 3 × 3 (the bicycle's heading, speed and steering angle), solved in closed form, instead of
/// one eigendecomposition of the whole stage.
fn mirror_by_components(h: &mut SMatrix<f64, MAX_STAGE, MAX_STAGE>, n: usize, floor: f64) {
    let mut component = [usize::MAX; MAX_STAGE];
    let mut members = [0usize; MAX_STAGE];
    for seed in 0..n {
        if component[seed] != usize::MAX {
            continue;
        }
        component[seed] = seed;
        members[0] = seed;
        let mut m = 1;
        let mut next = 0;
        while next < m {
            let i = members[next];
            next += 1;
            for j in 0..n {
                if component[j] == usize::MAX && h[(i, j)] != 0.0 {
                    component[j] = seed;
                    members[m] = j;
                    m += 1;
                }
            }
        }
        let idx = &mut members[..m];
        idx.sort_unstable();
        match m {
            1 => {
                let i = idx[0];
                h[(i, i)] = lift(h[(i, i)], floor);
            }
            2 => {
                let (i, j) = (idx[0], idx[1]);
                let ([l1, l2], (c, sn)) = symmetric_eigen_2(h[(i, i)], h[(i, j)], h[(j, j)]);
                let (m1, m2) = (lift(l1, floor), lift(l2, floor));
                h[(i, i)] = m1 * c * c + m2 * sn * sn;
                h[(j, j)] = m1 * sn * sn + m2 * c * c;
                let off = (m1 - m2) * c * sn;
                h[(i, j)] = off;
                h[(j, i)] = off;
            }
            3 => mirror_3(h, [idx[0], idx[1], idx[2]], floor),
            4 => mirror_block_4(h, idx, floor),
            _ => mirror_block_max(h, idx, floor),
        }
    }
}

/// `mirror_by_components` for one component `idx` (at most `$d` variables), by a `$d × $d`
/// eigendecomposition padded with the identity (nalgebra's symmetric eigensolver is not generic
/// over a const size, hence one function per size).
macro_rules! mirror_block {
    ($name:ident, $d:expr) => {
        fn $name(h: &mut SMatrix<f64, MAX_STAGE, MAX_STAGE>, idx: &[usize], floor: f64) {
            let mut sub = SMatrix::<f64, $d, $d>::identity();
            for (a, &i) in idx.iter().enumerate() {
                for (b, &j) in idx.iter().enumerate() {
                    sub[(a, b)] = h[(i, j)];
                }
            }
            let mut eig = SymmetricEigen::new(sub);
            for l in eig.eigenvalues.iter_mut() {
                *l = lift(*l, floor);
            }
            let sub = eig.recompose();
            for (a, &i) in idx.iter().enumerate() {
                for (b, &j) in idx.iter().enumerate() {
                    h[(i, j)] = sub[(a, b)];
                }
            }
        }
    };
}
mirror_block!(mirror_block_4, 4);
mirror_block!(mirror_block_max, MAX_STAGE);

type V3 = nalgebra::Vector3<f64>;
type M3 = nalgebra::Matrix3<f64>;

/// `mirror_by_components` for a 3 × 3 component (the bicycle's heading, speed and steering angle,
/// the component of most stages), in closed form: nalgebra's iterative eigensolver (a Householder
/// tridiagonalization, then QR sweeps) was a tenth of a bicycle plan's time. The root of the
/// characteristic cubic (trigonometric form) farthest from the other two gives the first
/// eigenvector; the 2 × 2 problem on its orthogonal complement gives the other two, as a rotation
/// within that plane, so the three are orthonormal by construction even where two eigenvalues
/// (nearly) coincide (after Eberly, "A Robust Eigensolver for 3 × 3 Symmetric Matrices").
fn mirror_3(h: &mut SMatrix<f64, MAX_STAGE, MAX_STAGE>, idx: [usize; 3], floor: f64) {
    let a = M3::from_fn(|r, c| h[(idx[r], idx[c])]);
    if !a.iter().all(|v| v.is_finite()) {
        // Passed on, as an eigendecomposition would, for the QP to report as non-finite.
        for &r in &idx {
            for &c in &idx {
                h[(r, c)] = f64::NAN;
            }
        }
        return;
    }
    let (values, vectors) = symmetric_eigen_3(&a);
    let mut out = M3::zeros();
    for k in 0..3 {
        let v = vectors[k];
        out += v * v.transpose() * lift(values[k], floor);
    }
    for r in 0..3 {
        for c in 0..3 {
            h[(idx[r], idx[c])] = 0.5 * (out[(r, c)] + out[(c, r)]);
        }
    }
}

/// Eigenvalues and orthonormal eigenvectors of a symmetric 3 × 3 matrix (see [`mirror_3`]).
fn symmetric_eigen_3(a: &M3) -> ([f64; 3], [V3; 3]) {
    let scale = a.amax();
    if scale == 0.0 {
        return ([0.0; 3], [V3::x(), V3::y(), V3::z()]);
    }
    // Scaled to entries of at most 1, so that the cubic's terms neither overflow nor underflow.
    let s = a / scale;
    let q = s.trace() / 3.0;
    let b = s - M3::identity() * q;
    let p2 = b.norm_squared() / 6.0;
    if p2 == 0.0 {
        // A multiple of the identity.
        return ([a[(0, 0)]; 3], [V3::x(), V3::y(), V3::z()]);
    }
    let p = p2.sqrt();
    // The roots of det(βI − B/p) = 0 are 2 cos(φ + 2πk/3) with cos 3φ = det(B/p)/2. Only the
    // one farthest from the other two is taken from this formula: near a double root (cos 3φ
    // near ±1) the pair's roots are only good to √ε, while the separated one stays accurate.
    let half_det = (b / p).determinant() * 0.5;
    let phi = math::acos(half_det.clamp(-1.0, 1.0)) / 3.0;
    let beta = if half_det >= 0.0 {
        2.0 * math::cos(phi)
    } else {
        2.0 * math::cos(phi + 2.0 * std::f64::consts::FRAC_PI_3)
    };
    let v0 = eigenvector_alone(&s, q + p * beta);
    let l0 = v0.dot(&(s * v0));
    // The other two from the 2 × 2 problem on the plane orthogonal to v0, in closed form.
    let u = if v0[0].abs() > v0[1].abs() {
        V3::new(-v0[2], 0.0, v0[0]) / (v0[0] * v0[0] + v0[2] * v0[2]).sqrt()
    } else {
        V3::new(0.0, v0[2], -v0[1]) / (v0[1] * v0[1] + v0[2] * v0[2]).sqrt()
    };
    let w = v0.cross(&u);
    let (su, sw) = (s * u, s * w);
    let ([l1, l2], (c, sn)) = symmetric_eigen_2(u.dot(&su), u.dot(&sw), w.dot(&sw));
    let v1 = u * c + w * sn;
    let v2 = w * c - u * sn;
    ([l0 * scale, l1 * scale, l2 * scale], [v0, v1, v2])
}

/// The eigenvalues `[l1 ≥ l2]` of the symmetric `[[a, b], [b, d]]` and the unit eigenvector
/// `(c, s)` of `l1` (that of `l2` is `(−s, c)`).
fn symmetric_eigen_2(a: f64, b: f64, d: f64) -> ([f64; 2], (f64, f64)) {
    let mean = 0.5 * (a + d);
    let radius = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    let l1 = mean + radius;
    // The eigenvector of l1 from whichever row of (M − l1 I) is better conditioned.
    let (x, y) = if (l1 - d).abs() >= (l1 - a).abs() {
        (l1 - d, b)
    } else {
        (b, l1 - a)
    };
    let norm = (x * x + y * y).sqrt();
    // Zero only when b² underflows beside a = d: then any direction is one.
    let rotation = if norm > 0.0 {
        (x / norm, y / norm)
    } else {
        (1.0, 0.0)
    };
    ([l1, mean - radius], rotation)
}

/// The eigenvector of an eigenvalue `l` of multiplicity one: the largest cross product of two
/// rows of `A − l I` (which span the plane orthogonal to it).
fn eigenvector_alone(a: &M3, l: f64) -> V3 {
    let m = a - M3::identity() * l;
    let (r0, r1, r2) = (
        m.row(0).transpose(),
        m.row(1).transpose(),
        m.row(2).transpose(),
    );
    let candidates = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = candidates
        .iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))
        .copied()
        .unwrap_or_else(V3::x);
    let n = best.norm();
    if n > 0.0 { best / n } else { V3::x() }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed-form 3 × 3 eigensolver gives orthonormal eigenvectors with residuals at
    /// rounding level, on random symmetric matrices and on the cases that break naive formulas:
    /// (nearly) double and triple eigenvalues, rank one, zero, and widely spread scales.
    #[test]
    fn the_closed_form_3_by_3_eigensolver_is_accurate() {
        let mut rng = nrb_core::rng::Rng::seed_from_u64(11);
        let mut cases: Vec<M3> = Vec::new();
        for trial in 0..2000 {
            // A random rotation, by the QR of a random matrix.
            let g = M3::from_fn(|_, _| rng.standard_normal());
            let q = g.qr().q();
            let spread = math::powf(10f64, rng.uniform() * 12.0 - 6.0);
            let d = match trial % 5 {
                0 => V3::new(
                    rng.standard_normal(),
                    rng.standard_normal(),
                    rng.standard_normal(),
                ),
                1 => {
                    let x = rng.standard_normal();
                    V3::new(
                        x,
                        x * (1.0 + 1e-12 * rng.standard_normal()),
                        rng.standard_normal(),
                    )
                }
                2 => {
                    let x = rng.standard_normal();
                    V3::new(x, x, x * (1.0 + 1e-9 * rng.standard_normal()))
                }
                3 => V3::new(rng.standard_normal(), 0.0, 0.0),
                _ => V3::new(1.0, 1e-8 * rng.standard_normal(), -1e-14),
            } * spread;
            let a = q * M3::from_diagonal(&d) * q.transpose();
            cases.push((a + a.transpose()) * 0.5);
        }
        cases.push(M3::zeros());
        cases.push(M3::identity() * 3.0);
        cases.push(M3::from_diagonal(&V3::new(2.0, 2.0, 5.0)));
        // The bicycle's pattern: heading–speed and speed–steering couplings, no heading–steering.
        cases.push(M3::new(
            200.0, 35.0, 0.0, 35.0, 1000.0, 700.0, 0.0, 700.0, 0.02,
        ));
        for (i, a) in cases.iter().enumerate() {
            let (values, vectors) = symmetric_eigen_3(a);
            let scale = a.amax().max(1e-300);
            for k in 0..3 {
                let v = vectors[k];
                let residual = (a * v - v * values[k]).amax();
                assert!(
                    residual <= 1e-12 * scale,
                    "case {i}: residual {residual:e}\n{a}"
                );
                for (j, other) in vectors.iter().enumerate() {
                    let dot = v.dot(other);
                    let want = if j == k { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() <= 1e-12, "case {i}: vᵀv {dot:e}\n{a}");
                }
            }
        }
    }

    /// A non-finite entry (in a 3 × 3 component, or alone) reaches the QP as non-finite, not as
    /// a floor.
    #[test]
    fn a_non_finite_component_stays_non_finite() {
        for bad in [f64::NAN, f64::INFINITY] {
            let mut h = SMatrix::<f64, MAX_STAGE, MAX_STAGE>::identity();
            h[(1, 1)] = -2.0;
            h[(1, 2)] = bad;
            h[(2, 1)] = bad;
            h[(2, 3)] = 0.5;
            h[(3, 2)] = 0.5;
            mirror_by_components(&mut h, 6, 1e-8);
            assert!(h[(1, 1)].is_nan() && h[(3, 3)].is_nan(), "{h}");
            assert_eq!(h[(0, 0)], 1.0);
        }
        let mut h = SMatrix::<f64, MAX_STAGE, MAX_STAGE>::identity();
        h[(4, 4)] = f64::NAN;
        mirror_by_components(&mut h, 6, 1e-8);
        assert!(h[(4, 4)].is_nan(), "{h}");
    }

    /// Component-wise mirroring equals mirroring the whole matrix's eigenvalues (the matrix is
    /// block diagonal up to a permutation), on random sparse symmetric matrices.
    #[test]
    fn mirroring_by_components_matches_the_full_eigendecomposition() {
        let mut rng = nrb_core::rng::Rng::seed_from_u64(7);
        for trial in 0..500 {
            let n = 3 + trial % 6;
            let mut h = SMatrix::<f64, MAX_STAGE, MAX_STAGE>::identity();
            for i in 0..n {
                h[(i, i)] = rng.standard_normal() * 3.0;
                for j in 0..i {
                    let v = if rng.uniform() < 0.3 {
                        rng.standard_normal()
                    } else {
                        0.0
                    };
                    h[(i, j)] = v;
                    h[(j, i)] = v;
                }
            }
            let floor = 1e-3;
            let mut eig = SymmetricEigen::new(h);
            for l in eig.eigenvalues.iter_mut() {
                *l = lift(*l, floor);
            }
            let full = eig.recompose();
            let mut ours = h;
            mirror_by_components(&mut ours, n, floor);
            let err = (ours - full).amax();
            assert!(
                err < 1e-10 * full.amax().max(1.0),
                "trial {trial}: {err:e}\n{h}"
            );
        }
    }
}
