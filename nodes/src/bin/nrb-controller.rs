//! The controller process as its own binary (the same as `nrb node controller`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = nrb_nodes::Args::parse();
    nrb_nodes::exit_code("controller", nrb_nodes::controller::run(&args))
}
