//! `nrb`: the one command-line program of the stack. Exit codes (docs/design.md §4): 0 success, 1 the
//! mission failed, 2 bad input or usage, 3 a process failed.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use nrb_bus::{EventKind, Role};
use nrb_controller::Terminal;
use nrb_core::Scenario;

/// `println!` for what a command prints for other programs to read: when the reader has closed
/// the pipe (`nrb inspect run.mcap | head`), the command ends quietly with exit 0, as Unix tools
/// do, instead of panicking on the write.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($arg)*) {
            $crate::stdout_failed(e)
        }
    }};
}

/// Ends the process after a failed write to standard output (see `outln!`).
pub(crate) fn stdout_failed(e: std::io::Error) -> ! {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("error: cannot write to standard output: {e}");
    std::process::exit(i32::from(EXIT_PROCESS_FAILED));
}

mod inspect;
mod join;
mod monitor;
mod montecarlo;
mod plan;
mod play;
mod plot;
mod progress;
mod replay;
mod run;
mod spawn;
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
        /// With --zenoh: how many messages the bridge holds for slow zenoh subscribers before
        /// it drops (and counts) the newest.
        #[arg(long, default_value_t = nrb_nodes::bridge::DEFAULT_QUEUE, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
        zenoh_queue: u32,
        /// Serve the run live to Foxglove (or Lichtblick) over the Foxglove WebSocket protocol
        /// on this address (port 0: one the system picks, named in logs/foxglove.log): the
        /// recording's channels and schemas, `/foxglove/scene` included. Read-only.
        #[arg(long, num_args = 0..=1, default_missing_value = nrb_nodes::foxglove::DEFAULT_ADDR, value_name = "ADDR:PORT")]
        foxglove: Option<String>,
        /// With --foxglove: how many messages the server holds for its sending thread before
        /// it drops (and counts) the newest.
        #[arg(long, default_value_t = nrb_nodes::foxglove::DEFAULT_QUEUE, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
        foxglove_queue: u32,
        /// With --foxglove: how many messages the server holds for each client before that
        /// client loses its oldest (a client that stalls costs at most this much memory).
        #[arg(long, default_value_t = nrb_nodes::foxglove::CLIENT_BACKLOG as u64, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
        foxglove_backlog: u64,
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
        /// Let the roles of --remote join from another host (`nrb join ENDPOINT`) through a
        /// zenoh gateway listening on this endpoint (e.g. tcp/0.0.0.0:7448). Only a host with
        /// the run's key can connect. Without it nothing listens on any address but the
        /// monitoring bridge's.
        #[arg(long, requires = "remote")]
        listen: Option<String>,
        /// With --listen: the roles that run on the other host (of sim, perception,
        /// controller, planner).
        #[arg(long, value_delimiter = ',', requires = "listen")]
        remote: Vec<String>,
        /// With --listen: the file holding the run's key (default: `$NRB_KEY`, else a new key
        /// written to OUT/join.key and shown with the command to run on the other host).
        #[arg(long, requires = "listen")]
        key_file: Option<PathBuf>,
        /// With --listen: how long to wait for the other host to join (seconds).
        #[arg(long, default_value_t = 600.0)]
        join_timeout: f64,
    },
    /// Run some roles of a run started elsewhere with `nrb run --listen`: the scenario, the
    /// seed and the run id come from that run; the roles talk to the rest over zenoh.
    Join {
        /// The endpoint of the run's gateway (`--listen` there, e.g. tcp/192.168.1.10:7448).
        endpoint: String,
        /// The roles to run here (default: the ones the run waits for; they must be all of
        /// them).
        #[arg(long, value_delimiter = ',')]
        roles: Vec<String>,
        /// The file holding the run's key (default: `$NRB_KEY`).
        #[arg(long)]
        key_file: Option<PathBuf>,
        /// Directory for the scenario received and the processes' logs.
        #[arg(long, default_value = "join")]
        out: PathBuf,
        /// How long to wait for the run's answer (seconds).
        #[arg(long, default_value_t = 10.0)]
        timeout: f64,
        /// No summary.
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
        /// Where the replayed processes' logs go (default: a temporary directory, removed when
        /// every message was identical and named otherwise).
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
    Montecarlo(montecarlo::Cli),
    /// Serve a recording to Foxglove (or Lichtblick) over the Foxglove WebSocket protocol, on
    /// the recording's clock: its channels and schemas as recorded, each message at its log
    /// time, with play, pause, speed and seek from the app. Runs until stopped (Ctrl-C).
    Play {
        /// The recording (`run.mcap`).
        file: PathBuf,
        /// The address to serve on (port 0: one the system picks, printed at the start).
        #[arg(long, default_value = nrb_nodes::foxglove::DEFAULT_ADDR, value_name = "ADDR:PORT")]
        foxglove: String,
        /// Playback speed (1: as recorded; the app can change it).
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        /// Start again from the beginning at the end.
        #[arg(long = "loop")]
        looped: bool,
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
    Plan(plan::Args),
    /// Draw a plan (world, obstacles, goal, tree, path, 2σ ellipses) as PNG or SVG; further
    /// plans of the same world add their paths and ellipses in red, green, purple.
    Plot {
        /// Plans written by `nrb plan --out` (or recordings): the first is drawn whole, the
        /// others' reference paths over it.
        #[arg(required = true, num_args = 1..)]
        plan: Vec<PathBuf>,
        /// The image to write (.png or .svg).
        #[arg(long)]
        out: PathBuf,
        /// The drawing alone: no axes, ticks or legend.
        #[arg(long)]
        bare: bool,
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
pub(crate) enum Failure {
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

pub(crate) fn load_scenario(path: &Path) -> Result<Scenario, Failure> {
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

/// How a run (or a joined part of one) ended, as `nrb`'s result.
pub(crate) fn run_end(end: run::RunEnd) -> Result<(), Failure> {
    match end {
        run::RunEnd::Finished {
            kind: Some(EventKind::GoalReached),
        } => Ok(()),
        run::RunEnd::Finished { .. } => Err(Failure::Mission),
        run::RunEnd::ProcessFailed {
            name,
            status,
            log_tail,
        } => {
            // The process's own last word says why, when it had one.
            let said = format!("{name}: error:");
            let why = log_tail
                .lines()
                .rev()
                .find_map(|l| l.strip_prefix(&said))
                .map_or(String::new(), |l| format!(" ({})", l.trim()));
            Err(Failure::Internal(anyhow::anyhow!(
                "process {name} failed: {status}{why}"
            )))
        }
        run::RunEnd::Interrupted => Err(Failure::Interrupted),
    }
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
            zenoh_queue,
            foxglove,
            foxglove_queue,
            foxglove_backlog,
            iterations,
            replan_deviation,
            quiet,
            listen,
            remote,
            key_file,
            join_timeout,
        } => {
            let s = load_scenario(&scenario)?;
            if let Some(a) = &foxglove {
                nrb_nodes::foxglove::parse_addr(a).map_err(Failure::BadInput)?;
            }
            let remote =
                nrb_nodes::gateway::parse_loop_roles(&remote).map_err(Failure::BadInput)?;
            if !(join_timeout.is_finite() && join_timeout > 0.0) {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "--join-timeout must be a positive number of seconds, got {join_timeout}"
                )));
            }
            if listen.is_some() && remote.is_empty() {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "--listen needs --remote ROLES"
                )));
            }
            // A key given is checked before anything starts (without one, a new one is made).
            if listen.is_some()
                && (key_file.is_some() || std::env::var_os(nrb_nodes::gateway::KEY_ENV).is_some())
            {
                nrb_nodes::gateway::key(key_file.as_deref()).map_err(Failure::BadInput)?;
            }
            if !plan::supported(&s) {
                return Err(unsupported(&scenario, &s));
            }
            plan::check_iterations(&s, iterations)?;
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
                zenoh_queue,
                foxglove,
                foxglove_queue,
                foxglove_backlog,
                iterations,
                replan_deviation,
                quiet,
                listen,
                remote,
                key_file,
                join_timeout,
            };
            let end = run::run(&s, &options).map_err(Failure::Internal)?;
            run_end(end)
        }
        Command::Play {
            file,
            foxglove,
            rate,
            looped,
        } => {
            let o = play::PlayOptions {
                file,
                addr: foxglove,
                rate,
                looped,
            };
            let loaded = play::load(&o).map_err(Failure::BadInput)?;
            play::serve(&o, loaded).map_err(Failure::Internal)
        }
        Command::Join {
            endpoint,
            roles,
            key_file,
            out,
            timeout,
            quiet,
        } => {
            let o = join::JoinOptions {
                endpoint,
                roles: nrb_nodes::gateway::parse_loop_roles(&roles).map_err(Failure::BadInput)?,
                key_file,
                out,
                timeout: std::time::Duration::try_from_secs_f64(timeout).map_err(|_| {
                    Failure::BadInput(anyhow::anyhow!(
                        "--timeout must be a positive number of seconds, got {timeout}"
                    ))
                })?,
                quiet,
            };
            join::join(&o)
        }
        Command::Montecarlo(montecarlo::Cli { merge, study }) => match merge {
            Some(montecarlo::Sub::Merge(m)) => montecarlo::merge(&m),
            None => montecarlo::command(&study),
        },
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
            // Without `--logs` the logs go to a directory of this process's own, removed when
            // every message was identical and kept (and named) when they are needed.
            let temporary = logs.is_none();
            let logs = logs.unwrap_or_else(|| {
                std::env::temp_dir().join(format!("nrb-replay-{}", std::process::id()))
            });
            let keep_logs = |logs: &std::path::Path| {
                if temporary && logs.exists() {
                    eprintln!("the replayed processes' logs are in {}", logs.display());
                }
            };
            let roles = nodes
                .iter()
                .map(|n| match Role::from_name(n) {
                    Some(r @ (Role::Perception | Role::Controller)) => Ok(r),
                    _ => Err(Failure::BadInput(anyhow::anyhow!(
                        "--nodes: {n} cannot be replayed (perception and controller can)"
                    ))),
                })
                .collect::<Result<Vec<_>, _>>()?;
            if !file.exists() {
                return Err(Failure::BadInput(anyhow::anyhow!(
                    "{} does not exist",
                    file.display()
                )));
            }
            let rec = replay::load(&file).map_err(Failure::BadInput)?;
            replay::check(&rec, &roles).map_err(Failure::BadInput)?;
            let outcome = replay::replay(&rec, &roles, &logs);
            if outcome.is_err() {
                keep_logs(&logs);
            }
            match outcome.map_err(Failure::Internal)? {
                Ok(n) => {
                    if temporary && let Err(e) = std::fs::remove_dir_all(&logs) {
                        eprintln!("warning: cannot remove {}: {e}", logs.display());
                    }
                    let part = rec.truncated.as_ref().map_or(String::new(), |why| {
                        format!(" (of the part the recording holds: it is cut, {why})")
                    });
                    println!(
                        "replay of {}: {n} messages compared, all identical{part}",
                        nodes.join(",")
                    );
                    Ok(())
                }
                Err(d) => {
                    println!(
                        "divergence on {} at step {}, field {}: recorded {}, replayed {}",
                        d.topic, d.step, d.field, d.recorded, d.replayed
                    );
                    keep_logs(&logs);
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
            outln!("{json}");
            Ok(())
        }
        Command::Plan(args) => plan::command(&args),
        Command::Plot { plan, out, bare } => {
            let frame = if bare {
                plot::Frame::Bare
            } else {
                plot::Frame::Labelled
            };
            plot::plot(&plan, &out, frame).map_err(Failure::BadInput)?;
            eprintln!("wrote {}", out.display());
            if plan.len() > 1 {
                for (k, p) in plan.iter().enumerate() {
                    eprintln!("  {}: {}", plot::plan_colour(k).0, p.display());
                }
            }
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
            outln!("{json}");
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Command::Node { role, args } = &cli.command {
        let result = match Role::from_name(role) {
            Some(Role::Sim) => nrb_nodes::sim::run(args),
            Some(Role::Perception) => nrb_nodes::perception::run(args),
            Some(Role::Controller) => nrb_nodes::controller::run(args),
            Some(Role::Planner) => nrb_nodes::planner::run(args),
            Some(Role::Recorder) => nrb_nodes::recorder::run(args),
            Some(Role::Bridge) => nrb_nodes::bridge::run(args),
            Some(Role::Foxglove) => nrb_nodes::foxglove::run(args),
            Some(Role::Gateway) => nrb_nodes::gateway::run(args),
            _ => Err(anyhow::anyhow!("unknown process role {role:?}")),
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
