//! Scenario files end to end through the library: the shipped scenarios load with the paper's
//! values, and every fixture under `tests/fixtures/invalid` is rejected with its own kind and path.

use std::path::{Path, PathBuf};

use nrb_core::scenario::ErrorKind;
use nrb_core::{RobotModel, Scenario};
use proptest::prelude::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn load(rel: &str) -> Result<Scenario, nrb_core::ScenarioError> {
    let path = repo().join(rel);
    let text = std::fs::read_to_string(&path).unwrap();
    Scenario::from_toml_str(&text, rel)
}

#[test]
fn unicycle_scenario_has_the_papers_values() {
    let s = load("scenarios/unicycle.toml").unwrap();
    assert_eq!(s.robot(), RobotModel::Unicycle);
    assert_eq!(s.state_dim(), 5);
    assert_eq!(s.output_dim, 5);
    assert_eq!(s.obstacles.len(), 5);
    assert_eq!(s.start.mean.as_slice(), &[4.0, 4.0, 0.0, 1.75, 2.6]);
    assert_eq!(s.risk.constraints, 24);
    assert!((s.risk.alpha_step - 0.1 / 1001.0).abs() < 1e-18);
    // Δt-scaled process noise: (0.2)² · 1e-7.
    assert!((s.noise.effective_process[(0, 0)] - 4e-9).abs() < 1e-22);
    assert_eq!(s.steering.horizon, 30);
    assert_eq!(s.tracking.q_terminal[(0, 0)], 1000.0);
}

#[test]
fn bicycle_scenario_has_the_papers_values() {
    let s = load("scenarios/bicycle.toml").unwrap();
    assert_eq!(s.robot(), RobotModel::Bicycle { wheelbase_m: 2.9 });
    assert_eq!(s.state_dim(), 6);
    assert_eq!(s.output_dim, 4);
    assert_eq!(s.risk.alpha_per_obstacle, vec![0.05]);
    assert_eq!(s.risk.alpha_world_side, None);
    assert_eq!(s.noise.process[(5, 5)], 0.0);
    assert_eq!(s.planner.goal_nodes, Some(2));
}

fn kind_name(k: ErrorKind) -> String {
    serde_json::to_value(k)
        .unwrap()
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn every_invalid_fixture_is_rejected_with_its_own_kind_and_path() {
    let dir = repo().join("tests/fixtures/invalid");
    let mut seen_kinds = std::collections::BTreeSet::new();
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let header = text.lines().next().unwrap();
        let mut expect = header
            .strip_prefix("# expect: ")
            .expect("fixture header")
            .split(' ');
        let (kind, key) = (expect.next().unwrap(), expect.next().unwrap());
        let origin = path.file_name().unwrap().to_string_lossy().to_string();
        let err = Scenario::from_toml_str(&text, &origin).expect_err(&origin);
        assert_eq!(kind_name(err.kind), kind, "{origin}: {err}");
        assert_eq!(err.path, key, "{origin}: {err}");
        let shown = err.to_string();
        assert!(shown.starts_with(&format!("{origin}: {key}: ")), "{shown}");
        seen_kinds.insert(kind.to_string());
        count += 1;
    }
    assert!(count >= 15, "only {count} fixtures");
    for required in [
        "syntax",
        "unknown_key",
        "missing_key",
        "wrong_type",
        "non_finite",
        "not_symmetric",
        "not_positive_definite",
        "decorrelated_not_positive",
        "risk_out_of_range",
        "outside_world",
        "start_in_obstacle",
        "wrong_length",
        "too_large",
    ] {
        assert!(seen_kinds.contains(required), "no fixture for {required}");
    }
}

fn with_start_covariance(c: &str) -> String {
    let base = std::fs::read_to_string(repo().join("scenarios/unicycle.toml")).unwrap();
    base.replace(
        "covariance = [0.1, 0.1, 0.1, 1e-4, 1e-4]",
        &format!("covariance = {c}"),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Any symmetric matrix with a negative eigenvalue is refused as a start covariance, and any
    /// `A Aᵀ + εI` accepted.
    #[test]
    fn start_covariance_definiteness_decides(entries in prop::collection::vec(-1.0f64..1.0, 25), shift in 0.01f64..2.0) {
        let a = nalgebra::DMatrix::from_row_slice(5, 5, &entries);
        let pd = &a * a.transpose() + nalgebra::DMatrix::identity(5, 5) * 0.01;
        let rows = |m: &nalgebra::DMatrix<f64>| {
            let r: Vec<String> = (0..5).map(|i| format!("[{}]", (0..5).map(|j| format!("{:e}", m[(i, j)])).collect::<Vec<_>>().join(", "))).collect();
            format!("[{}]", r.join(", "))
        };
        let text = with_start_covariance(&rows(&pd));
        prop_assert!(Scenario::from_toml_str(&text, "pd").is_ok());
        let lo = pd.clone().symmetric_eigenvalues().min();
        let indefinite = &pd - nalgebra::DMatrix::identity(5, 5) * (lo + shift);
        let text = with_start_covariance(&rows(&indefinite));
        let err = Scenario::from_toml_str(&text, "indefinite").unwrap_err();
        prop_assert_eq!(err.kind, ErrorKind::NotPositiveDefinite);
        prop_assert_eq!(err.path, "start.covariance");
    }

    /// α anywhere outside (0, 0.5] is refused, anywhere inside accepted.
    #[test]
    fn alpha_range(alpha in -1.0f64..2.0) {
        let base = std::fs::read_to_string(repo().join("scenarios/bicycle.toml")).unwrap();
        let text = base.replace("alpha = 0.05\n", &format!("alpha = {alpha:e}\n"));
        let r = Scenario::from_toml_str(&text, "alpha");
        if alpha > 0.0 && alpha <= 0.5 {
            prop_assert!(r.is_ok());
        } else {
            prop_assert_eq!(r.unwrap_err().kind, ErrorKind::RiskOutOfRange);
        }
    }
}

/// `planner.covariance = "closed_loop"` models uncorrelated noise only: with `noise.cross ≠ 0`
/// the file is refused naming the key; with `cross = 0` it loads.
#[test]
fn closed_loop_covariance_needs_uncorrelated_noise() {
    let text = std::fs::read_to_string(repo().join("scenarios/unicycle.toml")).unwrap();
    let closed = text.replacen(
        "check = \"dr\"",
        "check = \"dr\"\ncovariance = \"closed_loop\"",
        1,
    );
    assert_ne!(closed, text);
    let s = Scenario::from_toml_str(&closed, "closed").unwrap();
    assert_eq!(
        s.planner.covariance,
        nrb_core::scenario::CovarianceModel::ClosedLoop
    );
    // M nonzero on the robot's x only (the obstacle's process noise is 0, so M must be there).
    let correlated = closed.replacen(
        "cross = 0.0 ",
        "cross = [[1e-8, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0]] ",
        1,
    );
    assert_ne!(correlated, closed);
    let err = Scenario::from_toml_str(&correlated, "correlated").unwrap_err();
    assert_eq!(err.path, "planner.covariance", "{err}");
    assert_eq!(err.kind, ErrorKind::InvalidValue, "{err}");
}

/// `[steering] guess` defaults by model, can be named, and is refused in `[tracking]` with its key.
#[test]
fn the_steering_guess_defaults_by_model_and_belongs_to_steering() {
    use nrb_core::scenario::SteeringGuess;
    assert_eq!(
        load("scenarios/unicycle.toml").unwrap().steering_guess,
        SteeringGuess::Pursuit
    );
    assert_eq!(
        load("scenarios/bicycle.toml").unwrap().steering_guess,
        SteeringGuess::StraightLine
    );
    let text = std::fs::read_to_string(repo().join("scenarios/unicycle.toml")).unwrap();
    let named = text.replacen("[steering]\n", "[steering]\nguess = \"straight_line\"\n", 1);
    assert_ne!(named, text);
    let s = Scenario::from_toml_str(&named, "named").unwrap();
    assert_eq!(s.steering_guess, SteeringGuess::StraightLine);
    let tracking = text.replacen("[tracking]\n", "[tracking]\nguess = \"pursuit\"\n", 1);
    assert_ne!(tracking, text);
    let err = Scenario::from_toml_str(&tracking, "tracking").unwrap_err();
    assert_eq!(err.path, "tracking.guess", "{err}");
    assert_eq!(err.kind, ErrorKind::InvalidValue, "{err}");
    let unknown = text.replacen("[steering]\n", "[steering]\nguess = \"spiral\"\n", 1);
    let err = Scenario::from_toml_str(&unknown, "unknown").unwrap_err();
    assert!(err.to_string().contains("spiral"), "{err}");
}

/// `max_iterations` defaults to 100, the bicycle's steering names 500, and a cap of 0 or above the
/// limit is refused with its key.
#[test]
fn the_sqp_iteration_cap_is_a_key_of_each_nmpc() {
    let u = load("scenarios/unicycle.toml").unwrap();
    assert_eq!(u.steering.max_iterations, 100);
    assert_eq!(u.tracking.max_iterations, 100);
    assert_eq!(
        load("scenarios/bicycle.toml")
            .unwrap()
            .steering
            .max_iterations,
        500
    );
    let text = std::fs::read_to_string(repo().join("scenarios/unicycle.toml")).unwrap();
    for (value, kind) in [
        ("0", ErrorKind::InvalidValue),
        ("10001", ErrorKind::TooLarge),
    ] {
        let bad = text.replacen(
            "[tracking]\n",
            &format!("[tracking]\nmax_iterations = {value}\n"),
            1,
        );
        assert_ne!(bad, text);
        let err = Scenario::from_toml_str(&bad, "cap").unwrap_err();
        assert_eq!(err.path, "tracking.max_iterations", "{err}");
        assert_eq!(err.kind, kind, "{err}");
    }
}

/// `planner.rollout_reach_m` is a positive distance that applies only to rolled-out re-steers:
/// taken with `resteer = "rollout"` (the bicycle's default), refused with its key otherwise or
/// when not positive; absent, there is no bound.
#[test]
fn the_rollout_reach_needs_rolled_out_resteers() {
    let bicycle = std::fs::read_to_string(repo().join("scenarios/bicycle.toml")).unwrap();
    assert_eq!(
        load("scenarios/bicycle.toml")
            .unwrap()
            .planner
            .rollout_reach_m,
        None
    );
    let with =
        |text: &str, keys: &str| text.replacen("[planner]\n", &format!("[planner]\n{keys}\n"), 1);
    let s = Scenario::from_toml_str(&with(&bicycle, "rollout_reach_m = 2.5"), "reach").unwrap();
    assert_eq!(s.planner.rollout_reach_m, Some(2.5));
    for (keys, kind) in [
        ("rollout_reach_m = 0.0", ErrorKind::InvalidValue),
        ("rollout_reach_m = -1.0", ErrorKind::InvalidValue),
        ("rollout_reach_m = nan", ErrorKind::NonFinite),
        (
            "rollout_reach_m = 1.0\nresteer = \"warm\"",
            ErrorKind::InvalidValue,
        ),
    ] {
        let err = Scenario::from_toml_str(&with(&bicycle, keys), "bad").unwrap_err();
        assert_eq!(err.path, "planner.rollout_reach_m", "{keys}: {err}");
        assert_eq!(err.kind, kind, "{err}");
    }
    let unicycle = std::fs::read_to_string(repo().join("scenarios/unicycle.toml")).unwrap();
    let err =
        Scenario::from_toml_str(&with(&unicycle, "rollout_reach_m = 1.0"), "cold").unwrap_err();
    assert!(err.to_string().contains("cold"), "{err}");
}

/// `planner.resteer` defaults by model (cold for the unicycle, rolled out for the bicycle), can be
/// named, and an unknown name is refused with its key.
#[test]
fn the_resteer_start_defaults_by_model() {
    use nrb_core::scenario::Resteer;
    assert_eq!(
        load("scenarios/unicycle.toml").unwrap().planner.resteer,
        Resteer::Cold
    );
    assert_eq!(
        load("scenarios/bicycle.toml").unwrap().planner.resteer,
        Resteer::Rollout
    );
    let text = std::fs::read_to_string(repo().join("scenarios/unicycle.toml")).unwrap();
    let named = text.replacen("[planner]\n", "[planner]\nresteer = \"warm\"\n", 1);
    assert_ne!(named, text);
    let s = Scenario::from_toml_str(&named, "named").unwrap();
    assert_eq!(s.planner.resteer, Resteer::Warm);
    let named = text.replacen("[planner]\n", "[planner]\nresteer = \"rollout\"\n", 1);
    let s = Scenario::from_toml_str(&named, "named").unwrap();
    assert_eq!(s.planner.resteer, Resteer::Rollout);
    let unknown = text.replacen("[planner]\n", "[planner]\nresteer = \"lukewarm\"\n", 1);
    let err = Scenario::from_toml_str(&unknown, "unknown").unwrap_err();
    assert!(err.to_string().contains("lukewarm"), "{err}");
    assert_eq!(err.path, "planner.resteer", "{err}");
    assert_eq!(err.kind, ErrorKind::InvalidValue, "{err}");
}

/// `planner.sampling` is `uniform` unless named, and `informed` can be named (an unknown name is
/// refused by the fixture `sampling_unknown`).
#[test]
fn sampling_is_uniform_unless_named() {
    use nrb_core::scenario::Sampling;
    for name in ["scenarios/unicycle.toml", "scenarios/bicycle.toml"] {
        assert_eq!(load(name).unwrap().planner.sampling, Sampling::Uniform);
    }
    let text = std::fs::read_to_string(repo().join("scenarios/bicycle.toml")).unwrap();
    let named = text.replacen("[planner]\n", "[planner]\nsampling = \"informed\"\n", 1);
    assert_ne!(named, text);
    let s = Scenario::from_toml_str(&named, "named").unwrap();
    assert_eq!(s.planner.sampling, Sampling::Informed);
}

/// `[steering] solver` defaults by model (the interior point for the bicycle, the SQP for the
/// unicycle), can be named, refuses an unknown method, and is refused in `[tracking]`; the
/// planner's `edge_solver` is the SQP unless named, apart from it.
#[test]
fn the_steering_solver_defaults_by_model_and_belongs_to_steering() {
    use nrb_core::scenario::SteeringSolver;
    assert_eq!(
        load("scenarios/unicycle.toml").unwrap().steering_solver,
        SteeringSolver::Sqp
    );
    assert_eq!(
        load("scenarios/bicycle.toml").unwrap().steering_solver,
        SteeringSolver::InteriorPoint
    );
    let text = std::fs::read_to_string(repo().join("scenarios/unicycle.toml")).unwrap();
    let named = text.replacen(
        "[steering]\n",
        "[steering]\nsolver = \"interior_point\"\n",
        1,
    );
    assert_ne!(named, text);
    let s = Scenario::from_toml_str(&named, "named").unwrap();
    assert_eq!(s.steering_solver, SteeringSolver::InteriorPoint);
    let tracking = text.replacen("[tracking]\n", "[tracking]\nsolver = \"sqp\"\n", 1);
    assert_ne!(tracking, text);
    let err = Scenario::from_toml_str(&tracking, "tracking").unwrap_err();
    assert_eq!(err.path, "tracking.solver", "{err}");
    assert_eq!(err.kind, ErrorKind::InvalidValue, "{err}");
    assert_eq!(
        load("scenarios/bicycle.toml").unwrap().planner.edge_solver,
        SteeringSolver::Sqp,
        "the planner's edges are the SQP's unless named"
    );
    let edges = text.replacen(
        "[planner]\n",
        "[planner]\nedge_solver = \"interior_point\"\n",
        1,
    );
    assert_ne!(edges, text);
    let s = Scenario::from_toml_str(&edges, "edges").unwrap();
    assert_eq!(s.planner.edge_solver, SteeringSolver::InteriorPoint);
    assert_eq!(s.steering_solver, SteeringSolver::Sqp);
    let unknown = text.replacen("[steering]\n", "[steering]\nsolver = \"newton\"\n", 1);
    let err = Scenario::from_toml_str(&unknown, "unknown").unwrap_err();
    assert!(err.to_string().contains("newton"), "{err}");
}
