//! `nrb`: the one command-line program of the stack. Exit codes (design.md §4): 0 success, 1 the
//! mission failed, 2 bad input or usage, 3 a process failed.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use nrb_controller::Terminal;
use nrb_core::Scenario;

mod steer;

/// Exit code for bad input or usage (clap uses the same for its own usage errors).
const EXIT_BAD_INPUT: u8 = 2;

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
    /// Validate a scenario file and print it, resolved, as JSON.
    Check {
        /// The scenario file (TOML).
        scenario: PathBuf,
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
enum Failure {
    BadInput(anyhow::Error),
    /// The program itself failed (exit 3 is reserved for processes; this is an internal error).
    Internal(anyhow::Error),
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

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Check { scenario } => {
            let s = load_scenario(&scenario)?;
            let json = serde_json::to_string_pretty(&s)
                .context("cannot serialize the scenario")
                .map_err(Failure::BadInput)?;
            println!("{json}");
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
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::BadInput(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(EXIT_BAD_INPUT)
        }
        Err(Failure::Internal(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
