//! Small dense linear-algebra helpers shared by validation, noise and the filters: symmetry and
//! definiteness tests, a factor that works for semi-definite covariances, a Cholesky factor for
//! fixed small sizes, and matrix ↔ rows.

use nalgebra::{DMatrix, DVector, SMatrix, SVector, SymmetricEigen};

/// Relative tolerance for symmetry: `|A − Aᵀ| ≤ SYMMETRY_TOL · max|A|` element-wise.
pub const SYMMETRY_TOL: f64 = 1e-9;

/// Relative tolerance for definiteness: eigenvalues within `PSD_TOL · max|λ|` of 0 count as 0.
/// Covariances of 1e-7 are common here, so the tolerances must scale with the matrix.
pub const PSD_TOL: f64 = 1e-12;

fn scale(m: &DMatrix<f64>) -> f64 {
    m.iter().fold(0.0_f64, |acc, v| acc.max(v.abs()))
}

/// Cholesky factor `L` (lower, `A = L Lᵀ`) of a small symmetric matrix of a size fixed at
/// compile time: the Riccati pivots (2 × 2) and the filters' covariances (5 × 5, 6 × 6), where
/// nalgebra's general factorization and triangular solves cost more in bookkeeping than in
/// arithmetic. Only the lower triangle of `A` is read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallCholesky<const D: usize> {
    l: SMatrix<f64, D, D>,
}

impl<const D: usize> SmallCholesky<D> {
    /// `None` unless every pivot is positive (and finite): not positive definite.
    #[inline]
    pub fn new(a: &SMatrix<f64, D, D>) -> Option<Self> {
        let mut l = SMatrix::<f64, D, D>::zeros();
        Self::factor_leading(a, D, &mut l).then_some(Self { l })
    }

    /// Whether the leading `n × n` block of `a` is positive definite: the factorization of
    /// [`SmallCholesky::new`] on that block alone (for a matrix padded to a fixed size).
    #[inline]
    pub fn leading_block_is_positive_definite(a: &SMatrix<f64, D, D>, n: usize) -> bool {
        Self::factor_leading(a, n.min(D), &mut SMatrix::zeros())
    }

    /// The factor of the leading `n × n` block into `l`; false at a pivot that is not positive
    /// (or not finite).
    #[inline(always)]
    fn factor_leading(a: &SMatrix<f64, D, D>, n: usize, l: &mut SMatrix<f64, D, D>) -> bool {
        for j in 0..n {
            let mut d = a[(j, j)];
            for k in 0..j {
                d -= l[(j, k)] * l[(j, k)];
            }
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            let d = d.sqrt();
            l[(j, j)] = d;
            for i in (j + 1)..n {
                let mut v = a[(i, j)];
                for k in 0..j {
                    v -= l[(i, k)] * l[(j, k)];
                }
                l[(i, j)] = v / d;
            }
        }
        true
    }

    /// A factor kept from [`SmallCholesky::new`] (`l` is its [`SmallCholesky::l`]).
    #[inline]
    pub fn from_l(l: SMatrix<f64, D, D>) -> Self {
        Self { l }
    }

    /// The factor `L` (zero above the diagonal).
    #[inline]
    pub fn l(&self) -> &SMatrix<f64, D, D> {
        &self.l
    }

    /// `A⁻¹ v`.
    #[inline]
    pub fn solve(&self, v: &SVector<f64, D>) -> SVector<f64, D> {
        let l = &self.l;
        let mut y = *v;
        for i in 0..D {
            for k in 0..i {
                y[i] -= l[(i, k)] * y[k];
            }
            y[i] /= l[(i, i)];
        }
        for i in (0..D).rev() {
            for k in (i + 1)..D {
                y[i] -= l[(k, i)] * y[k];
            }
            y[i] /= l[(i, i)];
        }
        y
    }

    /// `A⁻¹ B`, column by column.
    #[inline]
    pub fn solve_matrix<const C: usize>(&self, b: &SMatrix<f64, D, C>) -> SMatrix<f64, D, C> {
        let mut out = SMatrix::<f64, D, C>::zeros();
        for c in 0..C {
            let col: SVector<f64, D> = b.column(c).into_owned();
            out.set_column(c, &self.solve(&col));
        }
        out
    }
}

/// Largest element-wise asymmetry `max |A_ij − A_ji|`, and whether it is within tolerance.
pub fn asymmetry(m: &DMatrix<f64>) -> (f64, bool) {
    let mut worst = 0.0_f64;
    for i in 0..m.nrows() {
        for j in (i + 1)..m.ncols() {
            worst = worst.max((m[(i, j)] - m[(j, i)]).abs());
        }
    }
    (worst, worst <= SYMMETRY_TOL * scale(m))
}

/// Eigenvalues of a symmetric matrix in ascending order.
pub fn symmetric_eigenvalues(m: &DMatrix<f64>) -> Vec<f64> {
    let mut ev: Vec<f64> = SymmetricEigen::new(m.clone())
        .eigenvalues
        .iter()
        .copied()
        .collect();
    ev.sort_by(f64::total_cmp);
    ev
}

/// Definiteness of a symmetric matrix, judged on its smallest eigenvalue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Definiteness {
    Positive,
    SemiPositive,
    /// Holds the smallest eigenvalue.
    Indefinite(f64),
}

pub fn definiteness(m: &DMatrix<f64>) -> Definiteness {
    if m.nrows() == 0 {
        return Definiteness::Positive;
    }
    let ev = symmetric_eigenvalues(m);
    let lo = ev[0];
    let hi = ev[0].abs().max(ev[ev.len() - 1].abs());
    if hi == 0.0 {
        return Definiteness::SemiPositive;
    }
    if lo > PSD_TOL * hi {
        Definiteness::Positive
    } else if lo >= -PSD_TOL * hi {
        Definiteness::SemiPositive
    } else {
        Definiteness::Indefinite(lo)
    }
}

/// A factor `L` with `L Lᵀ = Σ` for a symmetric positive *semi*-definite `Σ` (eigen-decomposition,
/// negative round-off eigenvalues clamped to zero). Cholesky would refuse the zero-noise blocks of
/// static obstacles, which are legitimate.
pub fn psd_factor(sigma: &DMatrix<f64>) -> DMatrix<f64> {
    let eig = SymmetricEigen::new(sigma.clone());
    let mut l = eig.eigenvectors;
    for (j, lambda) in eig.eigenvalues.iter().enumerate() {
        let s = lambda.max(0.0).sqrt();
        l.column_mut(j).scale_mut(s);
    }
    l
}

/// Rows of a matrix, the JSON convention of this project ("matrices are arrays of rows").
pub fn to_rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

pub fn vec_to_vec(v: &DVector<f64>) -> Vec<f64> {
    v.iter().copied().collect()
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    // Residuals are almost always already in range or one turn off: skip the division then.
    if a > -PI && a <= PI {
        return a;
    }
    if a > -3.0 * PI && a <= 3.0 * PI {
        let r = if a > PI { a - 2.0 * PI } else { a + 2.0 * PI };
        if r > -PI && r <= PI {
            return r;
        }
    }
    let mut r = a % (2.0 * PI);
    if r <= -PI {
        r += 2.0 * PI;
    } else if r > PI {
        r -= 2.0 * PI;
    }
    r
}

/// Serde adapters that write matrices as arrays of rows.
pub mod serde_rows {
    use nalgebra::DMatrix;
    use serde::Serializer;

    pub fn serialize<S: Serializer>(m: &DMatrix<f64>, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&super::to_rows(m), s)
    }
}

/// Serde adapter that writes a vector as a plain array.
pub mod serde_vec {
    use nalgebra::DVector;
    use serde::Serializer;

    pub fn serialize<S: Serializer>(v: &DVector<f64>, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&super::vec_to_vec(v), s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factor_reproduces_semi_definite_matrix() {
        let s = DMatrix::from_diagonal(&DVector::from_vec(vec![1e-3, 2e-3, 0.0, 0.0]));
        let l = psd_factor(&s);
        assert!((&l * l.transpose() - &s).abs().max() < 1e-15);
        assert_eq!(definiteness(&s), Definiteness::SemiPositive);
    }

    #[test]
    fn definiteness_classes() {
        let pd = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        let indef = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(definiteness(&pd), Definiteness::Positive);
        match definiteness(&indef) {
            Definiteness::Indefinite(l) => assert!((l + 1.0).abs() < 1e-12),
            other => panic!("expected indefinite, got {other:?}"),
        }
    }

    #[test]
    fn tolerances_scale_with_the_matrix() {
        let tiny = DMatrix::from_row_slice(2, 2, &[1e-7, 1e-9, 0.0, 1e-7]);
        assert!(
            !asymmetry(&tiny).1,
            "1% asymmetry at the 1e-7 scale is not symmetric"
        );
        let small_pd = DMatrix::identity(2, 2) * 1e-14;
        assert_eq!(definiteness(&small_pd), Definiteness::Positive);
        let dented = DMatrix::from_diagonal(&DVector::from_vec(vec![1e-7, -1e-13]));
        assert!(matches!(definiteness(&dented), Definiteness::Indefinite(_)));
    }

    #[test]
    fn small_cholesky_matches_nalgebra() {
        let b = SMatrix::<f64, 5, 5>::from_fn(|i, j| ((i * 3 + j * 5) % 7) as f64 - 3.0);
        let a = b * b.transpose() + SMatrix::<f64, 5, 5>::identity() * 1e-3;
        let ours = SmallCholesky::new(&a).expect("positive definite");
        let theirs = a.cholesky().expect("positive definite");
        assert!((ours.l() - theirs.l()).amax() < 1e-12 * a.amax());
        assert!((ours.l() * ours.l().transpose() - a).amax() < 1e-12 * a.amax());
        let v = SVector::<f64, 5>::from_column_slice(&[1.0, -2.0, 0.5, 3.0, -1.0]);
        assert!((a * ours.solve(&v) - v).amax() < 1e-9);
        let m = SMatrix::<f64, 5, 2>::from_fn(|i, j| (i + 2 * j) as f64);
        assert!((a * ours.solve_matrix(&m) - m).amax() < 1e-9);
        assert_eq!(SmallCholesky::from_l(*ours.l()), ours);
        // Indefinite, semi-definite and non-finite matrices have no factor.
        let mut indefinite = a;
        indefinite[(4, 4)] = -1.0;
        assert!(SmallCholesky::new(&indefinite).is_none());
        assert!(SmallCholesky::new(&SMatrix::<f64, 2, 2>::from_diagonal_element(0.0)).is_none());
        assert!(SmallCholesky::new(&SMatrix::<f64, 1, 1>::new(f64::NAN)).is_none());
        // The leading block alone: what lies outside it does not count, what lies inside does.
        assert!(!SmallCholesky::leading_block_is_positive_definite(
            &indefinite,
            5
        ));
        assert!(SmallCholesky::leading_block_is_positive_definite(
            &indefinite,
            4
        ));
        let mut inside = a;
        inside[(1, 1)] = f64::NAN;
        assert!(!SmallCholesky::leading_block_is_positive_definite(
            &inside, 2
        ));
        assert!(SmallCholesky::leading_block_is_positive_definite(
            &inside, 1
        ));
        // Over the whole matrix it is `new`'s answer.
        assert!(SmallCholesky::leading_block_is_positive_definite(&a, 9));
    }

    #[test]
    fn wrap_angle_range() {
        use std::f64::consts::PI;
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!((wrap_angle(0.1) - 0.1).abs() < 1e-15);
        for k in -40..40 {
            let a = k as f64 * 0.77;
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI);
            let turns = (a - w) / (2.0 * PI);
            assert!((turns - turns.round()).abs() < 1e-9, "{a} → {w}");
        }
    }
}
