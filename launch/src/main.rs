//! `nrb`: the one command-line program of the stack. Exit codes (design.md §4): 0 success, 1 the
//! mission failed, 2 bad input or usage, 3 a process failed.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use nrb_core::Scenario;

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
}

/// A failure that maps to an exit code.
#[derive(Debug)]
enum Failure {
    BadInput(anyhow::Error),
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
    }
}
