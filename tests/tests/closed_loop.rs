//! The closed loop in one process and as processes: the in-process runner (what `nrb montecarlo`
//! runs) reaches the goal on the fixture world with the same inputs for the same seed, and gives
//! bit for bit the estimate and input streams that `nrb run` records, on the paper's unicycle
//! scenario and on the bicycle; a Monte Carlo trial along the recorded reference is that same
//! mission.

use nrb_bus::msg::{ControlInput, StateEstimate};
use nrb_bus::{Message, topic};
use nrb_nodes::inprocess::{self, Config};
use nrb_nodes::mission::{self, Estimator, Reference};
use nrb_nodes::playback;
use nrb_sim::Outcome;
use nrb_tests::repo_root;

fn load(rel: &str) -> nrb_core::Scenario {
    nrb_nodes::load_scenario(&repo_root().join(rel)).unwrap()
}

/// Estimate means and covariances, and inputs with their statuses and iteration counts, as bits.
#[derive(Debug, Default, PartialEq)]
struct Streams {
    estimates: Vec<(u64, Vec<u64>)>,
    inputs: Vec<(u64, [u64; 2], u32, u32)>,
}

impl Streams {
    fn estimate(&mut self, e: &StateEstimate) {
        let n = e.len as usize;
        let bits = e.mean[..n]
            .iter()
            .chain(&e.covariance[..n * n])
            .map(|v| v.to_bits())
            .collect();
        self.estimates.push((e.t, bits));
    }

    fn input(&mut self, u: &ControlInput) {
        self.inputs.push((
            u.t,
            [u.u[0].to_bits(), u.u[1].to_bits()],
            u.status,
            u.iterations,
        ));
    }
}

fn in_process(rel: &str, config: impl Fn(Config) -> Config) -> (Streams, inprocess::End) {
    let s = load(rel);
    let mut out = Streams::default();
    let end = inprocess::run(&s, &config(Config::of(&s)), None, &mut |m| match m {
        Message::Estimate(e) => out.estimate(e),
        Message::Input(u) => out.input(u),
        _ => {}
    })
    .unwrap();
    (out, end)
}

#[test]
fn in_process_the_fixture_mission_reaches_the_goal_with_the_same_inputs_for_the_same_seed() {
    let config = |c: Config| Config { seed: 7, ..c };
    let (a, end) = in_process("tests/fixtures/plan_small.toml", config);
    eprintln!("{end:?}");
    assert_eq!(end.outcome, Outcome::GoalReached);
    assert!(a.inputs.len() > 50);
    assert_eq!(a.inputs.len(), a.estimates.len(), "one input per estimate");
    let (b, _) = in_process("tests/fixtures/plan_small.toml", config);
    assert_eq!(a, b, "same seed, different streams");
    let (c, _) = in_process("tests/fixtures/plan_small.toml", |c| Config {
        seed: 8,
        ..c
    });
    assert_ne!(a.estimates, c.estimates, "the seed must reach the noise");
}

/// `nrb run SCENARIO` with `extra` arguments against the in-process runner with `config`: the
/// same streams bit for bit, and, without replanning, a Monte Carlo trial along the recorded
/// reference is the same mission (its steps, outcome and input cost).
fn run_equals_in_process(
    rel: &str,
    extra: &[&str],
    config: impl Fn(Config) -> Config,
) -> inprocess::End {
    let tag = rel.replace(['/', '.'], "-");
    let dir = std::env::temp_dir().join(format!("nrb-runners-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut args = vec!["run", rel, "--quiet", "--out", dir.to_str().unwrap()];
    args.extend_from_slice(extra);
    let status = nrb_tests::nrb(&args).status;
    // The mission may fail (exit 1); the processes must not.
    assert!(
        matches!(status.code(), Some(0 | 1)),
        "nrb run {rel}: {status}"
    );
    let bytes = std::fs::read(dir.join("run.mcap")).unwrap();
    let rec = playback::read(&bytes).unwrap();
    let mut recorded = Streams::default();
    for e in rec.decoded(topic::ESTIMATE).unwrap() {
        if e.t != nrb_nodes::END {
            recorded.estimate(&e);
        }
    }
    for u in rec.decoded(topic::INPUT).unwrap() {
        recorded.input(&u);
    }
    let (ours, end) = in_process(rel, &config);
    eprintln!(
        "{rel}: {} estimates, {} inputs, {end:?}",
        ours.estimates.len(),
        ours.inputs.len()
    );
    assert_eq!(recorded.estimates.len(), ours.estimates.len(), "{rel}");
    for (k, (a, b)) in recorded.estimates.iter().zip(&ours.estimates).enumerate() {
        assert_eq!(
            a, b,
            "{rel}: estimate {k} differs between nrb run and in-process"
        );
    }
    assert_eq!(recorded.inputs, ours.inputs, "{rel}: input streams differ");
    let last = rec.decoded(topic::EVENT).unwrap().pop().unwrap();
    assert_eq!(last.t, end.steps);
    assert_eq!(last.kind(), Some(nrb_nodes::task::event_kind(end.outcome)));

    // The Monte Carlo's trial along the reference the run tracked (it never replans): the same
    // mission.
    let s = load(rel);
    if config(Config::of(&s)).replan_deviation.is_some() {
        let plans = rec.decoded(topic::TRAJECTORY).unwrap().len();
        assert!(plans > 1, "{rel}: the run never replanned ({plans} plan)");
        let _ = std::fs::remove_dir_all(&dir);
        return end;
    }
    let trajectory = rec.decoded(topic::TRAJECTORY).unwrap().remove(0);
    let reference = Reference::from_trajectory(trajectory, s.model.robot_dim());
    let seed = config(Config::of(&s)).seed;
    let trial = mission::run(&s, &reference, seed, Estimator::Ukf, false).unwrap();
    assert_eq!(trial.steps as u64, end.steps);
    assert_eq!(trial.outcome, end.outcome);
    let r = &s.tracking.r;
    let cost: f64 = rec
        .decoded(topic::INPUT)
        .unwrap()
        .iter()
        .map(|u| {
            (0..2)
                .map(|i| (0..2).map(|j| u.u[i] * r[(i, j)] * u.u[j]).sum::<f64>())
                .sum::<f64>()
        })
        .sum();
    assert_eq!(trial.input_cost.to_bits(), cost.to_bits());
    let _ = std::fs::remove_dir_all(&dir);
    end
}

/// The paper's unicycle scenario (Laplace noise at 1e-7), with a 300-iteration plan to keep the
/// suite quick; the robot also reaches the goal region through the fly trap.
#[test]
fn nrb_run_and_the_in_process_runner_agree_on_the_papers_unicycle() {
    let end = run_equals_in_process(
        "scenarios/unicycle.toml",
        &["--iterations", "300", "--seed", "3"],
        |c| Config {
            iterations: Some(300),
            seed: 3,
            ..c
        },
    );
    assert_eq!(end.outcome, Outcome::GoalReached);
}

#[test]
fn nrb_run_and_the_in_process_runner_agree_on_the_bicycle() {
    run_equals_in_process("scenarios/bicycle.toml", &[], |c| c);
}

/// With replanning on request: the planner task answers in both runners alike.
#[test]
fn nrb_run_and_the_in_process_runner_agree_when_replanning() {
    let end = run_equals_in_process(
        "tests/fixtures/plan_small.toml",
        &["--replan-deviation", "0.002"],
        |c| Config {
            replan_deviation: Some(0.002),
            ..c
        },
    );
    assert_eq!(end.outcome, Outcome::GoalReached);
}
