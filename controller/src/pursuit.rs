//! The pursuit guess for a cold steering solve: the rollout of a law that turns toward the
//! target and drives to it, forward or in reverse, whichever costs less.
//!
//! Why: from the straight line at zero inputs the first QP is posed where the robot does not
//! move, so the heading has no effect on the position yet and the first steps pick a direction
//! of turn and of driving that nothing in that linearization informs. The SQP then ends in the
//! local minimum of that manoeuvre, such as turning the wrong way and backing out of it: above
//! IPOPT's objective (by up to a sixth) on 26 of 360 random unicycle problems. A rollout that
//! already drives the manoeuvre starts the SQP in its basin, and has no defects to close (but
//! where it leaves the world box, into which the solve clamps it).
//! The two directions are the two manoeuvres a nonholonomic robot facing away from its target
//! can make; their rollout costs are the objective itself, so the cheaper one is the better
//! start by the only measure the solve knows.

use nalgebra::SVector;
use nrb_core::RobotModel;
use nrb_core::linalg::wrap_angle;
use nrb_core::math;

/// The share of the heading error the law turns away per step (within the input bounds): half,
/// so that the turn ends in a few steps without overshooting at the bound.
const TURN_GAIN: f64 = 0.5;

/// Which way the law drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Direction {
    Forward,
    Reverse,
}

impl Direction {
    pub(crate) const BOTH: [Direction; 2] = [Direction::Forward, Direction::Reverse];

    fn sign(self) -> f64 {
        match self {
            Direction::Forward => 1.0,
            Direction::Reverse => -1.0,
        }
    }
}

/// The law's input at robot state `x` (position and heading, then the bicycle's speed):
/// the heading error to the line toward `target` (in `direction`) turned away by
/// [`TURN_GAIN`] per step, the speed along the heading only as far as the robot faces that
/// line, nothing past the target. Within the input box.
pub(crate) fn pursuit_input<const NX: usize, const NU: usize>(
    model: &RobotModel,
    dt: f64,
    x: &SVector<f64, NX>,
    target: &SVector<f64, NX>,
    direction: Direction,
    u_min: &SVector<f64, NU>,
    u_max: &SVector<f64, NU>,
) -> SVector<f64, NU> {
    let d = direction.sign();
    let (dx, dy) = (target[0] - x[0], target[1] - x[1]);
    let dist = math::hypot(dx, dy);
    let mut toward = math::atan2(dy, dx);
    if direction == Direction::Reverse {
        toward += std::f64::consts::PI;
    }
    // On the target the line toward it is undefined (atan2(0, 0) = 0) and the law's heading there
    // arbitrary; the solve corrects it, and aiming at the target's heading there is untried.
    let e = wrap_angle(toward - x[2]);
    let facing = math::cos(e).max(0.0);
    let mut u = SVector::<f64, NU>::zeros();
    match model {
        RobotModel::Unicycle => {
            let v_max = if d > 0.0 { u_max[0] } else { -u_min[0] };
            u[0] = d * (dist / dt).min(v_max.max(0.0)) * facing;
            u[1] = TURN_GAIN * e / dt;
        }
        RobotModel::Bicycle { wheelbase_m } => {
            let a_max = u_max[0].min(-u_min[0]).max(0.0);
            let v = x[3];
            // The speed from which braking at half the bound stops at the target.
            let wanted = d * (a_max * dist).sqrt() * facing;
            u[0] = (wanted - v) / dt;
            let rate = TURN_GAIN * e / dt;
            u[1] = if v.abs() > 1e-3 {
                math::atan(wheelbase_m * rate / v)
            } else {
                // At rest the steering angle acts only once the wheels roll: set it for the turn
                // the speed about to build will make. Facing away from the line (|e| ≥ π/2) no
                // speed builds, so the law stands still: one reason it does worse than the
                // straight line for the bicycle, which is not its default.
                if e == 0.0 {
                    0.0
                } else {
                    d * e.signum() * u_max[1]
                }
            };
        }
    }
    u.sup(u_min).inf(u_max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unicycle facing away from its target turns toward it, forward and reverse the other
    /// way, and drives only once it faces the line.
    #[test]
    fn the_law_turns_before_it_drives() {
        let model = RobotModel::Unicycle;
        let (lo, hi) = (
            SVector::<f64, 2>::new(-0.5, -3.0),
            SVector::<f64, 2>::new(0.5, 3.0),
        );
        let x = SVector::<f64, 3>::new(0.0, 0.0, 0.0);
        let up = SVector::<f64, 3>::new(0.0, 2.0, 0.0);
        let f = pursuit_input(&model, 0.2, &x, &up, Direction::Forward, &lo, &hi);
        let r = pursuit_input(&model, 0.2, &x, &up, Direction::Reverse, &lo, &hi);
        assert!(f[1] > 0.0 && r[1] < 0.0, "{f:?} {r:?}");
        assert!(f[0].abs() < 1e-12 && r[0].abs() < 1e-12, "{f:?} {r:?}");
        let ahead = SVector::<f64, 3>::new(2.0, 0.0, 0.0);
        let f = pursuit_input(&model, 0.2, &x, &ahead, Direction::Forward, &lo, &hi);
        assert_eq!(f, SVector::<f64, 2>::new(0.5, 0.0));
        // Within a step of the target it stops there, not past it.
        let near = SVector::<f64, 3>::new(0.05, 0.0, 0.0);
        let f = pursuit_input(&model, 0.2, &x, &near, Direction::Forward, &lo, &hi);
        assert!((f[0] * 0.2 - 0.05).abs() < 1e-12, "{f:?}");
    }
}
