//! Risk: the tightening factors (distributionally robust `sqrt((1−α)/α)`, Gaussian `Φ⁻¹(1−α)`), the
//! Boole allocation of the plan risk β over steps and constraints (uniform as in the paper, over
//! the path's own steps, or iterative: each constraint the risk it needs), the per-step check of
//! paper eq. (dr_constraint_tightening) with the obstacle's own covariance `Σc`, and its inverse,
//! the least risk at which a step passes (docs/risk.md).

use crate::math;
use serde::{Deserialize, Serialize};

use crate::geometry::{ConvexPolygon, Point, Rect};

/// Which tightening the collision check uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckKind {
    /// Moment-based ambiguity set: `sqrt((1 − α) / α)` (one-sided Chebyshev / Cantelli bound).
    Dr,
    /// Gaussian chance constraint: `Φ⁻¹(1 − α)`.
    Gaussian,
}

impl CheckKind {
    pub const fn name(self) -> &'static str {
        match self {
            CheckKind::Dr => "dr",
            CheckKind::Gaussian => "gaussian",
        }
    }

    /// The factor multiplying `‖(D + Σc)^{1/2} a‖` for risk `alpha ∈ (0, 0.5]`.
    pub fn factor(self, alpha: f64) -> f64 {
        match self {
            CheckKind::Dr => dr_factor(alpha),
            CheckKind::Gaussian => gaussian_factor(alpha),
        }
    }
}

/// `sqrt((1 − α) / α)`.
pub fn dr_factor(alpha: f64) -> f64 {
    ((1.0 - alpha) / alpha).sqrt()
}

/// `Φ⁻¹(1 − α)`, computed as `−Φ⁻¹(α)`: `1 − α` rounds to 1 for the α below 1e-16 that an
/// iterative allocation gives slack constraints.
pub fn gaussian_factor(alpha: f64) -> f64 {
    (-normal_quantile(alpha)).max(0.0)
}

/// The margin is shrunk by this relative amount before its risk is computed, so that the factor
/// of the risk returned by [`face_risk`] leaves a strictly positive margin after rounding.
const RISK_MARGIN_SHRINK: f64 = 1e-9;

/// The smallest risk [`face_risk`] returns for an uncertain constraint: its factor stays finite
/// (a risk that underflowed to 0 would have an infinite one).
pub const MIN_RISK: f64 = 1e-290;

/// The least risk `α` at which the half-plane constraint with mean margin `margin` and standard
/// deviation `sigma` along its normal passes the `kind` check, i.e. `margin ≥ k(α) sigma`:
/// Cantelli's `σ² / (σ² + m²)` (DR) or `Φ(−m/σ)` (Gaussian), at the margin shrunk by 1e-9.
/// 1 when the mean itself violates it, 0 when it is certain (`sigma = 0`).
pub fn face_risk(kind: CheckKind, margin: f64, sigma: f64) -> f64 {
    if margin.is_nan() || sigma.is_nan() || margin <= 0.0 {
        return 1.0;
    }
    if sigma <= 0.0 {
        return 0.0;
    }
    let ratio = margin * (1.0 - RISK_MARGIN_SHRINK) / sigma;
    let risk = match kind {
        CheckKind::Dr => 1.0 / (1.0 + ratio * ratio),
        CheckKind::Gaussian => 0.5 * math::erfc(ratio / std::f64::consts::SQRT_2),
    };
    risk.max(MIN_RISK)
}

/// Whether a constraint with mean margin `margin` and deviation `sigma` passes at risk `alpha`
/// (`alpha = 0` passes only a certain constraint).
pub fn passes(kind: CheckKind, alpha: f64, margin: f64, sigma: f64) -> bool {
    if alpha <= 0.0 {
        return sigma <= 0.0 && is_safe(margin);
    }
    is_safe(margin - kind.factor(alpha) * sigma)
}

/// Standard normal CDF.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * math::erfc(-x / std::f64::consts::SQRT_2)
}

/// Standard normal quantile `Φ⁻¹(p)` for `p ∈ (0, 1)`: Acklam's rational approximation (relative
/// error 1.2e-9) refined by one Halley step on `erfc`, which brings it to full double precision.
pub fn normal_quantile(p: f64) -> f64 {
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383_577_518_672_69e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-03,
        3.224671290700398e-01,
        2.445134137142996e+00,
        3.754408661907416e+00,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    let x = if p < P_LOW {
        tail((-2.0 * math::ln(p)).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * math::ln(1.0 - p)).sqrt())
    };
    // Halley refinement. For p near 1 the error is measured in the upper tail to keep precision.
    let e = if p > 0.5 {
        -(0.5 * math::erfc(x / std::f64::consts::SQRT_2) - (1.0 - p))
    } else {
        0.5 * math::erfc(-x / std::f64::consts::SQRT_2) - p
    };
    let u = e * (2.0 * std::f64::consts::PI).sqrt() * math::exp(0.5 * x * x);
    x - u / (1.0 + 0.5 * x * u)
}

/// How the plan risk β is spread over a path's steps and constraints. Every allocation keeps
/// `Σ_{steps, constraints} α ≤ β` along the returned path (Boole's inequality).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Allocation {
    /// The paper's: `α = β / (T + 1)` per step over a fixed `T` (`risk.steps`), then split over
    /// the constraints by face count.
    Uniform,
    /// As `uniform`, with `T` the number of steps the path actually has (steps 1..T are
    /// checked): every step and constraint of a T-step path gets `β share / T`.
    Path,
    /// Each step's constraints get the risk they need (the fixed point of iterative risk
    /// allocation for the path), and the path is kept if the sum stays within β.
    Iterative,
}

impl Allocation {
    pub const fn name(self) -> &'static str {
        match self {
            Allocation::Uniform => "uniform",
            Allocation::Path => "path",
            Allocation::Iterative => "iterative",
        }
    }
}

/// How the plan risk is split (paper §"Risk Treatment"): `α = β / (T + 1)` per step, then
/// `α / n_total` per constraint, so obstacle i with `n_i` faces gets `α n_i / n_total`
/// ([`RiskAllocation::split`]). With the `path` and `iterative` allocations the step risk is not
/// fixed in advance: the planner uses `beta` and the constraints' shares (`split(1)`), and the
/// uniform fields below hold the split of β itself.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RiskAllocation {
    pub allocation: Allocation,
    /// Plan risk β (`None` when the scenario gives the step risk directly).
    pub beta: Option<f64>,
    /// Steps T the plan risk is spread over (`None` likewise).
    pub steps: Option<usize>,
    /// Risk per step α.
    pub alpha_step: f64,
    /// Total number of linear constraints `n_total` the step risk is divided over.
    pub constraints: usize,
    /// The face count `n_i` of each obstacle, in scenario order.
    pub faces_per_obstacle: Vec<usize>,
    /// `α n_i / n_total` for each obstacle, in scenario order.
    pub alpha_per_obstacle: Vec<f64>,
    /// `α / n_total` for **each** of the 4 world sides, when the boundary is treated
    /// probabilistically. The world check is a conjunction of its sides, so each side is tightened
    /// with its own share and the world as a whole spends `4 α / n_total`.
    pub alpha_world_side: Option<f64>,
}

impl RiskAllocation {
    /// `faces[i]` is the face count of obstacle i; the world has 4 faces and takes a share only when
    /// `world_probabilistic` (otherwise its boundary is checked on the mean alone, as the paper's
    /// bicycle scenario does).
    pub fn new(
        allocation: Allocation,
        alpha_step: f64,
        beta: Option<f64>,
        steps: Option<usize>,
        faces: &[usize],
        world_probabilistic: bool,
    ) -> Self {
        let world_faces = if world_probabilistic { 4 } else { 0 };
        let mut out = Self {
            allocation,
            beta,
            steps,
            alpha_step,
            constraints: faces.iter().sum::<usize>() + world_faces,
            faces_per_obstacle: faces.to_vec(),
            alpha_per_obstacle: Vec::new(),
            // Whether the world sides take a share; `split` fills in the value.
            alpha_world_side: world_probabilistic.then_some(0.0),
        };
        (out.alpha_per_obstacle, out.alpha_world_side) = out.split(alpha_step);
        out
    }

    /// A step risk `alpha_step` split over the constraints: `α n_i / n_total` per obstacle and
    /// `α / n_total` per world side (if the boundary is probabilistic). `split(1)` gives each
    /// constraint's share.
    pub fn split(&self, alpha_step: f64) -> (Vec<f64>, Option<f64>) {
        let total = self.constraints as f64;
        let per = |n: usize| alpha_step * n as f64 / total;
        (
            self.faces_per_obstacle.iter().map(|&n| per(n)).collect(),
            self.alpha_world_side.map(|_| per(1)),
        )
    }

    /// The same plan risk under another allocation: `uniform` needs a horizon `steps` (a
    /// scenario that gives β with `steps`, or the `alpha` alone, has one), `path` and
    /// `iterative` need β. `Err` names what is missing.
    pub fn reallocated(&self, allocation: Allocation) -> Result<Self, &'static str> {
        if allocation == self.allocation {
            return Ok(self.clone());
        }
        let alpha_step = match allocation {
            Allocation::Uniform => match (self.beta, self.steps) {
                (Some(b), Some(t)) => b / (t as f64 + 1.0),
                _ => {
                    return Err(
                        "the uniform allocation needs `risk.beta` with `risk.steps`, or `risk.alpha`",
                    );
                }
            },
            Allocation::Path | Allocation::Iterative => self
                .beta
                .ok_or("this allocation needs the plan risk `risk.beta`")?,
        };
        let mut out = self.clone();
        out.allocation = allocation;
        out.alpha_step = alpha_step;
        out.steps = self.steps.filter(|_| allocation == Allocation::Uniform);
        (out.alpha_per_obstacle, out.alpha_world_side) = self.split(alpha_step);
        Ok(out)
    }
}

/// `sqrt(aᵀ S a)` for a 2×2 symmetric `S` given as `[s_xx, s_xy, s_yy]`: `‖S^{1/2} a‖`.
#[inline]
pub fn weighted_norm(s: [f64; 3], a: Point) -> f64 {
    (a[0] * a[0] * s[0] + 2.0 * a[0] * a[1] * s[1] + a[1] * a[1] * s[2])
        .max(0.0)
        .sqrt()
}

/// Paper eq. (dr_constraint_tightening) for one obstacle: the mean `p̂` avoids the (inflated)
/// polygon with risk at most `alpha` if **some** face j satisfies
/// `a_jᵀ p̂ ≥ b_j + k(α) ‖(D + Σc)^{1/2} a_j‖`,
/// where `D` is the robot position covariance and `Σc` the obstacle's (both `[xx, xy, yy]`).
/// Returns the best face margin ([`is_safe`] when > 0), so callers can report clearance in risk terms.
#[inline]
pub fn obstacle_margin(
    mean: Point,
    robot_cov: [f64; 3],
    obstacle_cov: [f64; 3],
    polygon: &ConvexPolygon,
    factor: f64,
) -> f64 {
    let s = [
        robot_cov[0] + obstacle_cov[0],
        robot_cov[1] + obstacle_cov[1],
        robot_cov[2] + obstacle_cov[2],
    ];
    polygon
        .normals()
        .iter()
        .zip(polygon.offsets())
        .map(|(a, b)| a[0] * mean[0] + a[1] * mean[1] - b - factor * weighted_norm(s, *a))
        .fold(f64::NEG_INFINITY, f64::max)
}

/// A margin from [`obstacle_margin`] or [`world_margin`] is safe only when strictly positive:
/// touching the tightened boundary is not clearance.
#[inline]
pub fn is_safe(margin: f64) -> bool {
    margin > 0.0
}

/// The world constraint: every side satisfied with the tightening `factor` (0 checks the mean only;
/// otherwise the factor of the per-side risk `alpha_world_side`).
/// `world` is the region the robot centre must stay in (already shrunk by the robot radius).
/// Returns the smallest side margin ([`is_safe`] when > 0).
#[inline]
pub fn world_margin(mean: Point, robot_cov: [f64; 3], world: &Rect, factor: f64) -> f64 {
    world
        .half_planes()
        .iter()
        .map(|(a, b)| b - (a[0] * mean[0] + a[1] * mean[1]) - factor * weighted_norm(robot_cov, *a))
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn quantile_known_values() {
        assert!((normal_quantile(0.975) - 1.959_963_984_540_054).abs() < 1e-13);
        assert!((normal_quantile(0.5)).abs() < 1e-15);
        assert!((normal_quantile(1e-10) + 6.361_340_902_404_056).abs() < 1e-9);
        assert!((normal_quantile(1.0 - 1e-6) - 4.753_424_308_822_899).abs() < 1e-8);
        assert!((normal_quantile(0.05) + 1.644_853_626_951_472_2).abs() < 1e-13);
    }

    proptest! {
        #[test]
        fn quantile_inverts_the_cdf(p in 1e-12f64..0.999_999) {
            let x = normal_quantile(p);
            prop_assert!((normal_cdf(x) - p).abs() <= 1e-14 + 1e-12 * p);
        }

        /// Cantelli's bound is never tighter than the Gaussian quantile, for every α in (0, 0.5].
        #[test]
        fn dr_factor_dominates_gaussian(alpha in 1e-12f64..=0.5) {
            prop_assert!(dr_factor(alpha) >= gaussian_factor(alpha));
        }

        /// A mean inside the inflated obstacle is never judged safe, whatever the covariance and α.
        #[test]
        fn a_point_inside_is_never_safe(
            x in 1.0f64..3.0, y in 0.0f64..2.0,
            sxx in 0.0f64..1.0, syy in 0.0f64..1.0, rho in -0.99f64..0.99,
            alpha in 1e-9f64..=0.5, gaussian in any::<bool>(),
        ) {
            let poly = ConvexPolygon::rect(1.0, 0.0, 2.0, 2.0).unwrap().inflated(0.3);
            let cov = [sxx, rho * (sxx * syy).sqrt(), syy];
            let kind = if gaussian { CheckKind::Gaussian } else { CheckKind::Dr };
            let m = obstacle_margin([x, y], cov, [0.0; 3], &poly, kind.factor(alpha));
            prop_assert!(poly.contains([x, y]));
            prop_assert!(!is_safe(m));
        }
    }

    proptest! {
        /// The risk a face needs is the least that passes it: its own factor passes, and a
        /// tenth less does not (unless it is certain or hopeless).
        #[test]
        fn face_risk_is_the_least_risk_that_passes(
            margin in 1e-6f64..10.0, sigma in 1e-6f64..3.0, gaussian in any::<bool>(),
        ) {
            // Below a hundredth of σ the risk is within 1e-4 of 1 (DR), where `1 − α` keeps
            // too few digits for any factor; no budget β ≤ 0.5 gets there.
            prop_assume!(margin >= 0.01 * sigma);
            let kind = if gaussian { CheckKind::Gaussian } else { CheckKind::Dr };
            let r = face_risk(kind, margin, sigma);
            prop_assert!(r > 0.0 && r < 1.0);
            prop_assert!(passes(kind, r, margin, sigma), "risk {r} fails its own constraint");
            if r > 1e-280 {
                prop_assert!(!passes(kind, 0.9 * r, margin, sigma));
            }
        }
    }

    #[test]
    fn face_risk_edge_cases() {
        assert_eq!(face_risk(CheckKind::Dr, -0.1, 1.0), 1.0);
        assert_eq!(face_risk(CheckKind::Dr, 0.0, 1.0), 1.0);
        assert_eq!(face_risk(CheckKind::Gaussian, 0.5, 0.0), 0.0);
        assert!(passes(CheckKind::Gaussian, 0.0, 0.5, 0.0));
        assert!(!passes(CheckKind::Gaussian, 0.0, 0.5, 1e-9));
        // Far from the boundary the Gaussian tail underflows; the floor keeps its factor finite
        // and still passing.
        let r = face_risk(CheckKind::Gaussian, 100.0, 1.0);
        assert_eq!(r, MIN_RISK);
        assert!(passes(CheckKind::Gaussian, r, 100.0, 1.0));
        // Cantelli: σ² / (σ² + m²).
        assert!((face_risk(CheckKind::Dr, 3.0, 1.0) - 0.1).abs() < 1e-9);
        // The Gaussian factor is accurate far in the tail.
        assert!((gaussian_factor(1e-20) - 9.262_340_089_798_408).abs() < 1e-9);
    }

    #[test]
    fn obstacle_covariance_tightens() {
        let poly = ConvexPolygon::rect(0.0, 0.0, 1.0, 1.0).unwrap();
        let k = dr_factor(0.01);
        let d = [1e-4, 0.0, 1e-4];
        let without = obstacle_margin([1.2, 0.5], d, [0.0; 3], &poly, k);
        let with = obstacle_margin([1.2, 0.5], d, [1e-4, 0.0, 1e-4], &poly, k);
        assert!(with < without);
        // ‖(D)^{1/2} a‖ = 0.01 for a = e_x: margin 0.2 − 9.95·0.01.
        assert!((without - (0.2 - k * 0.01)).abs() < 1e-12);
    }

    #[test]
    fn allocation_follows_boole() {
        let beta = 0.1;
        let alpha = beta / 1001.0;
        let r = RiskAllocation::new(
            Allocation::Uniform,
            alpha,
            Some(beta),
            Some(1000),
            &[4, 4, 4, 4, 4],
            true,
        );
        assert_eq!(r.constraints, 24);
        let sum: f64 = r.alpha_per_obstacle.iter().sum::<f64>() + 4.0 * r.alpha_world_side.unwrap();
        assert!((sum - alpha).abs() < 1e-18);
        assert!((r.alpha_per_obstacle[0] - alpha * 4.0 / 24.0).abs() < 1e-18);
        let car = RiskAllocation::new(Allocation::Uniform, 0.05, None, None, &[4], false);
        assert_eq!(car.alpha_per_obstacle, vec![0.05]);
        assert_eq!(car.alpha_world_side, None);
    }
}
