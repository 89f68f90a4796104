//! Starting a role's process: this same executable as `nrb node ROLE`, joined on a run, with
//! its stderr into a log file. `nrb run` and `nrb replay` both start their processes here.

use std::ffi::OsString;
use std::fs::File;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use anyhow::Context;
use nrb_bus::Role;

/// A unique run id for this process (`<prefix><pid>-<nanoseconds>`).
pub fn run_id(prefix: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("{prefix}{}-{nanos}", std::process::id())
}

/// Starts `role` on run `run_id` with the scenario file `scenario` and `extra` arguments; its
/// stderr goes to `log`.
pub fn spawn_role(
    role: Role,
    run_id: &str,
    scenario: &Path,
    extra: &[OsString],
    log: &Path,
) -> anyhow::Result<Child> {
    let exe = std::env::current_exe().context("cannot find the nrb executable")?;
    let stderr =
        File::create(log).with_context(|| format!("cannot create the log {}", log.display()))?;
    Command::new(exe)
        .args(["node", role.name(), "--run", run_id, "--scenario"])
        .arg(scenario)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .with_context(|| format!("cannot start the {role} process"))
}
