//! `nrb-sim`: the plant. [`Plant`] holds the true joint state of robot and obstacles, draws the
//! cross-correlated process and sensor noise, produces measurements, and detects collision, leaving
//! the world, reaching the goal and running out of steps.
//!
//! Timing (README, "Timing"): at step t the plant measures `y_t = S(Z_t) + v_t`; given `u_t` it
//! moves to `Z_{t+1} = f(Z_t, u_t) + G w_t`, where `(w_t, v_t)` is one joint draw, so that
//! `E[w_t v_tᵀ] = M` holds between the noise that moves the state and the noise on the measurement
//! taken just before. Like the other libraries it reads no clock and does no I/O; the seed is an
//! argument.
#![forbid(unsafe_code)]

use nalgebra::DVector;
use nrb_core::scenario::{Obstacle, ProcessGain, Scenario};
use nrb_core::{ConvexPolygon, JointModel, JointNoise, NoiseSampler, Rect, Rng, SensorModel};

/// Why the plant refused an input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    #[error("input has {got} components, the model takes {expected}")]
    InputLength { expected: usize, got: usize },
    #[error("input component {index} is not finite ({value})")]
    NonFiniteInput { index: usize, value: f64 },
}

/// What happened on a step (serde: `"goal_reached"`, `{"collision": {"obstacle": 2}}`, …).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Running,
    /// The robot disk touches obstacle `obstacle` (scenario index).
    Collision {
        obstacle: usize,
    },
    /// The robot disk left the world.
    LeftWorld,
    GoalReached,
    /// `sim.max_steps` steps were taken without reaching the goal.
    Timeout,
}

impl Outcome {
    pub fn is_terminal(self) -> bool {
        !matches!(self, Outcome::Running)
    }
}

/// The true world.
#[derive(Debug, Clone)]
pub struct Plant {
    model: JointModel,
    sensor: SensorModel,
    noise: JointNoise,
    gain: f64,
    obstacles: Vec<Obstacle>,
    /// Fixed true offset of each untracked obstacle from its nominal position (drawn from its
    /// position covariance at the start).
    offsets: Vec<[f64; 2]>,
    free_world: Rect,
    goal: Rect,
    radius: f64,
    max_steps: usize,
    rng: Rng,
    state: DVector<f64>,
    next: DVector<f64>,
    w: DVector<f64>,
    v: DVector<f64>,
    t: usize,
    measured: bool,
}

impl Plant {
    /// The initial true state is drawn from the start distribution (mean and covariance of the
    /// scenario, shape of the scenario's noise distribution).
    pub fn new(scenario: &Scenario, seed: u64) -> Self {
        let mut rng = Rng::seed_from_u64(seed);
        let dist = scenario.noise.distribution;
        let mut start = NoiseSampler::new(dist, &scenario.start.covariance);
        let state = &scenario.start.mean + start.sample(&mut rng);
        let offsets = scenario
            .obstacles
            .iter()
            .map(|o| {
                if o.tracked.is_some() {
                    [0.0, 0.0]
                } else {
                    let c = nalgebra::DMatrix::from_row_slice(
                        2,
                        2,
                        &[
                            o.covariance[0],
                            o.covariance[1],
                            o.covariance[1],
                            o.covariance[2],
                        ],
                    );
                    let d = NoiseSampler::new(dist, &c).sample(&mut rng);
                    [d[0], d[1]]
                }
            })
            .collect();
        let nz = scenario.state_dim();
        let gain = match scenario.noise.process_gain {
            ProcessGain::Dt => scenario.model.dt_s,
            ProcessGain::Unit => 1.0,
        };
        Self {
            model: scenario.model.clone(),
            sensor: scenario.sensor,
            noise: JointNoise::new(
                dist,
                &scenario.noise.process,
                &scenario.noise.measurement,
                &scenario.noise.cross,
            ),
            gain,
            obstacles: scenario.obstacles.clone(),
            offsets,
            free_world: scenario.free_world(),
            goal: scenario.goal,
            radius: scenario.robot_radius_m,
            max_steps: scenario.sim.max_steps,
            rng,
            next: DVector::zeros(nz),
            w: DVector::zeros(nz),
            v: DVector::zeros(scenario.output_dim),
            state,
            t: 0,
            measured: false,
        }
    }

    /// The current step index t.
    pub fn step_index(&self) -> usize {
        self.t
    }

    /// The true joint state `Z_t`.
    pub fn state(&self) -> &[f64] {
        self.state.as_slice()
    }

    pub fn output_dim(&self) -> usize {
        self.v.len()
    }

    /// `y_t = S(Z_t) + v_t`. The first call at a step draws `(w_t, v_t)`; later calls at the same
    /// step return the same measurement.
    pub fn measure(&mut self, out: &mut [f64]) {
        if !self.measured {
            self.noise
                .sample_into(&mut self.rng, self.w.as_mut_slice(), self.v.as_mut_slice());
            self.measured = true;
        }
        let n = self.model.robot_dim();
        self.sensor.measure(self.state.as_slice(), n, out);
        for (o, v) in out.iter_mut().zip(self.v.iter()) {
            *o += v;
        }
        for &i in self.sensor.angular_outputs() {
            out[i] = nrb_core::linalg::wrap_angle(out[i]);
        }
    }

    /// Applies `u_t` and advances to t + 1.
    pub fn apply(&mut self, u: &[f64]) -> Result<Outcome, SimError> {
        let m = self.model.input_dim();
        if u.len() != m {
            return Err(SimError::InputLength {
                expected: m,
                got: u.len(),
            });
        }
        if let Some((index, &value)) = u.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(SimError::NonFiniteInput { index, value });
        }
        if !self.measured {
            // A step without a measurement still needs its process noise.
            self.noise
                .sample_into(&mut self.rng, self.w.as_mut_slice(), self.v.as_mut_slice());
        }
        self.model
            .step(self.state.as_slice(), u, self.next.as_mut_slice());
        for i in 0..self.next.len() {
            self.state[i] = self.next[i] + self.gain * self.w[i];
        }
        self.t += 1;
        self.measured = false;
        Ok(self.outcome())
    }

    /// The true shape of obstacle `i` now.
    pub fn obstacle_shape(&self, i: usize) -> ConvexPolygon {
        let o = &self.obstacles[i];
        match o.tracked {
            Some(k) => {
                let j = self.model.obstacle_index(k);
                let c = o.polygon.centroid();
                o.polygon
                    .translated([self.state[j] - c[0], self.state[j + 1] - c[1]])
            }
            None => {
                let d = o.predicted_offset(self.t as f64 * self.model.dt_s);
                o.polygon
                    .translated([d[0] + self.offsets[i][0], d[1] + self.offsets[i][1]])
            }
        }
    }

    /// Distance from the robot disk to the nearest obstacle (negative: penetration is not measured,
    /// 0 or less means contact).
    pub fn clearance(&self) -> f64 {
        let p = [self.state[0], self.state[1]];
        (0..self.obstacles.len())
            .map(|i| self.obstacle_shape(i).distance(p) - self.radius)
            .fold(f64::INFINITY, f64::min)
    }

    /// The state of the episode at the current step.
    pub fn outcome(&self) -> Outcome {
        let p = [self.state[0], self.state[1]];
        for i in 0..self.obstacles.len() {
            if self.obstacle_shape(i).distance(p) <= self.radius {
                return Outcome::Collision { obstacle: i };
            }
        }
        if !self.free_world.contains(p) {
            return Outcome::LeftWorld;
        }
        if self.goal.contains(p) {
            return Outcome::GoalReached;
        }
        if self.t >= self.max_steps {
            return Outcome::Timeout;
        }
        Outcome::Running
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> Scenario {
        let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        Scenario::from_toml_str(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
    }

    #[test]
    fn same_seed_same_trajectory_and_measurements() {
        let s = scenario("bicycle");
        let run = |seed| {
            let mut p = Plant::new(&s, seed);
            let mut y = vec![0.0; p.output_dim()];
            let mut log = Vec::new();
            for _ in 0..50 {
                p.measure(&mut y);
                log.extend_from_slice(&y);
                p.apply(&[1.0, 0.05]).unwrap();
                log.extend_from_slice(p.state());
            }
            log
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn driving_into_a_wall_is_a_collision() {
        let s = scenario("unicycle");
        let mut p = Plant::new(&s, 1);
        // From (4, 4) heading +x at 0.5 m/s the east wall (x = 5 − 0.255) is reached in < 20 steps.
        let mut outcome = Outcome::Running;
        for _ in 0..40 {
            outcome = p.apply(&[0.5, 0.0]).unwrap();
            if outcome.is_terminal() {
                break;
            }
        }
        assert_eq!(outcome, Outcome::LeftWorld);
        // Turning south from (4, 4) runs into nothing until the floor obstacle's east end is passed.
        let mut p = Plant::new(&s, 1);
        p.apply(&[0.0, -std::f64::consts::PI / 2.0 / 0.2]).unwrap();
        let mut outcome = Outcome::Running;
        for _ in 0..200 {
            outcome = p.apply(&[0.5, 0.0]).unwrap();
            if outcome.is_terminal() {
                break;
            }
        }
        assert_eq!(
            outcome,
            Outcome::LeftWorld,
            "x = 4 passes east of every obstacle"
        );
    }

    #[test]
    fn bad_inputs_are_refused() {
        let s = scenario("unicycle");
        let mut p = Plant::new(&s, 1);
        assert_eq!(
            p.apply(&[1.0]),
            Err(SimError::InputLength {
                expected: 2,
                got: 1
            })
        );
        assert!(matches!(
            p.apply(&[f64::NAN, 0.0]),
            Err(SimError::NonFiniteInput { index: 0, .. })
        ));
        assert_eq!(p.step_index(), 0);
    }

    #[test]
    fn heading_west_from_the_start_hits_the_east_bar() {
        let s = scenario("unicycle");
        let mut p = Plant::new(&s, 2);
        // Turn to face west (θ = π) in one step, then drive: the east bar spans x ∈ [1.5, 2] and
        // y ∈ [1, 4.2], so y = 4 runs into it.
        p.apply(&[0.0, std::f64::consts::PI / 0.2]).unwrap();
        let mut outcome = Outcome::Running;
        for _ in 0..200 {
            outcome = p.apply(&[0.5, 0.0]).unwrap();
            if outcome.is_terminal() {
                break;
            }
        }
        assert_eq!(outcome, Outcome::Collision { obstacle: 0 });
        assert!(p.clearance() <= 0.0);
    }

    #[test]
    fn measurement_is_repeatable_within_a_step() {
        let s = scenario("unicycle");
        let mut p = Plant::new(&s, 9);
        let (mut a, mut b) = (vec![0.0; 5], vec![0.0; 5]);
        p.measure(&mut a);
        p.measure(&mut b);
        assert_eq!(a, b);
    }
}
