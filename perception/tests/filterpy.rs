//! The UKF against an independent reference: filterpy's `UnscentedKalmanFilter` with
//! `MerweScaledSigmaPoints`, on both scenario models, with and without cross-correlated noise.
//! The fixtures come from `perception/reference/filterpy_ukf.py` (which simulates the data and
//! runs filterpy); here the same inputs and measurements go through our filter and every posterior
//! mean and covariance must agree to 1e-9 (relative to the scale of the quantity).

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use nrb_core::scenario::UkfParams;
use nrb_core::{JointModel, RobotModel, SensorModel};
use nrb_perception::{Decorrelated, Gaussian, Ukf};
use serde_json::Value;

fn fixture(name: &str) -> Value {
    let path = format!(
        "{}/../tests/fixtures/filterpy/{name}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn vector(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn matrix(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(vector).collect();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn fixed<const R: usize, const C: usize>(m: &DMatrix<f64>) -> SMatrix<f64, R, C> {
    SMatrix::from_column_slice(m.as_slice())
}

/// Largest disagreement, relative to the reference's scale, over the whole run.
fn compare<const N: usize, const P: usize>(
    name: &str,
    model: JointModel,
    sensor: SensorModel,
) -> (f64, f64) {
    let doc = fixture(name);
    let noise = Decorrelated::<N, P>::new(
        fixed(&matrix(&doc["q"])),
        fixed(&matrix(&doc["r"])),
        fixed(&matrix(&doc["m"])),
    )
    .unwrap();
    let params = UkfParams {
        alpha: doc["alpha"].as_f64().unwrap(),
        beta: doc["beta"].as_f64().unwrap(),
        kappa: doc["kappa"].as_f64().unwrap(),
    };
    let initial =
        Gaussian::<N>::from_dynamic(&DVector::from_vec(vector(&doc["x0"])), &matrix(&doc["p0"]))
            .unwrap();
    let mut ukf = Ukf::<N, P>::new(model, sensor, noise, params, initial).unwrap();
    let inputs: Vec<Vec<f64>> = doc["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(vector)
        .collect();
    let ys: Vec<SVector<f64, P>> = doc["measurements"]
        .as_array()
        .unwrap()
        .iter()
        .map(|y| SVector::from_column_slice(&vector(y)))
        .collect();
    let means = doc["means"].as_array().unwrap();
    let covs = doc["covariances"].as_array().unwrap();
    assert!(means.len() > 200, "a few hundred steps");
    let (mut worst_mean, mut worst_cov) = (0.0_f64, 0.0_f64);
    for t in 0..ys.len() {
        if t > 0 {
            ukf.predict(&inputs[t - 1], Some(&ys[t - 1])).unwrap();
        }
        ukf.update(&ys[t]).unwrap();
        let est = ukf.estimate();
        let m_ref = vector(&means[t]);
        let p_ref = matrix(&covs[t]);
        for (ours, theirs) in est.mean.iter().zip(&m_ref) {
            worst_mean = worst_mean.max((ours - theirs).abs() / theirs.abs().max(1.0));
        }
        let scale = p_ref.abs().max();
        for i in 0..N {
            for j in 0..N {
                worst_cov = worst_cov.max((est.covariance[(i, j)] - p_ref[(i, j)]).abs() / scale);
            }
        }
    }
    eprintln!(
        "{name}: worst relative difference mean {worst_mean:.2e}, covariance {worst_cov:.2e}"
    );
    (worst_mean, worst_cov)
}

fn unicycle() -> (JointModel, SensorModel) {
    (
        JointModel {
            robot: RobotModel::Unicycle,
            dt_s: 0.2,
            obstacle_velocities_mps: vec![[0.0, 0.0]],
        },
        SensorModel::FullState,
    )
}

fn bicycle() -> (JointModel, SensorModel) {
    (
        JointModel {
            robot: RobotModel::Bicycle { wheelbase_m: 2.9 },
            dt_s: 0.2,
            obstacle_velocities_mps: vec![[0.0, 0.0]],
        },
        SensorModel::range_bearing([-75.0, -75.0], 0.01),
    )
}

const TOL: f64 = 1e-9;

#[test]
fn unicycle_matches_filterpy() {
    let (m, s) = unicycle();
    let (dm, dc) = compare::<5, 5>("unicycle", m, s);
    assert!(dm < TOL && dc < TOL, "{dm:e} {dc:e}");
}

#[test]
fn unicycle_with_correlated_noise_matches_filterpy() {
    let (m, s) = unicycle();
    let (dm, dc) = compare::<5, 5>("unicycle_correlated", m, s);
    assert!(dm < TOL && dc < TOL, "{dm:e} {dc:e}");
}

#[test]
fn bicycle_matches_filterpy() {
    let (m, s) = bicycle();
    let (dm, dc) = compare::<6, 4>("bicycle", m, s);
    assert!(dm < TOL && dc < TOL, "{dm:e} {dc:e}");
}

#[test]
fn bicycle_with_correlated_noise_matches_filterpy() {
    let (m, s) = bicycle();
    let (dm, dc) = compare::<6, 4>("bicycle_correlated", m, s);
    assert!(dm < TOL && dc < TOL, "{dm:e} {dc:e}");
}
