//! Convexification of the SQP's stage blocks: the fallback when the QP on the exact Hessian (pivots
//! shifted where they are not positive definite) cannot be solved by the active-set phase. Each
//! stage Hessian `[[Q, Sᵀ], [S, R]]` that is not positive definite gets its negative eigenvalues
//! mirrored at a share of their magnitude ([`MIRROR_SHARE`], a tenth) and its tiny ones lifted to
//! a floor, one connected component of its nonzero pattern at a time (1 × 1 and 2 × 2 blocks in
//! closed form, larger ones by a small symmetric eigendecomposition).

use nalgebra::{SMatrix, SymmetricEigen};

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
    if nrb_core::linalg::SmallCholesky::new(&h).is_some() {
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
/// their magnitude, none below `floor`.
fn lift(l: f64, floor: f64) -> f64 {
    if l >= 0.0 {
        l.max(floor)
    } else {
        (MIRROR_SHARE * -l).max(floor)
    }
}

/// Replaces the leading `n × n` block of `h` by `V lift(Λ) Vᵀ` (see [`lift`]), one
/// connected component of its nonzero pattern at a time: the curvature of the dynamics couples
/// only a few variables (the unicycle's heading and speed), so the blocks are mostly 1 × 1 and
/// 2 × 2, solved in closed form, instead of one eigendecomposition of the whole stage.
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
                let (a, b, d) = (h[(i, i)], h[(i, j)], h[(j, j)]);
                let mean = 0.5 * (a + d);
                let radius = (0.25 * (a - d) * (a - d) + b * b).sqrt();
                let (l1, l2) = (mean + radius, mean - radius);
                // The eigenvector of l1 from whichever row of (H − l1 I) is better conditioned.
                let (v0, v1) = if (l1 - d).abs() >= (l1 - a).abs() {
                    (l1 - d, b)
                } else {
                    (b, l1 - a)
                };
                let norm = (v0 * v0 + v1 * v1).sqrt();
                let (c, sn) = (v0 / norm, v1 / norm);
                let (m1, m2) = (lift(l1, floor), lift(l2, floor));
                h[(i, i)] = m1 * c * c + m2 * sn * sn;
                h[(j, j)] = m1 * sn * sn + m2 * c * c;
                let off = (m1 - m2) * c * sn;
                h[(i, j)] = off;
                h[(j, i)] = off;
            }
            3 => mirror_block_3(h, idx, floor),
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
mirror_block!(mirror_block_3, 3);
mirror_block!(mirror_block_4, 4);
mirror_block!(mirror_block_max, MAX_STAGE);

#[cfg(test)]
mod tests {
    use super::*;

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
