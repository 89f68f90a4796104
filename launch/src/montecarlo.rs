//! `nrb montecarlo`: closed-loop tracking of one planned reference under sampled noise, many
//! trials in parallel (the same libraries and step order as the processes, in this process).
//! Each trial's plant seed is a function of the base seed, the configuration and the trial
//! index only, so the results do not depend on the number of threads.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use nrb_core::{Distribution, Scenario};
use nrb_nodes::mission::{self, Estimator, Reference, Trial};
use nrb_sim::Outcome;
use serde::Serialize;

/// A kept trial: its true path and whether it ended in a collision.
pub type Run = (Vec<[f64; 2]>, bool);

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub noise: &'static str,
    pub cov: f64,
    pub estimator: &'static str,
    pub trials: usize,
    pub collisions: usize,
    pub goal_reached: usize,
    pub left_world: usize,
    pub timeouts: usize,
    /// Mean wall-clock time of one trial (the paper's "Avg. Run Time").
    pub mean_run_seconds: f64,
    /// Mean simulated duration of a trial.
    pub mean_sim_seconds: f64,
    /// Mean of Σ uᵀRu (applied inputs) over Σ uᵀRu of the planned inputs, tracking R.
    pub mean_cost_ratio: f64,
    pub min_clearance: f64,
    /// Tracking NMPC: mean SQP iterations per step, and the share of steps whose solve did not
    /// converge (or that stopped safely).
    pub mean_nmpc_iterations: f64,
    pub unconverged_share: f64,
    pub seed: u64,
    pub wall_seconds: f64,
}

pub fn noise_name(d: Distribution) -> &'static str {
    match d {
        Distribution::Gaussian => "gaussian",
        Distribution::Laplace => "laplace",
    }
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The plant seed of trial `k` of configuration `config`.
pub fn trial_seed(base: u64, config: u64, k: u64) -> u64 {
    splitmix(splitmix(base ^ splitmix(config)) ^ k)
}

#[derive(Debug, Clone)]
pub struct Config {
    pub distribution: Distribution,
    pub cov: f64,
    pub estimator: Estimator,
    pub trials: usize,
    pub seed: u64,
    pub threads: usize,
    /// Index of this configuration in a batch (enters the per-trial seeds).
    pub index: u64,
    pub keep_paths: usize,
    pub progress: bool,
}

/// Runs the trials of one configuration. Returns the row and the kept paths (with whether the
/// trial collided).
pub fn run(s: &Scenario, reference: &Reference, c: &Config) -> anyhow::Result<(Row, Vec<Run>)> {
    let noisy = mission::with_noise(s, c.distribution, c.cov)?;
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<(Trial, f64)>>> = Mutex::new(vec![None; c.trials]);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let last_print = Mutex::new(Instant::now());
    let label = format!("{} {:e}", noise_name(c.distribution), c.cov);
    crossbeam::thread::scope(|scope| {
        for _ in 0..c.threads.max(1) {
            scope.spawn(|_| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= c.trials || failure.lock().map(|f| f.is_some()).unwrap_or(true) {
                        return;
                    }
                    let seed = trial_seed(c.seed, c.index, k as u64);
                    let t0 = Instant::now();
                    match mission::run(&noisy, reference, seed, c.estimator, k < c.keep_paths) {
                        Ok(trial) => {
                            let secs = t0.elapsed().as_secs_f64();
                            if let Ok(mut r) = results.lock() {
                                r[k] = Some((trial, secs));
                            }
                        }
                        Err(e) => {
                            if let Ok(mut f) = failure.lock() {
                                f.get_or_insert(e.context(format!("trial {k}")));
                            }
                            return;
                        }
                    }
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    if c.progress
                        && let Ok(mut last) = last_print.lock()
                        && (last.elapsed() >= Duration::from_millis(200) || n == c.trials)
                    {
                        *last = Instant::now();
                        let width = 30;
                        let filled = n * width / c.trials.max(1);
                        eprint!(
                            "\r\x1b[2K{label:<18} [{}{}] {n}/{} trials, {:.1} s",
                            "#".repeat(filled),
                            " ".repeat(width - filled),
                            c.trials,
                            started.elapsed().as_secs_f64()
                        );
                    }
                }
            });
        }
    })
    .map_err(|_| anyhow::anyhow!("a Monte Carlo worker panicked"))?;
    if c.progress {
        eprintln!();
    }
    if let Some(e) = failure.into_inner().ok().flatten() {
        return Err(e);
    }
    let results = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("poisoned"))?;
    let ref_cost = reference.input_cost(s);
    let mut row = Row {
        noise: noise_name(c.distribution),
        cov: c.cov,
        estimator: match c.estimator {
            Estimator::Ukf => "ukf",
            Estimator::None => "none",
        },
        trials: c.trials,
        collisions: 0,
        goal_reached: 0,
        left_world: 0,
        timeouts: 0,
        mean_run_seconds: 0.0,
        mean_sim_seconds: 0.0,
        mean_cost_ratio: 0.0,
        min_clearance: f64::INFINITY,
        mean_nmpc_iterations: 0.0,
        unconverged_share: 0.0,
        seed: c.seed,
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    let mut paths = Vec::new();
    let (mut steps, mut iterations, mut unconverged) = (0usize, 0usize, 0usize);
    // Sums in trial order, so the figures do not depend on which worker ran what.
    for (k, r) in results.into_iter().enumerate() {
        let (trial, secs) = r.with_context(|| format!("trial {k} did not run"))?;
        match trial.outcome {
            Outcome::Collision { .. } => row.collisions += 1,
            Outcome::GoalReached => row.goal_reached += 1,
            Outcome::LeftWorld => row.left_world += 1,
            _ => row.timeouts += 1,
        }
        row.mean_run_seconds += secs;
        row.mean_sim_seconds += trial.steps as f64 * s.model.dt_s;
        row.mean_cost_ratio += trial.input_cost / ref_cost;
        row.min_clearance = row.min_clearance.min(trial.min_clearance);
        steps += trial.steps;
        iterations += trial.nmpc_iterations;
        unconverged += trial.nmpc_unconverged;
        if !trial.path.is_empty() {
            let collided = matches!(trial.outcome, Outcome::Collision { .. });
            paths.push((trial.path, collided));
        }
    }
    let n = c.trials.max(1) as f64;
    row.mean_run_seconds /= n;
    row.mean_sim_seconds /= n;
    row.mean_cost_ratio /= n;
    row.mean_nmpc_iterations = iterations as f64 / steps.max(1) as f64;
    row.unconverged_share = unconverged as f64 / steps.max(1) as f64;
    Ok((row, paths))
}

pub fn print_table(rows: &[Row]) {
    println!(
        "{:<9} {:>7} {:>4} {:>7} {:>10} {:>5} {:>5} {:>8} {:>12} {:>12} {:>10} {:>13}",
        "noise",
        "cov",
        "est",
        "trials",
        "collisions",
        "goal",
        "left",
        "timeout",
        "mean run s",
        "mean sim s",
        "cost ratio",
        "min clear. m"
    );
    for r in rows {
        println!(
            "{:<9} {:>7.0e} {:>4} {:>7} {:>10} {:>5} {:>5} {:>8} {:>12.4} {:>12.2} {:>10.3} {:>13.4}",
            r.noise,
            r.cov,
            r.estimator,
            r.trials,
            r.collisions,
            r.goal_reached,
            r.left_world,
            r.timeouts,
            r.mean_run_seconds,
            r.mean_sim_seconds,
            r.mean_cost_ratio,
            r.min_clearance
        );
    }
}

/// The paper's table layout (collisions and mean run time per noise level), in markdown.
pub fn paper_markdown(rows: &[Row]) -> String {
    let mut out = String::from(
        "| Σw = Σv (× I) | Laplace: collisions | Laplace: goal | Laplace: mean run (s) | Gaussian: collisions | Gaussian: goal | Gaussian: mean run (s) |\n|---|---|---|---|---|---|---|\n",
    );
    let mut levels: Vec<f64> = Vec::new();
    for r in rows {
        if !levels.contains(&r.cov) {
            levels.push(r.cov);
        }
    }
    for cov in levels {
        let cell = |noise: &str| {
            rows.iter()
                .find(|r| r.cov == cov && r.noise == noise)
                .map_or("| – | – | – ".to_string(), |r| {
                    format!(
                        "| {} | {} | {:.4} ",
                        r.collisions, r.goal_reached, r.mean_run_seconds
                    )
                })
        };
        out.push_str(&format!(
            "| {cov:.0e} {}{}|\n",
            cell("laplace"),
            cell("gaussian")
        ));
    }
    out
}

pub fn csv(rows: &[Row]) -> String {
    let mut out = String::from(
        "noise,cov,estimator,trials,collisions,goal_reached,left_world,timeouts,mean_run_seconds,mean_sim_seconds,mean_cost_ratio,min_clearance,mean_nmpc_iterations,unconverged_share,seed,wall_seconds\n",
    );
    for r in rows {
        out.push_str(&format!(
            "{},{:e},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.noise,
            r.cov,
            r.estimator,
            r.trials,
            r.collisions,
            r.goal_reached,
            r.left_world,
            r.timeouts,
            r.mean_run_seconds,
            r.mean_sim_seconds,
            r.mean_cost_ratio,
            r.min_clearance,
            r.mean_nmpc_iterations,
            r.unconverged_share,
            r.seed,
            r.wall_seconds
        ));
    }
    out
}

/// Where `--paper` writes its files.
pub fn paper_files(dir: &Path) -> (PathBuf, PathBuf) {
    (dir.join("table.md"), dir.join("table.csv"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every column of the CSV is a field of the row, with the row's value: a field added to
    /// one but not the other shifts every later column.
    #[test]
    fn csv_columns_are_the_row_fields_with_their_values() {
        let row = Row {
            noise: "laplace",
            cov: 1e-3,
            estimator: "ukf",
            trials: 10,
            collisions: 1,
            goal_reached: 8,
            left_world: 1,
            timeouts: 0,
            mean_run_seconds: 0.25,
            mean_sim_seconds: 70.5,
            mean_cost_ratio: 2.5,
            min_clearance: -0.125,
            mean_nmpc_iterations: 3.75,
            unconverged_share: 0.0625,
            seed: 7,
            wall_seconds: 1.5,
        };
        let text = csv(std::slice::from_ref(&row));
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let values: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(header.len(), values.len(), "{text}");
        let json = serde_json::to_value(&row).unwrap();
        let fields = json.as_object().unwrap();
        assert_eq!(header.len(), fields.len(), "{text}");
        for (name, value) in header.iter().zip(&values) {
            let want = &fields[*name];
            match want {
                serde_json::Value::String(s) => assert_eq!(value, s, "{name}"),
                _ => assert_eq!(
                    value.parse::<f64>().unwrap(),
                    want.as_f64().unwrap(),
                    "{name}"
                ),
            }
        }
    }
}
