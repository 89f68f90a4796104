//! The sim process as its own binary (the same as `nrb node sim`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = nrb_nodes::Args::parse();
    nrb_nodes::exit_code("sim", nrb_nodes::sim::run(&args))
}
