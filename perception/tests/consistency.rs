//! Correctness evidence beyond the filterpy comparison: the UKF (and EKF) equal the Kalman filter
//! on a linear model, NEES/NIS stay inside their 95% bands over a 200-run Monte Carlo on both
//! scenario models, propagation is deterministic, and a broken covariance is an error, not a panic.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use nrb_core::math;
use nrb_core::scenario::UkfParams;
use nrb_core::{JointModel, RobotModel, Scenario, SensorModel};
use nrb_perception::{Decorrelated, Ekf, FilterError, Gaussian, Propagator, Stage, Ukf};
use nrb_sim::Plant;

fn scenario_text(name: &str) -> String {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(path).unwrap()
}

fn scenario(name: &str) -> Scenario {
    Scenario::from_toml_str(&scenario_text(name), name).unwrap()
}

/// The plain Kalman filter for `Z⁺ = Z + c + G w` (v = 0 makes the unicycle linear), `y = Z + v`,
/// with the correlated-noise form `x⁻ = x + c + H (y_prev − x)`, written from the textbook and
/// independent of the library.
struct Kalman {
    x: DVector<f64>,
    p: DMatrix<f64>,
    q_star: DMatrix<f64>,
    r: DMatrix<f64>,
    h: DMatrix<f64>,
}

impl Kalman {
    fn predict(&mut self, c: &DVector<f64>, y_prev: &DVector<f64>) {
        let n = self.x.len();
        let f = DMatrix::identity(n, n) - &self.h;
        self.x = &self.x + c + &self.h * (y_prev - &self.x);
        self.p = &f * &self.p * f.transpose() + &self.q_star;
    }

    fn update(&mut self, y: &DVector<f64>) {
        let s = &self.p + &self.r;
        let k = &self.p * s.clone().try_inverse().unwrap();
        self.x = &self.x + &k * (y - &self.x);
        self.p = &self.p - &k * s * k.transpose();
    }
}

fn linear_case(cross_scale: f64) {
    const N: usize = 5;
    let model = JointModel {
        robot: RobotModel::Unicycle,
        dt_s: 0.2,
        obstacle_velocities_mps: vec![[0.1, -0.05]],
    };
    let q = SMatrix::<f64, N, N>::from_diagonal(&SVector::from([2e-3, 1e-3, 3e-3, 1e-3, 2e-3]));
    let r = SMatrix::<f64, N, N>::from_diagonal(&SVector::from([1e-3, 2e-3, 1e-3, 3e-3, 1e-3]));
    let m = SMatrix::<f64, N, N>::identity() * cross_scale;
    let noise = Decorrelated::new(q, r, m).unwrap();
    let mut p0 = SMatrix::<f64, N, N>::identity() * 0.1;
    p0[(0, 1)] = 0.03;
    p0[(1, 0)] = 0.03;
    let x0 = SVector::<f64, N>::from([1.0, -2.0, 0.3, 2.0, 2.5]);
    let initial = Gaussian {
        mean: x0,
        covariance: p0,
    };
    let params = UkfParams {
        alpha: 1.0,
        beta: 2.0,
        kappa: 3.0 - N as f64,
    };
    let mut ukf = Ukf::new(
        model.clone(),
        SensorModel::FullState,
        noise.clone(),
        params,
        initial,
    )
    .unwrap();
    let mut ekf = Ekf::new(model, SensorModel::FullState, noise.clone(), initial).unwrap();
    let dyn_m = |s: &SMatrix<f64, N, N>| DMatrix::from_column_slice(N, N, s.as_slice());
    let mut kf = Kalman {
        x: DVector::from_column_slice(x0.as_slice()),
        p: dyn_m(&p0),
        q_star: dyn_m(&noise.process),
        r: dyn_m(&r),
        h: dyn_m(&noise.gain),
    };
    let mut y_prev = SVector::<f64, N>::zeros();
    for t in 0..100 {
        let omega = 0.3 * math::cos(t as f64 * 0.1);
        // A deterministic, wandering measurement sequence: linearity, not realism, is the point.
        let y = SVector::<f64, N>::from_fn(|i, _| {
            x0[i] + 0.05 * math::sin((t * (i + 1)) as f64 * 0.37) + 0.01 * t as f64
        });
        if t > 0 {
            let u = [0.0, omega];
            ukf.predict(&u, Some(&y_prev)).unwrap();
            ekf.predict(&u, Some(&y_prev)).unwrap();
            let c = DVector::from_vec(vec![0.0, 0.0, 0.2 * omega, 0.02, -0.01]);
            kf.predict(&c, &DVector::from_column_slice(y_prev.as_slice()));
        }
        ukf.update(&y).unwrap();
        ekf.update(&y).unwrap();
        kf.update(&DVector::from_column_slice(y.as_slice()));
        for (name, est) in [("ukf", ukf.estimate()), ("ekf", ekf.estimate())] {
            let scale = kf.p.abs().max();
            for i in 0..N {
                assert!(
                    (est.mean[i] - kf.x[i]).abs() < 1e-12 * kf.x[i].abs().max(1.0),
                    "{name} t={t} mean {i}"
                );
                for j in 0..N {
                    assert!(
                        (est.covariance[(i, j)] - kf.p[(i, j)]).abs() < 1e-12 * scale,
                        "{name} t={t} P({i},{j}): {} vs {}",
                        est.covariance[(i, j)],
                        kf.p[(i, j)]
                    );
                }
            }
        }
        y_prev = y;
    }
}

#[test]
fn ukf_and_ekf_equal_the_kalman_filter_on_a_linear_model() {
    linear_case(0.0);
}

#[test]
fn with_correlated_noise_too() {
    linear_case(4e-4);
}

/// Wilson–Hilferty approximation of the χ² quantile (accurate to < 0.1% for k in the hundreds).
fn chi2_quantile(p: f64, k: f64) -> f64 {
    let z = nrb_core::risk::normal_quantile(p);
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

struct Consistency {
    in_band_nees: f64,
    in_band_nis: f64,
    mean_nees: f64,
    mean_nis: f64,
}

/// 200 runs of plant + UKF; per step, the average NEES and NIS over the runs against the 95%
/// band of χ²(runs · dim) / runs.
fn monte_carlo<const N: usize, const P: usize>(
    s: &Scenario,
    steps: usize,
    input: impl Fn(usize) -> [f64; 2],
) -> Consistency {
    let runs = 200;
    let mut nees = vec![0.0; steps];
    let mut nis = vec![0.0; steps];
    for run in 0..runs {
        let mut plant = Plant::new(s, 1000 + run as u64);
        let mut ukf = Ukf::<N, P>::from_scenario(s).unwrap();
        let mut y = SVector::<f64, P>::zeros();
        let mut y_prev = y;
        for t in 0..steps {
            if t > 0 {
                let u = input(t - 1);
                plant.apply(&u).unwrap();
                ukf.predict(&u, Some(&y_prev)).unwrap();
            }
            plant.measure(y.as_mut_slice());
            let (y_hat, innov_cov) = {
                // The innovation is taken against the prior's predicted measurement.
                ukf.update(&y).unwrap();
                *ukf.innovation().unwrap()
            };
            let mut r = y - y_hat;
            for &i in s.sensor.angular_outputs() {
                r[i] = nrb_core::linalg::wrap_angle(r[i]);
            }
            nis[t] += (r.transpose() * innov_cov.try_inverse().unwrap() * r)[(0, 0)] / runs as f64;
            let est = ukf.estimate();
            let e = SVector::<f64, N>::from_column_slice(plant.state()) - est.mean;
            let p_inv = est.covariance.try_inverse().unwrap();
            nees[t] += (e.transpose() * p_inv * e)[(0, 0)] / runs as f64;
            y_prev = y;
        }
    }
    let band = |dim: usize| {
        let k = (runs * dim) as f64;
        (
            chi2_quantile(0.025, k) / runs as f64,
            chi2_quantile(0.975, k) / runs as f64,
        )
    };
    let frac = |v: &[f64], (lo, hi): (f64, f64)| {
        v.iter().filter(|x| **x >= lo && **x <= hi).count() as f64 / v.len() as f64
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    Consistency {
        in_band_nees: frac(&nees, band(N)),
        in_band_nis: frac(&nis, band(P)),
        mean_nees: mean(&nees),
        mean_nis: mean(&nis),
    }
}

fn check(name: &str, c: Consistency, n: usize, p: usize) {
    eprintln!(
        "{name}: NEES mean {:.3} (n = {n}), {:.0}% of steps in band; NIS mean {:.3} (p = {p}), {:.0}% in band",
        c.mean_nees,
        100.0 * c.in_band_nees,
        c.mean_nis,
        100.0 * c.in_band_nis
    );
    // 95% bands: a consistent filter has about 95% of steps inside; allow for the steps being
    // correlated in time.
    assert!(
        c.in_band_nees >= 0.85,
        "{name}: NEES in band {:.2}",
        c.in_band_nees
    );
    assert!(
        c.in_band_nis >= 0.85,
        "{name}: NIS in band {:.2}",
        c.in_band_nis
    );
    assert!(
        (c.mean_nees / n as f64 - 1.0).abs() < 0.1,
        "{name}: mean NEES {}",
        c.mean_nees
    );
    assert!(
        (c.mean_nis / p as f64 - 1.0).abs() < 0.1,
        "{name}: mean NIS {}",
        c.mean_nis
    );
}

#[test]
fn bicycle_ukf_is_consistent() {
    let s = scenario("bicycle");
    let c = monte_carlo::<6, 4>(&s, 100, |t| {
        [
            if t < 20 { 0.5 } else { 0.0 },
            0.1 * math::sin(t as f64 * 0.05),
        ]
    });
    check("bicycle", c, 6, 4);
}

#[test]
fn unicycle_ukf_is_consistent_with_gaussian_noise() {
    // The paper's 1e-7 noise makes the check numerically trivial; 1e-3 exercises the nonlinearity.
    let text = scenario_text("unicycle")
        .replace("distribution = \"laplace\"", "distribution = \"gaussian\"")
        .replace(
            "process = [1e-7, 1e-7, 1e-7, 0.0, 0.0]",
            "process = [1e-3, 1e-3, 1e-3, 0.0, 0.0]",
        )
        .replace("measurement = 1e-7", "measurement = 1e-3");
    let s = Scenario::from_toml_str(&text, "unicycle-1e-3").unwrap();
    assert_eq!(s.noise.measurement[(0, 0)], 1e-3);
    let c = monte_carlo::<5, 5>(&s, 100, |t| [0.4, 0.5 * math::sin(t as f64 * 0.07)]);
    check("unicycle", c, 5, 5);
}

#[test]
fn propagation_is_deterministic_and_shrinks_the_start_covariance() {
    let s = scenario("unicycle");
    let f = Ukf::<5, 5>::from_scenario(&s).unwrap();
    let start = *f.estimate();
    let mut p = Propagator::new(f, &s.model, s.sensor);
    let inputs: Vec<f64> = (0..30)
        .flat_map(|k| [0.5, 0.2 * math::sin(k as f64)])
        .collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    p.run(&start, &inputs, 2, &mut a).unwrap();
    p.run(&start, &inputs, 2, &mut b).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.len(), 30);
    // With a 1e-7 full-state sensor the 0.1 start covariance collapses at the first update.
    assert!(a[0].covariance[(0, 0)] < 1e-6);
    assert!(a.iter().all(|g| g.covariance.trace() < 1e-5));
    // The mean is pulled onto the nominal Euler trajectory of the inputs (the sensor is precise).
    let mut x = [start.mean[0], start.mean[1], start.mean[2]];
    for (k, u) in inputs.chunks(2).enumerate() {
        let mut next = [0.0; 3];
        s.model.robot.step(0.2, &x, u, &mut next);
        x = next;
        for (ours, nominal) in a[k].mean.iter().zip(&x) {
            assert!(
                (ours - nominal).abs() < 1e-5,
                "step {k}: {ours} vs {nominal}"
            );
        }
    }
}

#[test]
fn a_broken_covariance_is_an_error_not_a_panic() {
    let s = scenario("bicycle");
    let mut ukf = Ukf::<6, 4>::from_scenario(&s).unwrap();
    let mut bad = *ukf.estimate();
    bad.covariance[(2, 2)] = -1.0;
    ukf.set_estimate(bad);
    assert_eq!(
        ukf.predict(&[0.0, 0.0], None),
        Err(FilterError::NotPositiveDefinite {
            stage: Stage::Posterior
        })
    );
    let mut ukf = Ukf::<6, 4>::from_scenario(&s).unwrap();
    assert_eq!(
        ukf.predict(&[f64::NAN, 0.0], None),
        Err(FilterError::NonFinite {
            stage: Stage::Prior
        })
    );
    let mut ekf = Ekf::<6, 4>::from_scenario(&s).unwrap();
    let mut at_landmark = *ekf.estimate();
    at_landmark.mean[0] = -75.0;
    at_landmark.mean[1] = -75.0;
    ekf.set_estimate(at_landmark);
    assert!(matches!(
        ekf.update(&SVector::zeros()),
        Err(FilterError::Sensor(_))
    ));
    // Wrong sizes for the scenario are refused at construction.
    assert!(matches!(
        Ukf::<5, 5>::from_scenario(&s),
        Err(FilterError::Dimension { .. })
    ));
}

/// The planner's `planner.estimator = "ekf"`: on a model that is linear along the inputs (the
/// unicycle turning on the spot, full-state sensing) the EKF's propagation is the UKF's (both
/// are the Kalman filter there); on the bicycle's range/bearing sensing they part, and the EKF's
/// covariances stay symmetric positive definite.
#[test]
fn ekf_propagation_equals_the_ukf_where_linear_and_differs_on_the_bicycle() {
    let s = scenario("unicycle");
    let ukf = Ukf::<5, 5>::from_scenario(&s).unwrap();
    let start = *ukf.estimate();
    let mut by_ukf = Propagator::new(ukf, &s.model, s.sensor);
    let mut by_ekf = Propagator::new(Ekf::<5, 5>::from_scenario(&s).unwrap(), &s.model, s.sensor);
    let turning: Vec<f64> = (0..30)
        .flat_map(|k| [0.0, 0.3 * math::cos(k as f64 * 0.4)])
        .collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    by_ukf.run(&start, &turning, 2, &mut a).unwrap();
    by_ekf.run(&start, &turning, 2, &mut b).unwrap();
    for (k, (u, e)) in a.iter().zip(&b).enumerate() {
        let scale = u.covariance.norm();
        assert!(
            (u.covariance - e.covariance).norm() <= 1e-9 * scale,
            "step {k}: {} vs {}",
            u.covariance,
            e.covariance
        );
        assert!((u.mean - e.mean).norm() <= 1e-9, "step {k}");
    }

    let s = scenario("bicycle");
    let ukf = Ukf::<6, 4>::from_scenario(&s).unwrap();
    let start = *ukf.estimate();
    let mut by_ukf = Propagator::new(ukf, &s.model, s.sensor);
    let mut by_ekf = Propagator::new(Ekf::<6, 4>::from_scenario(&s).unwrap(), &s.model, s.sensor);
    let driving: Vec<f64> = (0..40)
        .flat_map(|k| {
            [
                if k < 20 { 1.0 } else { 0.0 },
                0.3 * math::sin(k as f64 * 0.2),
            ]
        })
        .collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    by_ukf.run(&start, &driving, 2, &mut a).unwrap();
    by_ekf.run(&start, &driving, 2, &mut b).unwrap();
    let gap = a
        .iter()
        .zip(&b)
        .map(|(u, e)| (u.covariance - e.covariance).norm() / u.covariance.norm())
        .fold(0.0_f64, f64::max);
    // At the paper's noise (σ ≈ 3 cm) the second-order terms are small: about 7e-5 of the
    // covariance over these 40 steps, but far above rounding (the linear case agrees to 1e-9).
    assert!(gap > 1e-6, "the EKF's covariances equal the UKF's: {gap}");
    for (k, e) in b.iter().enumerate() {
        assert!(
            (e.covariance - e.covariance.transpose()).norm() == 0.0,
            "step {k}"
        );
        assert!(
            e.covariance.cholesky().is_some(),
            "step {k}: {}",
            e.covariance
        );
    }
}
