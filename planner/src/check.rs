//! `RiskChecker`: DR-Feasible (paper Algorithm 2) — every step of an edge's distribution sequence
//! against every obstacle at that step's absolute time (tightened face disjunction with
//! `D + Σc`, paper eq. dr_constraint_tightening), the world (per side, or on the mean only), and
//! the segment between consecutive means against the inflated obstacles.

use std::borrow::Cow;

use nrb_core::geometry::ConvexPolygon;
use nrb_core::risk::{is_safe, obstacle_margin, world_margin};
use nrb_core::scenario::Obstacle;
use nrb_core::{CheckKind, Rect, Scenario};
use serde::Serialize;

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
}

/// Where an edge failed, for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Violation {
    Obstacle {
        step: usize,
        obstacle: usize,
        margin: f64,
    },
    World {
        step: usize,
        margin: f64,
    },
    Segment {
        step: usize,
        obstacle: usize,
    },
}

impl RiskChecker {
    pub fn new(s: &Scenario, kind: CheckKind) -> Self {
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
        }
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
    /// column-major) with the segment from `previous_mean` to the first. Returns the first
    /// violation.
    pub fn check_edge(
        &self,
        first_step: usize,
        previous_mean: &[f64],
        means: &[&[f64]],
        covs: &[&[f64]],
        nz: usize,
    ) -> Result<(), Violation> {
        let mut prev = [previous_mean[0], previous_mean[1]];
        for (k, (m, c)) in means.iter().zip(covs).enumerate() {
            let t = first_step + k;
            let p = [m[0], m[1]];
            let d = [c[0], c[nz], c[1 + nz]];
            let wm = world_margin(p, d, &self.free_world, self.world_factor);
            if !is_safe(wm) {
                return Err(Violation::World {
                    step: t,
                    margin: wm,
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
        Ok(())
    }

    /// Whether a sampled position is outside every inflated obstacle at t = 0 and inside the world.
    pub fn position_free(&self, p: [f64; 2]) -> bool {
        self.free_world.contains(p) && self.obstacles.iter().all(|o| !o.inflated.contains(p))
    }

    pub fn factors(&self) -> &[f64] {
        &self.factors
    }
}
