//! `nrb montecarlo`: closed-loop tracking of one planned reference under sampled noise, many
//! trials in parallel (the same libraries and step order as the processes, in this process).
//! Each trial's plant seed is a function of the base seed, the configuration and the trial
//! index only, so the results do not depend on the number of threads.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use clap::ValueEnum;
use nrb_core::{Distribution, Family, Scenario};
use nrb_nodes::mission::{self, Estimator, Reference, Trial};
use nrb_sim::Outcome;
use serde::{Deserialize, Serialize};

use crate::{Failure, load_scenario, plan, plot, unsupported};

/// A kept trial: its true path and whether it ended in a collision.
pub type Run = (Vec<[f64; 2]>, bool);

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The noise family (`student_t(nu=3)` with its parameter).
    pub noise: String,
    /// `Σw = Σv = cov · I` on the robot; `null` when the scenario's own noise was used.
    pub cov: Option<f64>,
    pub estimator: String,
    pub trials: usize,
    pub collisions: usize,
    pub goal_reached: usize,
    pub left_world: usize,
    pub timeouts: usize,
    /// Trials that collided or left the world after step 0 (what a plan's risk bounds; the
    /// start is drawn from the start distribution and not checked by the planner).
    pub violations: usize,
    /// Trials whose true start was already in collision or outside the world.
    pub violations_at_start: usize,
    /// `violations / trials`, with its 95% Wilson score interval.
    pub violation_rate: f64,
    pub violation_ci95: [f64; 2],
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

/// The 95% Wilson score interval of `k` successes in `n` trials (it stays inside [0, 1] and is
/// not degenerate at k = 0, where a violation rate usually is).
pub fn wilson_interval(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    // At k = 0 (k = n) the end is exactly 0 (1); rounding would leave a few ulps.
    let lo = if k == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if k as f64 == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    [lo, hi]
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
    pub distribution: Family,
    /// `None`: the scenario's own noise covariances.
    pub cov: Option<f64>,
    pub estimator: Estimator,
    pub trials: usize,
    pub seed: u64,
    pub threads: usize,
    /// Index of this configuration in a batch (enters the per-trial seeds).
    pub index: u64,
    pub keep_paths: usize,
    pub progress: bool,
}

/// One trial's result: what the row sums, in trial order. A shard's part file holds these, so
/// that `merge` sums exactly what the unsharded run sums, in the same order.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrialRecord {
    /// The trial's index in its configuration (its seed depends on it alone).
    pub k: usize,
    pub outcome: Outcome,
    pub steps: usize,
    /// Wall-clock time of the trial.
    pub seconds: f64,
    pub input_cost: f64,
    /// `None` when no obstacle was ever near (infinite clearance; JSON has no infinity).
    pub min_clearance: Option<f64>,
    pub nmpc_iterations: usize,
    pub nmpc_unconverged: usize,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub path: Vec<[f64; 2]>,
}

impl TrialRecord {
    fn new(k: usize, trial: Trial, seconds: f64) -> Self {
        Self {
            k,
            outcome: trial.outcome,
            steps: trial.steps,
            seconds,
            input_cost: trial.input_cost,
            min_clearance: trial
                .min_clearance
                .is_finite()
                .then_some(trial.min_clearance),
            nmpc_iterations: trial.nmpc_iterations,
            nmpc_unconverged: trial.nmpc_unconverged,
            path: trial.path,
        }
    }
}

/// The trials `indices` of one configuration, in the order of `indices`.
pub fn run_trials(
    s: &Scenario,
    reference: &Reference,
    c: &Config,
    indices: &[usize],
) -> anyhow::Result<Vec<TrialRecord>> {
    let noisy = match c.cov {
        Some(level) => mission::with_noise(s, c.distribution, level)?,
        None => {
            let mut own = s.clone();
            own.noise.distribution = c.distribution;
            own
        }
    };
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<TrialRecord>>> = Mutex::new(vec![None; indices.len()]);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let progress = Mutex::new(crate::progress::Progress::new());
    let label = match c.cov {
        Some(level) => format!("{} {level:e}", c.distribution.label()),
        None => format!("{} (scenario)", c.distribution.label()),
    };
    let total = indices.len();
    crossbeam::thread::scope(|scope| {
        for _ in 0..c.threads.max(1) {
            scope.spawn(|_| {
                loop {
                    let slot = next.fetch_add(1, Ordering::Relaxed);
                    if slot >= total || failure.lock().map(|f| f.is_some()).unwrap_or(true) {
                        return;
                    }
                    let k = indices[slot];
                    let seed = trial_seed(c.seed, c.index, k as u64);
                    let t0 = Instant::now();
                    match mission::run(&noisy, reference, seed, c.estimator, k < c.keep_paths) {
                        Ok(trial) => {
                            let secs = t0.elapsed().as_secs_f64();
                            if let Ok(mut r) = results.lock() {
                                r[slot] = Some(TrialRecord::new(k, trial, secs));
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
                        && let Ok(mut p) = progress.lock()
                    {
                        p.update(n == total, || {
                            let width = 30;
                            let filled = n * width / total.max(1);
                            format!(
                                "{label:<18} [{}{}] {n}/{total} trials, {:.1} s",
                                "#".repeat(filled),
                                " ".repeat(width - filled),
                                started.elapsed().as_secs_f64()
                            )
                        });
                    }
                }
            });
        }
    })
    .map_err(|_| anyhow::anyhow!("a Monte Carlo worker panicked"))?;
    if c.progress
        && let Ok(mut p) = progress.lock()
    {
        p.finish();
    }
    if let Some(e) = failure.into_inner().ok().flatten() {
        return Err(e);
    }
    let results = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("poisoned"))?;
    results
        .into_iter()
        .zip(indices)
        .map(|(r, k)| r.with_context(|| format!("trial {k} did not run")))
        .collect()
}

/// What a row says besides its trials' sums.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RowMeta {
    pub noise: String,
    pub cov: Option<f64>,
    pub estimator: String,
    pub seed: u64,
    /// The scenario's step, for the simulated duration.
    pub dt_s: f64,
    /// `Σ uᵀRu` of the planned inputs (the cost ratio's denominator).
    pub reference_cost: f64,
}

impl RowMeta {
    fn of(s: &Scenario, reference: &Reference, c: &Config) -> Self {
        Self {
            noise: c.distribution.label(),
            cov: c.cov,
            estimator: match c.estimator {
                Estimator::Ukf => "ukf",
                Estimator::None => "none",
            }
            .to_string(),
            seed: c.seed,
            dt_s: s.model.dt_s,
            reference_cost: reference.input_cost(s),
        }
    }
}

/// Sums every trial of a configuration, `records[k]` being trial `k`, in trial order (so the
/// figures do not depend on which worker, or which shard, ran what). Returns the row and the
/// kept paths.
pub fn sum_row(
    meta: &RowMeta,
    records: Vec<TrialRecord>,
    wall_seconds: f64,
) -> anyhow::Result<(Row, Vec<Run>)> {
    let trials = records.len();
    let mut row = Row {
        noise: meta.noise.clone(),
        cov: meta.cov,
        estimator: meta.estimator.clone(),
        trials,
        collisions: 0,
        goal_reached: 0,
        left_world: 0,
        timeouts: 0,
        violations: 0,
        violations_at_start: 0,
        violation_rate: 0.0,
        violation_ci95: [0.0, 1.0],
        mean_run_seconds: 0.0,
        mean_sim_seconds: 0.0,
        mean_cost_ratio: 0.0,
        min_clearance: f64::INFINITY,
        mean_nmpc_iterations: 0.0,
        unconverged_share: 0.0,
        seed: meta.seed,
        wall_seconds,
    };
    let mut paths = Vec::new();
    let (mut steps, mut iterations, mut unconverged) = (0usize, 0usize, 0usize);
    for (k, trial) in records.into_iter().enumerate() {
        anyhow::ensure!(
            trial.k == k,
            "trial {k} is missing (found trial {})",
            trial.k
        );
        match trial.outcome {
            Outcome::Collision { .. } => row.collisions += 1,
            Outcome::GoalReached => row.goal_reached += 1,
            Outcome::LeftWorld => row.left_world += 1,
            _ => row.timeouts += 1,
        }
        let violated = matches!(
            trial.outcome,
            Outcome::Collision { .. } | Outcome::LeftWorld
        );
        if violated {
            if trial.steps == 0 {
                row.violations_at_start += 1;
            } else {
                row.violations += 1;
            }
        }
        row.mean_run_seconds += trial.seconds;
        row.mean_sim_seconds += trial.steps as f64 * meta.dt_s;
        row.mean_cost_ratio += trial.input_cost / meta.reference_cost;
        row.min_clearance = row
            .min_clearance
            .min(trial.min_clearance.unwrap_or(f64::INFINITY));
        steps += trial.steps;
        iterations += trial.nmpc_iterations;
        unconverged += trial.nmpc_unconverged;
        if !trial.path.is_empty() {
            paths.push((trial.path, violated));
        }
    }
    let n = trials.max(1) as f64;
    row.violation_rate = row.violations as f64 / n;
    row.violation_ci95 = wilson_interval(row.violations, trials);
    row.mean_run_seconds /= n;
    row.mean_sim_seconds /= n;
    row.mean_cost_ratio /= n;
    row.mean_nmpc_iterations = iterations as f64 / steps.max(1) as f64;
    row.unconverged_share = unconverged as f64 / steps.max(1) as f64;
    Ok((row, paths))
}

/// Runs the trials of one configuration. Returns the row and the kept paths (with whether the
/// trial collided).
pub fn run(s: &Scenario, reference: &Reference, c: &Config) -> anyhow::Result<(Row, Vec<Run>)> {
    let started = Instant::now();
    let all: Vec<usize> = (0..c.trials).collect();
    let records = run_trials(s, reference, c, &all)?;
    sum_row(
        &RowMeta::of(s, reference, c),
        records,
        started.elapsed().as_secs_f64(),
    )
}

pub fn print_table(rows: &[Row]) {
    println!(
        "{:<20} {:>7} {:>4} {:>7} {:>10} {:>5} {:>5} {:>8} {:>10} {:>17} {:>12} {:>12} {:>10} {:>13}",
        "noise",
        "cov",
        "est",
        "trials",
        "collisions",
        "goal",
        "left",
        "timeout",
        "violations",
        "95% CI",
        "mean run s",
        "mean sim s",
        "cost ratio",
        "min clear. m"
    );
    for r in rows {
        println!(
            "{:<20} {:>7} {:>4} {:>7} {:>10} {:>5} {:>5} {:>8} {:>10} {:>17} {:>12.4} {:>12.2} {:>10.3} {:>13.4}",
            r.noise,
            r.cov.map_or("scen.".to_string(), |c| format!("{c:.0e}")),
            r.estimator,
            r.trials,
            r.collisions,
            r.goal_reached,
            r.left_world,
            r.timeouts,
            r.violations,
            format!("[{:.4}, {:.4}]", r.violation_ci95[0], r.violation_ci95[1]),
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
    let mut levels: Vec<Option<f64>> = Vec::new();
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
        let level = cov.map_or("scenario".to_string(), |c| format!("{c:.0e}"));
        out.push_str(&format!(
            "| {level} {}{}|\n",
            cell("laplace"),
            cell("gaussian")
        ));
    }
    out
}

pub fn csv(rows: &[Row]) -> String {
    let mut out = String::from(
        "noise,cov,estimator,trials,collisions,goal_reached,left_world,timeouts,violations,violations_at_start,violation_rate,violation_ci95_low,violation_ci95_high,mean_run_seconds,mean_sim_seconds,mean_cost_ratio,min_clearance,mean_nmpc_iterations,unconverged_share,seed,wall_seconds\n",
    );
    for r in rows {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.noise,
            r.cov.map_or(String::new(), |c| format!("{c:e}")),
            r.estimator,
            r.trials,
            r.collisions,
            r.goal_reached,
            r.left_world,
            r.timeouts,
            r.violations,
            r.violations_at_start,
            r.violation_rate,
            r.violation_ci95[0],
            r.violation_ci95[1],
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

/// `--noise`: one value per noise family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NoiseArg {
    Gaussian,
    Laplace,
    Uniform,
    StudentT,
    TwoPoint,
    ThreePoint,
}

impl From<NoiseArg> for Distribution {
    fn from(a: NoiseArg) -> Self {
        match a {
            NoiseArg::Gaussian => Distribution::Gaussian,
            NoiseArg::Laplace => Distribution::Laplace,
            NoiseArg::Uniform => Distribution::Uniform,
            NoiseArg::StudentT => Distribution::StudentT,
            NoiseArg::TwoPoint => Distribution::TwoPoint,
            NoiseArg::ThreePoint => Distribution::ThreePoint,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EstimatorArg {
    Ukf,
    None,
}

/// Most trials per configuration: each trial's result (about 100 bytes, its path when drawn)
/// is held until the row is summed in trial order.
pub const MAX_TRIALS: usize = 1_000_000;

/// `nrb montecarlo`: a study, or `nrb montecarlo merge` of a sharded one's parts.
#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Cli {
    #[command(subcommand)]
    pub merge: Option<Sub>,
    #[command(flatten)]
    pub study: Args,
}

#[derive(Debug, Clone, clap::Subcommand)]
pub enum Sub {
    /// Sums the parts of a sharded study (`--shard K/N --out part-K.json`, every K of one N)
    /// into the table of the unsharded study.
    Merge(MergeArgs),
}

#[derive(Debug, Clone, clap::Args)]
pub struct MergeArgs {
    /// The part files, one per shard, in any order.
    #[arg(required = true)]
    pub parts: Vec<PathBuf>,
    /// Print one JSON object (a list of rows for a --paper study) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// For the parts of a --paper study: the directory of table.md and table.csv.
    #[arg(long, default_value = "montecarlo")]
    pub out: PathBuf,
}

/// `nrb montecarlo`'s flags.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The scenario file (TOML).
    #[arg(required = true)]
    pub scenario: Option<PathBuf>,
    /// Trials per configuration (at most 1 000 000).
    #[arg(long, default_value_t = 1000)]
    pub trials: usize,
    /// Noise family of w, v and the start's draw (default: the scenario's
    /// `noise.distribution`).
    #[arg(long, value_enum)]
    pub noise: Option<NoiseArg>,
    /// Degrees of freedom ν > 2 of `--noise student-t`.
    #[arg(long)]
    pub nu: Option<f64>,
    /// Outer mass p ∈ (0, 1] of `--noise three-point` (each entry is ±1/√p with probability
    /// p/2 each).
    #[arg(long)]
    pub outer_mass: Option<f64>,
    /// Σw = Σv = COV · I (on the robot's states; tracked obstacles keep the scenario's).
    /// Default: the scenario's own noise covariances.
    #[arg(long)]
    pub cov: Option<f64>,
    /// A plan from `nrb plan --out` (default: plan now with the scenario's settings).
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Base seed of the trials (default: the scenario's `sim.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// What the controller sees: the UKF's estimate, or the raw measurement.
    #[arg(long, value_enum, default_value_t = EstimatorArg::Ukf)]
    pub estimator: EstimatorArg,
    /// Worker threads (the results do not depend on it).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print one JSON object (a list of rows with --paper) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// The paper's table: Laplace and Gaussian × 1e-7, 1e-3, 1e-2; writes table.md,
    /// table.csv and path plots into --out.
    #[arg(long)]
    pub paper: bool,
    /// Directory for --paper's files (default `montecarlo`); with --shard, the part file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run only shard K of N (1 ≤ K ≤ N): the trials k with k mod N = K − 1, of every
    /// configuration, written with --out as a part file for `nrb montecarlo merge`.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Draw the reference and the trials' true paths (the first 200; red where the trial
    /// collided or left the world) into this image (.png or .svg). Not with --paper, which draws
    /// one per cell into --out.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// `nrb montecarlo`: plans the reference (or reads it), runs every configuration's trials, and
/// prints or writes the table.
pub fn command(a: &Args) -> Result<(), Failure> {
    let Args {
        scenario,
        trials,
        noise,
        nu,
        outer_mass,
        cov,
        plan,
        seed,
        estimator,
        threads,
        json,
        paper,
        out,
        plot: plot_file,
        shard,
    } = a.clone();
    let bad = |m: String| Failure::BadInput(anyhow::anyhow!(m));
    let scenario = scenario.ok_or_else(|| bad("a scenario file is required".into()))?;
    let shard = match &shard {
        Some(text) => Some(parse_shard(text).map_err(|e| bad(format!("--shard {text}: {e}")))?),
        None => None,
    };
    let out = match (&shard, out) {
        (Some(_), None) => return Err(bad("--shard needs --out PART.json".into())),
        (_, out) => out.unwrap_or_else(|| PathBuf::from("montecarlo")),
    };
    if shard.is_some() && plot_file.is_some() {
        return Err(bad(
            "--plot goes without --shard (a part holds no paths)".into()
        ));
    }
    let scenario_text = std::fs::read(&scenario)
        .with_context(|| format!("cannot read scenario file {}", scenario.display()))
        .map_err(Failure::BadInput)?;
    let s = load_scenario(&scenario)?;
    if !plan::supported(&s) {
        return Err(unsupported(&scenario, &s));
    }
    if trials == 0 {
        return Err(bad("--trials must be at least 1".into()));
    }
    if trials > MAX_TRIALS {
        return Err(bad(format!(
            "--trials {trials}: at most {MAX_TRIALS} per run (every trial's result is kept until the table is summed; spread a larger study over several runs)"
        )));
    }
    if let Some(cov) = cov
        && !(cov.is_finite() && cov > 0.0)
    {
        return Err(bad(format!("--cov must be a positive number, got {cov}")));
    }
    let family = match noise {
        Some(n) => Family::new(n.into(), nu, outer_mass)
            .map_err(|why| bad(format!("--noise {}: {why}", Distribution::from(n).name())))?,
        None if nu.is_some() || outer_mass.is_some() => {
            return Err(bad("--nu and --outer-mass go with --noise".into()));
        }
        None => s.noise.distribution,
    };
    if threads == Some(0) {
        return Err(bad("--threads must be at least 1".into()));
    }
    if paper && plot_file.is_some() {
        return Err(bad(
            "--plot goes without --paper (which draws one image per cell into --out)".into(),
        ));
    }
    if let Some(p) = &plot_file {
        plot::image_kind(p, "--plot").map_err(Failure::BadInput)?;
    }
    let estimator = match estimator {
        EstimatorArg::Ukf => nrb_nodes::mission::Estimator::Ukf,
        EstimatorArg::None => {
            if !matches!(s.sensor, nrb_core::SensorModel::FullState) {
                return Err(bad(
                    "--estimator none needs a full-state sensor; this scenario measures range and bearing".into(),
                ));
            }
            nrb_nodes::mission::Estimator::None
        }
    };
    let n = s.model.robot_dim();
    let reference = match &plan {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))
                .map_err(Failure::BadInput)?;
            let v: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("{} is not JSON", path.display()))
                .map_err(Failure::BadInput)?;
            nrb_nodes::mission::Reference::from_plan_json(&v, n)
                .with_context(|| format!("{}", path.display()))
                .map_err(Failure::BadInput)?
        }
        None => {
            let options = nrb_planner::PlanOptions {
                iterations: s.planner.iterations,
                seed: s.planner.seed,
                check: s.planner.check,
                threads: 2,
                goal_nodes: s.planner.goal_nodes,
            };
            let mut progress = crate::progress::Progress::new();
            let report = plan::plan(&s, options, s.planner.time_budget_s, &mut |it, nodes, _| {
                if !json {
                    progress.update(false, || {
                        format!("planning the reference: iteration {it}, {nodes} nodes")
                    });
                }
            })
            .map_err(Failure::Internal)?;
            if !json {
                progress.message(&format!(
                    "planned the reference in {:.1} s ({} nodes)",
                    report.plan_seconds, report.nodes
                ));
            }
            nrb_nodes::mission::Reference::from_report(&report, n).map_err(|e| {
                eprintln!("error: {e:#}");
                Failure::Mission
            })?
        }
    };
    let threads = threads.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get)
    });
    let seed = seed.unwrap_or(s.sim.seed);
    let configs: Vec<(Family, Option<f64>)> = if paper {
        let mut v = Vec::new();
        for d in [Family::LAPLACE, Family::GAUSSIAN] {
            for c in [1e-7, 1e-3, 1e-2] {
                v.push((d, Some(c)));
            }
        }
        v
    } else {
        vec![(family, cov)]
    };
    if paper && shard.is_none() {
        std::fs::create_dir_all(&out)
            .with_context(|| format!("cannot create {}", out.display()))
            .map_err(Failure::Internal)?;
    }
    let started = std::time::Instant::now();
    let mut rows = Vec::new();
    let mut part_configs = Vec::new();
    for (index, (distribution, level)) in configs.into_iter().enumerate() {
        let c = Config {
            distribution,
            cov: level,
            estimator,
            trials,
            seed,
            threads,
            index: index as u64,
            keep_paths: if paper || plot_file.is_some() {
                trials.min(200)
            } else {
                0
            },
            progress: !json,
        };
        if let Some((k, n)) = shard {
            let mine: Vec<usize> = (0..trials).filter(|t| t % n == k - 1).collect();
            let t0 = std::time::Instant::now();
            let records = run_trials(&s, &reference, &c, &mine).map_err(Failure::Internal)?;
            part_configs.push(PartConfig {
                meta: RowMeta::of(&s, &reference, &c),
                wall_seconds: t0.elapsed().as_secs_f64(),
                records,
            });
            continue;
        }
        let (row, paths) = run(&s, &reference, &c).map_err(Failure::Internal)?;
        if paper {
            let png = out.join(format!(
                "paths-{}-{:.0e}.png",
                distribution.distribution().name(),
                level.unwrap_or(0.0)
            ));
            plot::plot_runs(&s, &reference.states, &paths, &png).map_err(Failure::Internal)?;
        }
        if let Some(file) = &plot_file {
            plot::plot_runs(&s, &reference.states, &paths, file).map_err(Failure::Internal)?;
        }
        rows.push(row);
    }
    let total = started.elapsed().as_secs_f64();
    if let Some((k, n)) = shard {
        let part = Part {
            format: PART_FORMAT.to_string(),
            shard: [k, n],
            scenario: s.name.clone(),
            scenario_digest: digest_hex(&scenario_text),
            reference_digest: reference_digest(&reference),
            trials,
            paper,
            total_seconds: total,
            configs: part_configs,
        };
        let text = serde_json::to_string(&part).map_err(|e| Failure::Internal(e.into()))?;
        std::fs::write(&out, text + "\n")
            .with_context(|| format!("cannot write the part file {}", out.display()))
            .map_err(Failure::Internal)?;
        if !json {
            eprintln!(
                "wrote shard {k}/{n} ({} of {trials} trials per configuration, {total:.1} s) to {}",
                part.configs.first().map_or(0, |c| c.records.len()),
                out.display()
            );
        }
        return Ok(());
    }
    let detail = format!("{threads} threads, {total:.1} s in all");
    report(&rows, paper, json, &out, trials, seed, &detail, total, true)
}

/// Prints (and with `paper`, writes) the table of `rows`.
#[allow(clippy::too_many_arguments)]
fn report(
    rows: &[Row],
    paper: bool,
    json: bool,
    out: &Path,
    trials: usize,
    seed: u64,
    detail: &str,
    total: f64,
    plots: bool,
) -> Result<(), Failure> {
    if paper {
        std::fs::create_dir_all(out)
            .with_context(|| format!("cannot create {}", out.display()))
            .map_err(Failure::Internal)?;
        let (md, csv_path) = paper_files(out);
        let text = format!(
            "{}\n{} trials per cell, estimator {}, base seed {seed}, {detail}.\n",
            paper_markdown(rows),
            trials,
            rows[0].estimator
        );
        std::fs::write(&md, &text)
            .and_then(|()| std::fs::write(&csv_path, csv(rows)))
            .with_context(|| format!("cannot write into {}", out.display()))
            .map_err(Failure::Internal)?;
        if !json {
            println!("{text}");
            eprintln!(
                "wrote {}, {}{}",
                md.display(),
                csv_path.display(),
                if plots { " and the path plots" } else { "" }
            );
        }
    }
    if json {
        let v = if paper {
            serde_json::json!({"rows": rows, "total_seconds": total})
        } else {
            serde_json::to_value(&rows[0]).map_err(|e| Failure::Internal(e.into()))?
        };
        println!("{v}");
    } else if !paper {
        print_table(rows);
    }
    Ok(())
}

/// The part file's format tag; `merge` refuses any other.
const PART_FORMAT: &str = "nrb-montecarlo-part/1";

/// One shard's share of a study: every configuration's trials of that shard, with what the
/// rows need besides them, and what must agree across shards.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Part {
    pub format: String,
    /// K and N of `--shard K/N`.
    pub shard: [usize; 2],
    pub scenario: String,
    /// FNV-1a of the scenario file's bytes, and of the reference's states and inputs: shards of
    /// one study read the same file and track the same plan.
    pub scenario_digest: String,
    pub reference_digest: String,
    /// Trials per configuration in the whole study.
    pub trials: usize,
    pub paper: bool,
    pub total_seconds: f64,
    pub configs: Vec<PartConfig>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PartConfig {
    pub meta: RowMeta,
    pub wall_seconds: f64,
    pub records: Vec<TrialRecord>,
}

/// `K/N` with 1 ≤ K ≤ N.
fn parse_shard(text: &str) -> anyhow::Result<(usize, usize)> {
    let (k, n) = text
        .split_once('/')
        .ok_or_else(|| anyhow::anyhow!("expected K/N, such as 2/5"))?;
    let k: usize = k.trim().parse().context("K is not a whole number")?;
    let n: usize = n.trim().parse().context("N is not a whole number")?;
    anyhow::ensure!(n >= 1 && (1..=n).contains(&k), "expected 1 ≤ K ≤ N");
    Ok((k, n))
}

fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn digest_hex(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a(bytes.iter().copied()))
}

fn reference_digest(r: &Reference) -> String {
    let states = r.states.iter().flatten();
    let inputs = r.inputs.iter().flatten();
    let bits = states.chain(inputs).flat_map(|v| v.to_bits().to_le_bytes());
    format!("{:016x}", fnv1a(bits))
}

/// `nrb montecarlo merge`: checks that the parts are every shard of one study, once each, and
/// sums them into its table, trial by trial in trial order as the unsharded run does.
pub fn merge(a: &MergeArgs) -> Result<(), Failure> {
    let bad = |m: String| Failure::BadInput(anyhow::anyhow!(m));
    let mut parts: Vec<(PathBuf, Part)> = Vec::new();
    for path in &a.parts {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the part file {}", path.display()))
            .map_err(Failure::BadInput)?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not JSON", path.display()))
            .map_err(Failure::BadInput)?;
        if v.get("format").and_then(|f| f.as_str()) != Some(PART_FORMAT) {
            return Err(bad(format!(
                "{} is not a part file of `nrb montecarlo --shard` (no \"format\": \"{PART_FORMAT}\")",
                path.display()
            )));
        }
        let part: Part = serde_path_to_error::deserialize(v)
            .map_err(|e| bad(format!("{}: {} at {}", path.display(), e.inner(), e.path())))?;
        parts.push((path.clone(), part));
    }
    let (first_path, first) = &parts[0];
    if first.configs.is_empty() {
        return Err(bad(format!(
            "{}: a part without configurations",
            first_path.display()
        )));
    }
    let n = first.shard[1];
    if n == 0 {
        return Err(bad(format!("{}: shard count 0", first_path.display())));
    }
    // N comes from a file: more shards than parts given means some are missing, said before
    // anything the size of N is made.
    if n > parts.len() {
        return Err(bad(format!(
            "missing shards: {} parts given, the study has {n}",
            parts.len()
        )));
    }
    let mut seen = vec![None::<&Path>; n];
    for (path, p) in &parts {
        let differs = |what: &str| {
            bad(format!(
                "{} and {} are not shards of one study: their {what} differ",
                first_path.display(),
                path.display()
            ))
        };
        if p.shard[1] != n {
            return Err(differs("shard counts (N of K/N)"));
        }
        if p.scenario_digest != first.scenario_digest {
            return Err(differs("scenario files"));
        }
        if p.reference_digest != first.reference_digest {
            return Err(differs("planned references"));
        }
        if p.trials != first.trials || p.paper != first.paper {
            return Err(differs("trial counts or --paper"));
        }
        let metas = |p: &Part| p.configs.iter().map(|c| c.meta.clone()).collect::<Vec<_>>();
        if metas(p) != metas(first) {
            return Err(differs("noise settings, seeds or estimators"));
        }
        let k = p.shard[0];
        if !(1..=n).contains(&k) {
            return Err(bad(format!(
                "{}: shard {k}/{n} is out of range",
                path.display()
            )));
        }
        if let Some(other) = seen[k - 1] {
            return Err(bad(format!(
                "shard {k}/{n} given twice: {} and {}",
                other.display(),
                path.display()
            )));
        }
        seen[k - 1] = Some(path);
        for c in &p.configs {
            let want = (0..first.trials).filter(|t| t % n == k - 1);
            if !c.records.iter().map(|r| r.k).eq(want) {
                return Err(bad(format!(
                    "{}: the trials of shard {k}/{n} are not the ones it must hold",
                    path.display()
                )));
            }
        }
    }
    let missing: Vec<String> = (1..=n)
        .filter(|k| seen[k - 1].is_none())
        .map(|k| format!("{k}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(bad(format!("missing shards: {}", missing.join(", "))));
    }
    let mut rows = Vec::new();
    for i in 0..first.configs.len() {
        let mut records: Vec<TrialRecord> = parts
            .iter()
            .flat_map(|(_, p)| p.configs[i].records.iter().cloned())
            .collect();
        records.sort_by_key(|r| r.k);
        let wall: f64 = parts.iter().map(|(_, p)| p.configs[i].wall_seconds).sum();
        let (row, _) = sum_row(&first.configs[i].meta, records, wall).map_err(Failure::BadInput)?;
        rows.push(row);
    }
    let total: f64 = parts.iter().map(|(_, p)| p.total_seconds).sum();
    let seed = first.configs.first().map_or(0, |c| c.meta.seed);
    let detail = format!("merged from {n} shards, {total:.1} s summed over them");
    report(
        &rows,
        first.paper,
        a.json,
        &a.out,
        first.trials,
        seed,
        &detail,
        total,
        false,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every column of the CSV is a field of the row, with the row's value: a field added to
    /// one but not the other shifts every later column.
    #[test]
    fn csv_columns_are_the_row_fields_with_their_values() {
        let row = Row {
            noise: "laplace".into(),
            cov: Some(1e-3),
            estimator: "ukf".into(),
            trials: 10,
            collisions: 1,
            goal_reached: 8,
            left_world: 1,
            timeouts: 0,
            violations: 2,
            violations_at_start: 1,
            violation_rate: 0.2,
            violation_ci95: [0.05, 0.5],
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
        // A pair field (the interval) is two columns, `_low` and `_high`.
        let json = serde_json::to_value(&row).unwrap();
        let mut fields = serde_json::Map::new();
        for (name, v) in json.as_object().unwrap() {
            match v.as_array() {
                Some(pair) => {
                    fields.insert(format!("{name}_low"), pair[0].clone());
                    fields.insert(format!("{name}_high"), pair[1].clone());
                }
                None => {
                    fields.insert(name.clone(), v.clone());
                }
            }
        }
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

#[cfg(test)]
mod interval_tests {
    use super::wilson_interval;

    #[test]
    fn wilson_interval_known_values() {
        // 0 of 1000: the upper end is z²/(n + z²).
        let [lo, hi] = wilson_interval(0, 1000);
        assert_eq!(lo, 0.0);
        assert!((hi - 3.8415 / 1003.8415).abs() < 1e-5, "{hi}");
        // 50 of 1000: about [0.0382, 0.0653].
        let [lo, hi] = wilson_interval(50, 1000);
        assert!(
            (lo - 0.0382).abs() < 5e-4 && (hi - 0.0653).abs() < 5e-4,
            "{lo} {hi}"
        );
        assert_eq!(wilson_interval(3, 3)[1], 1.0);
    }
}
