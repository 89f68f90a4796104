//! The perception process as its own binary (the same as `nrb node perception`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = nrb_nodes::Args::parse();
    nrb_nodes::exit_code("perception", nrb_nodes::perception::run(&args))
}
