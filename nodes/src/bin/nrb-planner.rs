//! The planner process as its own binary (the same as `nrb node planner`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = nrb_nodes::Args::parse();
    nrb_nodes::exit_code("planner", nrb_nodes::planner::run(&args))
}
