//! `nrb`: the one command-line program of the stack. Exit codes (design.md §4): 0 success, 1 the
//! mission failed, 2 bad input or usage, 3 a process failed.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use nrb_controller::Terminal;
use nrb_core::Scenario;

mod inspect;
mod monitor;
mod montecarlo;
mod plan;
mod plot;
mod replay;
mod run;
mod steer;

/// Exit code for bad input or usage (clap uses the same for its own usage errors).
const EXIT_BAD_INPUT: u8 = 2;
/// Exit code for a failed process (or an internal failure of `nrb` itself).
const EXIT_PROCESS_FAILED: u8 = 3;
/// Exit code after SIGINT / SIGTERM.
const EXIT_INTERRUPTED: u8 = 130;

#[derive(Debug, Parser)]
#[command(
    name = "nrb",
    version,
    about = "Risk-bounded robot autonomy stack (NRB-RRT*)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the whole stack (sim, perception, planner, controller, recorder; the zenoh bridge
    /// with --zenoh) as separate processes, with a progress line and a summary.
    Run {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// Sim seed (default: the scenario's `sim.seed`).
        #[arg(long)]
        seed: Option<u64>,
        /// Directory for the recording (`run.mcap`) and the processes' logs.
        #[arg(long, default_value = "run")]
        out: PathBuf,
        /// Pace the loop at the scenario's dt instead of as fast as possible.
        #[arg(long)]
        realtime: bool,
        /// Start the zenoh bridge, listening on this endpoint (e.g. tcp/127.0.0.1:7447).
        #[arg(long, num_args = 0..=1, default_missing_value = "tcp/127.0.0.1:7447")]
        zenoh: Option<String>,
        /// Planner iterations (default: the scenario's).
        #[arg(long)]
        iterations: Option<usize>,
        /// Replan from the current estimate when it is farther than this (metres) from the
        /// reference (at most every 20 steps; the loop waits for the new plan). Default: never.
        #[arg(long)]
        replan_deviation: Option<f64>,
        /// No progress line and no summary.
        #[arg(long)]
        quiet: bool,
    },
    /// Feed a recording back into fresh perception and controller processes and compare every
    /// output bit for bit; reports the first divergence (exit 1) or that all are identical.
    Replay {
        /// A recording written by `nrb run`.
        file: PathBuf,
        /// The processes to replay.
        #[arg(long, value_delimiter = ',', default_value = "perception,controller")]
        nodes: Vec<String>,
        /// Where the replayed processes' logs go (default: a temporary directory).
        #[arg(long)]
        logs: Option<PathBuf>,
    },
    /// Show a recording: topics, counts, schemas, time range, scenario; says if it is truncated.
    Inspect {
        /// A recording written by `nrb run`.
        file: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Closed-loop tracking of a planned reference under sampled noise, many trials in parallel:
    /// collisions, goal reached, mean run time, mean cost ratio.
    Montecarlo {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// Trials per configuration.
        #[arg(long, default_value_t = 1000)]
        trials: usize,
        /// Noise distribution of w and v.
        #[arg(long, value_enum, default_value_t = NoiseArg::Laplace)]
        noise: NoiseArg,
        /// Σw = Σv = COV · I (on the robot's states; tracked obstacles keep the scenario's).
        #[arg(long, default_value_t = 1e-7)]
        cov: f64,
        /// A plan from `nrb plan --out` (default: plan now with the scenario's settings).
        #[arg(long)]
        plan: Option<PathBuf>,
        /// Base seed of the trials (default: the scenario's `sim.seed`).
        #[arg(long)]
        seed: Option<u64>,
        /// What the controller sees: the UKF's estimate, or the raw measurement.
        #[arg(long, value_enum, default_value_t = EstimatorArg::Ukf)]
        estimator: EstimatorArg,
        /// Worker threads (the results do not depend on it).
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object (a list of rows with --paper) instead of the table.
        #[arg(long)]
        json: bool,
        /// The paper's table: Laplace and Gaussian × 1e-7, 1e-3, 1e-2; writes table.md,
        /// table.csv and path plots into --out.
        #[arg(long)]
        paper: bool,
        /// Directory for --paper's files.
        #[arg(long, default_value = "montecarlo")]
        out: PathBuf,
    },
    /// Show the live state of a run through its zenoh bridge (`nrb run --zenoh`).
    Monitor {
        /// The bridge's endpoint.
        #[arg(long, default_value = nrb_nodes::bridge::DEFAULT_ENDPOINT)]
        connect: String,
        /// A run id (default: the latest run on that bridge).
        #[arg(long)]
        run: Option<String>,
        /// Print every received message as a JSON line instead of the live line.
        #[arg(long)]
        json: bool,
        /// Give up after this many seconds without a message.
        #[arg(long, default_value_t = 30.0)]
        idle_timeout: f64,
    },
    /// One process of the stack (started by `nrb run`).
    #[command(hide = true)]
    Node {
        /// sim, perception, controller, planner or recorder.
        role: String,
        #[command(flatten)]
        args: nrb_nodes::Args,
    },
    /// Validate a scenario file and print it, resolved, as JSON.
    Check {
        /// The scenario file (TOML).
        scenario: PathBuf,
    },
    /// Plan with NRB-RRT* and write the plan (reference trajectory and tree) as JSON.
    Plan {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// Iterations (default: the scenario's `planner.iterations`).
        #[arg(long)]
        iterations: Option<usize>,
        /// Sampling seed (default: the scenario's `planner.seed`).
        #[arg(long)]
        seed: Option<u64>,
        /// Collision check (default: the scenario's `planner.check`).
        #[arg(long, value_enum)]
        check: Option<CheckArg>,
        /// Steering threads (the plan does not depend on it).
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Stop once this many goal nodes exist; 0: never (default: the scenario's
        /// `planner.goal_nodes`).
        #[arg(long)]
        goal_nodes: Option<usize>,
        /// Write the JSON here instead of standard output.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Draw a plan (world, obstacles, goal, tree, path, 2σ ellipses) as PNG or SVG.
    Plot {
        /// A plan written by `nrb plan --out`.
        plan: PathBuf,
        /// The image to write (.png or .svg).
        #[arg(long)]
        out: PathBuf,
    },
    /// Solve one steering problem with the scenario's steering NMPC and print it as JSON.
    Steer {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// Initial robot state, comma-separated (unicycle: x,y,θ; bicycle: x,y,ψ,v).
        #[arg(
            long,
            allow_hyphen_values = true,
            value_delimiter = ',',
            required = true
        )]
        from: Vec<f64>,
        /// Target robot state, comma-separated.
        #[arg(
            long,
            allow_hyphen_values = true,
            value_delimiter = ',',
            required = true
        )]
        to: Vec<f64>,
        /// Terminal constraint on the final state.
        #[arg(long, value_enum, default_value_t = TerminalArg::Free)]
        terminal: TerminalArg,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum CheckArg {
    Dr,
    Gaussian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum NoiseArg {
    Gaussian,
    Laplace,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum EstimatorArg {
    Ukf,
    None,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum TerminalArg {
    Free,
    Position,
    Pose,
}

impl From<TerminalArg> for Terminal {
    fn from(t: TerminalArg) -> Self {
        match t {
            TerminalArg::Free => Terminal::Free,
            TerminalArg::Position => Terminal::Position,
            TerminalArg::Pose => Terminal::Pose,
        }
    }
}

/// A failure that maps to an exit code.
#[derive(Debug)]
enum Failure {
    BadInput(anyhow::Error),
    /// The program itself failed: exit 3, like a failed process (1 is reserved for a failed
    /// mission).
    Internal(anyhow::Error),
    /// The mission failed (no path, collision, timeout): exit 1, the result was still written.
    Mission,
    /// Stopped by SIGINT / SIGTERM (exit 130, the shell's convention).
    Interrupted,
}

fn check_state(s: &Scenario, flag: &str, v: &[f64]) -> Result<(), Failure> {
    let robot = s.robot();
    if v.len() != robot.state_dim() {
        return Err(Failure::BadInput(anyhow::anyhow!(
            "--{flag}: expected {} comma-separated values ({}) for model \"{}\", got {}",
            robot.state_dim(),
            robot.state_names().join(","),
            robot.name(),
            v.len()
        )));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Failure::BadInput(anyhow::anyhow!(
            "--{flag}: component {i} ({}) is not a finite number",
            robot.state_names()[i]
        )));
    }
    Ok(())
}

fn load_scenario(path: &Path) -> Result<Scenario, Failure> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))
        .map_err(Failure::BadInput)?;
    Scenario::from_toml_str(&text, &path.display().to_string())
        .map_err(|e| Failure::BadInput(anyhow::Error::new(e).context("invalid scenario")))
}

fn unsupported(path: &Path, s: &Scenario) -> Failure {
    Failure::BadInput(anyhow::anyhow!(
        "{}: no planner is compiled for a {} robot with {} tracked obstacles and {} measurement outputs",
        path.display(),
        s.robot().name(),
        s.model.tracked_obstacles(),
        s.output_dim
    ))
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Node { .. } => unreachable!("handled in main"),
        Command::Run {
            scenario,
            seed,
            out,
            realtime,
            zenoh,
            iterations,
            replan_deviation,
            quiet,
        } => {
            let s = load_scenario(&scenario)?;
            if !plan::supported(&s) {
                return Err(unsupported(&scenario, &s));
            }
            if let Some(d) = replan_deviation
                && !(d.is_finite() && d > 0.0)
            {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "--replan-deviation must be a positive distance in metres, got {d}"
                )));
            }
            let options = run::RunOptions {
                scenario,
                seed,
                out,
                realtime,
                zenoh,
                iterations,
                replan_deviation,
                quiet,
            };
            match run::run(&s, &options).map_err(Failure::Internal)? {
                run::RunEnd::Finished { kind: 3 } => Ok(()),
                run::RunEnd::Finished { .. } => Err(Failure::Mission),
                run::RunEnd::ProcessFailed { name, status, .. } => Err(Failure::Internal(
                    anyhow::anyhow!("process {name} failed: {status}"),
                )),
                run::RunEnd::Interrupted => Err(Failure::Interrupted),
            }
        }
        Command::Montecarlo {
            scenario,
            trials,
            noise,
            cov,
            plan,
            seed,
            estimator,
            threads,
            json,
            paper,
            out,
        } => {
            let s = load_scenario(&scenario)?;
            if !plan::supported(&s) {
                return Err(unsupported(&scenario, &s));
            }
            let bad = |m: String| Failure::BadInput(anyhow::anyhow!(m));
            if trials == 0 {
                return Err(bad("--trials must be at least 1".into()));
            }
            if !(cov.is_finite() && cov > 0.0) {
                return Err(bad(format!("--cov must be a positive number, got {cov}")));
            }
            if threads == Some(0) {
                return Err(bad("--threads must be at least 1".into()));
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
                    let mut last = std::time::Instant::now();
                    let report =
                        plan::plan(&s, options, s.planner.time_budget_s, &mut |it, nodes, _| {
                            if !json && last.elapsed().as_millis() >= 500 {
                                eprint!("\rplanning the reference: iteration {it}, {nodes} nodes");
                                last = std::time::Instant::now();
                            }
                        })
                        .map_err(Failure::Internal)?;
                    if !json {
                        eprintln!(
                            "\rplanned the reference in {:.1} s ({} nodes)",
                            report.plan_seconds, report.nodes
                        );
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
            let configs: Vec<(nrb_core::Distribution, f64)> = if paper {
                let mut v = Vec::new();
                for d in [
                    nrb_core::Distribution::Laplace,
                    nrb_core::Distribution::Gaussian,
                ] {
                    for c in [1e-7, 1e-3, 1e-2] {
                        v.push((d, c));
                    }
                }
                v
            } else {
                let d = match noise {
                    NoiseArg::Gaussian => nrb_core::Distribution::Gaussian,
                    NoiseArg::Laplace => nrb_core::Distribution::Laplace,
                };
                vec![(d, cov)]
            };
            if paper {
                std::fs::create_dir_all(&out)
                    .with_context(|| format!("cannot create {}", out.display()))
                    .map_err(Failure::Internal)?;
            }
            let started = std::time::Instant::now();
            let mut rows = Vec::new();
            for (index, (distribution, level)) in configs.into_iter().enumerate() {
                let c = montecarlo::Config {
                    distribution,
                    cov: level,
                    estimator,
                    trials,
                    seed,
                    threads,
                    index: index as u64,
                    keep_paths: if paper { trials.min(200) } else { 0 },
                    progress: !json,
                };
                let (row, paths) =
                    montecarlo::run(&s, &reference, &c).map_err(Failure::Internal)?;
                if paper {
                    let png = out.join(format!(
                        "paths-{}-{level:.0e}.png",
                        montecarlo::noise_name(distribution)
                    ));
                    plot::plot_runs(&s, &reference.states, &paths, &png)
                        .map_err(Failure::Internal)?;
                }
                rows.push(row);
            }
            let total = started.elapsed().as_secs_f64();
            if paper {
                let (md, csv) = montecarlo::paper_files(&out);
                let text = format!(
                    "{}\n{} trials per cell, estimator {}, base seed {seed}, {threads} threads, {total:.1} s in all.\n",
                    montecarlo::paper_markdown(&rows),
                    trials,
                    rows[0].estimator
                );
                std::fs::write(&md, &text)
                    .and_then(|()| std::fs::write(&csv, montecarlo::csv(&rows)))
                    .with_context(|| format!("cannot write into {}", out.display()))
                    .map_err(Failure::Internal)?;
                if !json {
                    println!("{text}");
                    eprintln!(
                        "wrote {}, {} and the path plots",
                        md.display(),
                        csv.display()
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
                montecarlo::print_table(&rows);
            }
            Ok(())
        }
        Command::Monitor {
            connect,
            run,
            json,
            idle_timeout,
        } => {
            if !(idle_timeout.is_finite() && idle_timeout > 0.0) {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "--idle-timeout must be a positive number of seconds"
                )));
            }
            let options = monitor::MonitorOptions {
                connect,
                run,
                json,
                idle_timeout: std::time::Duration::from_secs_f64(idle_timeout),
            };
            monitor::monitor(&options).map_err(Failure::Internal)?;
            Ok(())
        }
        Command::Replay { file, nodes, logs } => {
            let logs = logs.unwrap_or_else(|| {
                std::env::temp_dir().join(format!("nrb-replay-{}", std::process::id()))
            });
            if !file.exists() {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "{} does not exist",
                    file.display()
                )));
            }
            if let Some(n) = nodes
                .iter()
                .find(|n| n.as_str() != "perception" && n.as_str() != "controller")
            {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "--nodes: {n} cannot be replayed (perception and controller can)"
                )));
            }
            let rec = replay::load(&file).map_err(Failure::BadInput)?;
            match replay::replay(&file, &rec, &nodes, &logs).map_err(Failure::Internal)? {
                Ok(n) => {
                    println!(
                        "replay of {}: {n} messages compared, all identical",
                        nodes.join(",")
                    );
                    Ok(())
                }
                Err(d) => {
                    println!(
                        "divergence on {} at step {}, field {}: recorded {}, replayed {}",
                        d.topic, d.step, d.field, d.recorded, d.replayed
                    );
                    Err(Failure::Mission)
                }
            }
        }
        Command::Inspect { file, json } => {
            let complete = inspect::inspect(&file, json).map_err(Failure::BadInput)?;
            if !complete {
                eprintln!("warning: {} is truncated", file.display());
            }
            Ok(())
        }
        Command::Check { scenario } => {
            let s = load_scenario(&scenario)?;
            let json = serde_json::to_string_pretty(&s)
                .context("cannot serialize the scenario")
                .map_err(Failure::BadInput)?;
            println!("{json}");
            Ok(())
        }
        Command::Plan {
            scenario,
            iterations,
            seed,
            check,
            threads,
            goal_nodes,
            out,
        } => {
            let s = load_scenario(&scenario)?;
            if !plan::supported(&s) {
                return Err(unsupported(&scenario, &s));
            }
            if threads == 0 {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "--threads must be at least 1"
                )));
            }
            let options = nrb_planner::PlanOptions {
                iterations: iterations.unwrap_or(s.planner.iterations),
                seed: seed.unwrap_or(s.planner.seed),
                check: match check {
                    Some(CheckArg::Dr) => nrb_core::CheckKind::Dr,
                    Some(CheckArg::Gaussian) => nrb_core::CheckKind::Gaussian,
                    None => s.planner.check,
                },
                threads,
                goal_nodes: match goal_nodes {
                    Some(0) => None,
                    Some(n) => Some(n),
                    None => s.planner.goal_nodes,
                },
            };
            let mut last = std::time::Instant::now();
            let report = plan::plan(
                &s,
                options,
                s.planner.time_budget_s,
                &mut |it, nodes, goals| {
                    if last.elapsed().as_millis() >= 500 {
                        eprint!(
                            "\rplanning: iteration {it}/{}, {nodes} nodes, {goals} in the goal",
                            options.iterations
                        );
                        last = std::time::Instant::now();
                    }
                },
            )
            .map_err(Failure::Internal)?;
            eprintln!(
                "\rplan: {} after {} iterations in {:.2} s, {} nodes, {} in the goal, cost {}",
                report.status,
                report.iterations,
                report.plan_seconds,
                report.nodes,
                report.goal_nodes,
                report.cost.map_or("-".to_string(), |c| format!("{c:.3}"))
            );
            let json = serde_json::to_string(&report)
                .context("cannot serialize the plan")
                .map_err(Failure::Internal)?;
            match out {
                Some(path) => std::fs::write(&path, json)
                    .with_context(|| format!("cannot write {}", path.display()))
                    .map_err(Failure::Internal)?,
                None => println!("{json}"),
            }
            if report.status == "found" {
                Ok(())
            } else {
                Err(Failure::Mission)
            }
        }
        Command::Plot { plan, out } => {
            plot::plot(&plan, &out).map_err(Failure::BadInput)?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
        Command::Steer {
            scenario,
            from,
            to,
            terminal,
        } => {
            let s = load_scenario(&scenario)?;
            check_state(&s, "from", &from)?;
            check_state(&s, "to", &to)?;
            let out = steer::steer(&s, &from, &to, terminal.into()).map_err(Failure::Internal)?;
            let json = serde_json::to_string_pretty(&out)
                .context("cannot serialize the solution")
                .map_err(Failure::Internal)?;
            println!("{json}");
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Command::Node { role, args } = &cli.command {
        let result = match role.as_str() {
            "sim" => nrb_nodes::sim::run(args),
            "perception" => nrb_nodes::perception::run(args),
            "controller" => nrb_nodes::controller::run(args),
            "planner" => nrb_nodes::planner::run(args),
            "recorder" => nrb_nodes::recorder::run(args),
            "bridge" => nrb_nodes::bridge::run(args),
            other => Err(anyhow::anyhow!("unknown process role {other:?}")),
        };
        return nrb_nodes::exit_code(role, result);
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::BadInput(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(EXIT_BAD_INPUT)
        }
        Err(Failure::Internal(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(EXIT_PROCESS_FAILED)
        }
        Err(Failure::Mission) => ExitCode::from(1),
        Err(Failure::Interrupted) => ExitCode::from(EXIT_INTERRUPTED),
    }
}
