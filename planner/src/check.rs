//! `RiskChecker`: DR-Feasible (paper Algorithm 2) — every step of an edge's distribution sequence
//! against every obstacle at that step's absolute time (tightened face disjunction with
//! `D + Σc`, paper eq. dr_constraint_tightening), the world (per side, or on the mean only), and
//! the segment between consecutive means against the inflated obstacles. With the `uniform`
//! allocation each constraint has its fixed risk; with `path` and `iterative` each step's
//! constraints need a risk ([`face_risk`]) and the path's running total ([`PathRisk`]) must stay
//! within β (docs/risk.md).

use std::borrow::Cow;

use nrb_core::geometry::ConvexPolygon;
use nrb_core::risk::{face_risk, is_safe, obstacle_margin, weighted_norm, world_margin};
use nrb_core::scenario::Obstacle;
use nrb_core::scenario::limits::REFERENCE_STEPS;
use nrb_core::{Allocation, CheckKind, Rect, Scenario};
use serde::Serialize;

/// Relative room left under β for the rounding of a sum over thousands of steps, so that an
/// outside checker summing the reported risks in its own order still finds them within β.
const BUDGET_ROUNDING: f64 = 1e-9;

/// The risk a path has used from the root to a node: the sum over its steps and constraints
/// (the `iterative` allocation's total) and the largest need relative to the constraint's share
/// of a step (the `path` allocation's: a T-step path is within β when `T · peak ≤ β`). With the
/// `uniform` allocation, the fixed step risks allocated so far (`peak` unused).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PathRisk {
    pub sum: f64,
    pub peak: f64,
}

impl PathRisk {
    /// This path followed by an edge's steps.
    pub fn then(self, edge: PathRisk) -> PathRisk {
        PathRisk {
            sum: self.sum + edge.sum,
            peak: self.peak.max(edge.peak),
        }
    }

    pub fn bits(&self) -> [u64; 2] {
        [self.sum.to_bits(), self.peak.to_bits()]
    }
}

/// A constraint of the check: an obstacle (by index) or the world boundary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(tag = "kind", content = "index", rename_all = "snake_case")]
pub enum Constraint {
    Obstacle(usize),
    World,
    /// The uniform allocation's horizon `risk.steps`.
    Horizon,
    /// The longest reference a plan may have (`limits::REFERENCE_STEPS`).
    Length,
}

/// The risks one step's constraints need (the `path` and `iterative` allocations), as reported
/// per step of a plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRisk {
    /// Per obstacle: the least risk at which some face passes.
    pub obstacles: Vec<f64>,
    /// Per world side (x max, y max, x min, y min: `Rect::half_planes` order), when the
    /// boundary is probabilistic.
    pub world_sides: Option<[f64; 4]>,
}
/// The collision check of one scenario, with its tightening factors computed once.
#[derive(Debug, Clone)]
pub struct RiskChecker {
    obstacles: Vec<Obstacle>,
    /// `k(α_i)` per obstacle.
    factors: Vec<f64>,
    /// `k(α_side)` for the world sides, or 0 (mean only).
    world_factor: f64,
    free_world: Rect,
    dt_s: f64,
    robot_dim: usize,
    pub kind: CheckKind,
    allocation: Allocation,
    /// β (the `path` and `iterative` allocations; with `uniform`, 0).
    beta: f64,
    /// The uniform allocation's horizon T: a path of more steps would spend more than β.
    horizon: Option<usize>,
    alpha_step: f64,
    share_per_obstacle: Vec<f64>,
    share_world_side: Option<f64>,
}

/// Where an edge failed, for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Violation {
    /// The mean is too close to (or inside) the obstacle: `margin` is the best face's tightened
    /// margin, `required_m` the tightening `k(α) σ` on that face (0 when the risk is not fixed:
    /// then the mean itself is inside).
    Obstacle {
        step: usize,
        obstacle: usize,
        margin: f64,
        required_m: f64,
    },
    World {
        step: usize,
        margin: f64,
        required_m: f64,
    },
    Segment {
        step: usize,
        obstacle: usize,
    },
    /// The path's risk would exceed β at `step` (`path`, `iterative`): `spent` is what it would
    /// be, `worst` the constraint that needed the most risk on the edge.
    Budget {
        step: usize,
        spent: f64,
        worst: Constraint,
    },
    /// The path would be longer than the uniform allocation's horizon T (`risk.steps`): its
    /// steps would spend more than β.
    Horizon {
        step: usize,
        horizon: usize,
    },
    /// The path would be longer than a reference may be (`limits::REFERENCE_STEPS`).
    Length {
        step: usize,
        limit: usize,
    },
}

impl Violation {
    /// The constraint that rejected the edge.
    pub fn constraint(&self) -> Constraint {
        match *self {
            Violation::Obstacle { obstacle, .. } | Violation::Segment { obstacle, .. } => {
                Constraint::Obstacle(obstacle)
            }
            Violation::World { .. } => Constraint::World,
            Violation::Budget { worst, .. } => worst,
            Violation::Horizon { .. } => Constraint::Horizon,
            Violation::Length { .. } => Constraint::Length,
        }
    }
}

impl RiskChecker {
    pub fn new(s: &Scenario, kind: CheckKind) -> Self {
        let shares = s.risk.split(1.0);
        Self {
            obstacles: s.obstacles.clone(),
            factors: s
                .risk
                .alpha_per_obstacle
                .iter()
                .map(|a| kind.factor(*a))
                .collect(),
            world_factor: s.risk.alpha_world_side.map_or(0.0, |a| kind.factor(a)),
            free_world: s.free_world(),
            dt_s: s.model.dt_s,
            robot_dim: s.model.robot_dim(),
            kind,
            allocation: s.risk.allocation,
            beta: match s.risk.allocation {
                Allocation::Uniform => 0.0,
                _ => s.risk.beta.unwrap_or(0.0),
            },
            alpha_step: s.risk.alpha_step,
            horizon: match s.risk.allocation {
                Allocation::Uniform => s.risk.steps,
                _ => None,
            },
            share_per_obstacle: shares.0,
            share_world_side: shares.1,
        }
    }

    /// Whether a path that has used `spent` by absolute step `step` is within the budget.
    pub fn within_budget(&self, spent: PathRisk, step: usize) -> bool {
        let limit = self.beta * (1.0 - BUDGET_ROUNDING);
        match self.allocation {
            Allocation::Uniform => self.horizon.is_none_or(|t| step <= t),
            Allocation::Path => step as f64 * spent.peak <= limit,
            Allocation::Iterative => spent.sum <= limit,
        }
    }

    /// The risk each constraint needs at absolute step `t` with joint mean `mean` and covariance
    /// `cov` (column-major, `nz × nz`).
    pub fn step_risk(&self, t: usize, mean: &[f64], cov: &[f64], nz: usize) -> StepRisk {
        let p = [mean[0], mean[1]];
        let d = [cov[0], cov[nz], cov[1 + nz]];
        let obstacles = (0..self.obstacles.len())
            .map(|i| {
                let (poly, sc) = self.obstacle_at(i, t, mean, cov, nz);
                self.obstacle_risk(p, d, sc, &poly)
            })
            .collect();
        let world_sides = self.share_world_side.map(|_| self.side_risks(p, d));
        StepRisk {
            obstacles,
            world_sides,
        }
    }

    /// The least risk at which some face of `poly` passes (1 when the mean is inside).
    fn obstacle_risk(&self, p: [f64; 2], d: [f64; 3], sc: [f64; 3], poly: &ConvexPolygon) -> f64 {
        let s = [d[0] + sc[0], d[1] + sc[1], d[2] + sc[2]];
        poly.normals()
            .iter()
            .zip(poly.offsets())
            .map(|(a, b)| {
                let margin = a[0] * p[0] + a[1] * p[1] - b;
                face_risk(self.kind, margin, weighted_norm(s, *a))
            })
            .fold(1.0, f64::min)
    }

    /// The risk each world side needs, in [`Rect::half_planes`] order.
    fn side_risks(&self, p: [f64; 2], d: [f64; 3]) -> [f64; 4] {
        self.free_world.half_planes().map(|(a, b)| {
            let margin = b - (a[0] * p[0] + a[1] * p[1]);
            face_risk(self.kind, margin, weighted_norm(d, a))
        })
    }

    /// The inflated polygon of obstacle `i` at absolute step `t` and its position covariance
    /// `[xx, xy, yy]`, given the joint mean and covariance (column-major, `nz × nz`) at that step.
    /// A static obstacle's polygon is borrowed: the check runs for every step of every edge.
    pub fn obstacle_at(
        &self,
        i: usize,
        t: usize,
        mean: &[f64],
        cov: &[f64],
        nz: usize,
    ) -> (Cow<'_, ConvexPolygon>, [f64; 3]) {
        let o = &self.obstacles[i];
        match o.tracked {
            Some(k) => {
                let j = self.robot_dim + 2 * k;
                let c = o.polygon.centroid();
                let poly = o.inflated.translated([mean[j] - c[0], mean[j + 1] - c[1]]);
                let sc = [
                    cov[j + j * nz],
                    cov[j + (j + 1) * nz],
                    cov[(j + 1) + (j + 1) * nz],
                ];
                (Cow::Owned(poly), sc)
            }
            None if o.velocity_mps == [0.0, 0.0] => (Cow::Borrowed(&o.inflated), o.covariance),
            None => (
                Cow::Owned(
                    o.inflated
                        .translated(o.predicted_offset(t as f64 * self.dt_s)),
                ),
                o.covariance,
            ),
        }
    }

    /// Checks the distributions of steps `first_step, first_step + 1, …` (`means[k]`, `covs[k]`
    /// column-major) with the segment from `previous_mean` to the first, on a path that has used
    /// `spent` before them. Returns the risk the edge uses, or the first violation.
    pub fn check_edge(
        &self,
        first_step: usize,
        previous_mean: &[f64],
        means: &[&[f64]],
        covs: &[&[f64]],
        nz: usize,
        spent: PathRisk,
    ) -> Result<PathRisk, Violation> {
        let last = first_step + means.len().saturating_sub(1);
        if last > REFERENCE_STEPS {
            return Err(Violation::Length {
                step: last,
                limit: REFERENCE_STEPS,
            });
        }
        match self.allocation {
            Allocation::Uniform => self.check_fixed(first_step, previous_mean, means, covs, nz),
            Allocation::Path | Allocation::Iterative => {
                self.check_budget(first_step, previous_mean, means, covs, nz, spent)
            }
        }
    }

    /// The `uniform` allocation: every constraint at its fixed risk.
    fn check_fixed(
        &self,
        first_step: usize,
        previous_mean: &[f64],
        means: &[&[f64]],
        covs: &[&[f64]],
        nz: usize,
    ) -> Result<PathRisk, Violation> {
        let mut prev = [previous_mean[0], previous_mean[1]];
        for (k, (m, c)) in means.iter().zip(covs).enumerate() {
            let t = first_step + k;
            if !self.within_budget(PathRisk::default(), t) {
                return Err(Violation::Horizon {
                    step: t,
                    horizon: self.horizon.unwrap_or(0),
                });
            }
            let p = [m[0], m[1]];
            let d = [c[0], c[nz], c[1 + nz]];
            let wm = world_margin(p, d, &self.free_world, self.world_factor);
            if !is_safe(wm) {
                // The tightening of the side with the smallest margin (the one that failed).
                let required_m = self
                    .free_world
                    .half_planes()
                    .iter()
                    .map(|(a, b)| {
                        let k_sigma = self.world_factor * weighted_norm(d, *a);
                        (b - (a[0] * p[0] + a[1] * p[1]) - k_sigma, k_sigma)
                    })
                    .fold(
                        (f64::INFINITY, 0.0),
                        |worst, x| {
                            if x.0 < worst.0 { x } else { worst }
                        },
                    )
                    .1;
                return Err(Violation::World {
                    step: t,
                    margin: wm,
                    required_m,
                });
            }
            for i in 0..self.obstacles.len() {
                let (poly, sc) = self.obstacle_at(i, t, m, c, nz);
                let margin = obstacle_margin(p, d, sc, &poly, self.factors[i]);
                if !is_safe(margin) {
                    return Err(Violation::Obstacle {
                        step: t,
                        obstacle: i,
                        margin,
                        required_m: self.tightening(p, d, sc, &poly, self.factors[i]),
                    });
                }
                if poly.intersects_segment(prev, p) {
                    return Err(Violation::Segment {
                        step: t,
                        obstacle: i,
                    });
                }
            }
            prev = p;
        }
        Ok(PathRisk {
            sum: self.alpha_step * means.len() as f64,
            peak: self.alpha_step,
        })
    }

    /// `k σ` on the face of `poly` with the best tightened margin: how much clearance the factor
    /// asked for there.
    fn tightening(
        &self,
        p: [f64; 2],
        d: [f64; 3],
        sc: [f64; 3],
        poly: &ConvexPolygon,
        factor: f64,
    ) -> f64 {
        let s = [d[0] + sc[0], d[1] + sc[1], d[2] + sc[2]];
        poly.normals()
            .iter()
            .zip(poly.offsets())
            .map(|(a, b)| {
                let k_sigma = factor * weighted_norm(s, *a);
                (a[0] * p[0] + a[1] * p[1] - b - k_sigma, k_sigma)
            })
            .fold((f64::NEG_INFINITY, 0.0), |best, x| {
                if x.0 > best.0 { x } else { best }
            })
            .1
    }

    /// The `path` and `iterative` allocations: each step's constraints need a risk, and the
    /// path's total must stay within β.
    fn check_budget(
        &self,
        first_step: usize,
        previous_mean: &[f64],
        means: &[&[f64]],
        covs: &[&[f64]],
        nz: usize,
        spent: PathRisk,
    ) -> Result<PathRisk, Violation> {
        let mut prev = [previous_mean[0], previous_mean[1]];
        let mut used = PathRisk::default();
        let mut worst = (Constraint::World, -1.0);
        for (k, (m, c)) in means.iter().zip(covs).enumerate() {
            let t = first_step + k;
            let p = [m[0], m[1]];
            let d = [c[0], c[nz], c[1 + nz]];
            let mut step = PathRisk::default();
            match self.share_world_side {
                Some(share) => {
                    let sides = self.side_risks(p, d);
                    for r in sides {
                        if r >= 1.0 {
                            return Err(Violation::World {
                                step: t,
                                margin: world_margin(p, d, &self.free_world, 0.0),
                                required_m: 0.0,
                            });
                        }
                        step.sum += r;
                        step.peak = step.peak.max(r / share);
                    }
                    let r = sides.iter().copied().fold(0.0, f64::max);
                    if r > worst.1 {
                        worst = (Constraint::World, r);
                    }
                }
                None => {
                    let wm = world_margin(p, d, &self.free_world, 0.0);
                    if !is_safe(wm) {
                        return Err(Violation::World {
                            step: t,
                            margin: wm,
                            required_m: 0.0,
                        });
                    }
                }
            }
            for i in 0..self.obstacles.len() {
                let (poly, sc) = self.obstacle_at(i, t, m, c, nz);
                let r = self.obstacle_risk(p, d, sc, &poly);
                if r >= 1.0 {
                    return Err(Violation::Obstacle {
                        step: t,
                        obstacle: i,
                        margin: obstacle_margin(p, d, sc, &poly, 0.0),
                        required_m: 0.0,
                    });
                }
                if poly.intersects_segment(prev, p) {
                    return Err(Violation::Segment {
                        step: t,
                        obstacle: i,
                    });
                }
                step.sum += r;
                step.peak = step.peak.max(r / self.share_per_obstacle[i]);
                if r > worst.1 {
                    worst = (Constraint::Obstacle(i), r);
                }
            }
            used = used.then(step);
            let total = spent.then(used);
            if !self.within_budget(total, t) {
                return Err(Violation::Budget {
                    step: t,
                    spent: match self.allocation {
                        Allocation::Path => t as f64 * total.peak,
                        _ => total.sum,
                    },
                    worst: worst.0,
                });
            }
            prev = p;
        }
        Ok(used)
    }

    /// Whether a sampled position is outside every inflated obstacle at t = 0 and inside the world.
    pub fn position_free(&self, p: [f64; 2]) -> bool {
        self.free_world.contains(p) && self.obstacles.iter().all(|o| !o.inflated.contains(p))
    }

    pub fn factors(&self) -> &[f64] {
        &self.factors
    }
}
