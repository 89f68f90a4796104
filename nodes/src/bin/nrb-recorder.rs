//! The recorder process as its own binary (the same as `nrb node recorder`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = nrb_nodes::Args::parse();
    nrb_nodes::exit_code("recorder", nrb_nodes::recorder::run(&args))
}
