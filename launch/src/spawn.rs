//! Starting a role's process: this same executable as `nrb node ROLE`, joined on a run, with
//! its stderr copied into a log file and its last lines kept in memory. `nrb run` and
//! `nrb replay` both start their processes here.

use std::collections::VecDeque;
use std::ffi::OsString;
use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use nrb_bus::Role;

/// A unique run id for this process (`<prefix><pid>-<nanoseconds>`).
pub fn run_id(prefix: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("{prefix}{}-{nanos}", std::process::id())
}

/// How many of a process's last lines are kept in memory.
const TAIL_LINES: usize = 20;
/// The longest line kept in memory (the file gets all of it).
const TAIL_LINE_CHARS: usize = 2000;

#[derive(Debug, Default)]
struct Tail {
    last: VecDeque<String>,
    /// Why the log file stopped being written (a full disk), if it did.
    write_error: Option<String>,
}

/// A process's stderr: a thread copies it into the log file and keeps its last lines. The lines
/// are kept apart from the file so that why a process failed reaches the summary even when the
/// file cannot take them: on a full disk the recorder's error is the one line that matters.
#[derive(Debug)]
pub struct Log {
    path: PathBuf,
    tail: Arc<Mutex<Tail>>,
    copier: Option<JoinHandle<()>>,
}

impl Log {
    fn start(path: &Path, stderr: ChildStderr) -> anyhow::Result<Self> {
        let mut file = Some(
            File::create(path)
                .with_context(|| format!("cannot create the log {}", path.display()))?,
        );
        let tail = Arc::new(Mutex::new(Tail::default()));
        let shared = Arc::clone(&tail);
        let copier = std::thread::Builder::new()
            .name("log".into())
            .spawn(move || {
                let mut reader = BufReader::new(stderr);
                let mut line = Vec::new();
                // Ends when every holder of the pipe's write end (the process) is gone.
                while reader.read_until(b'\n', &mut line).is_ok_and(|n| n > 0) {
                    if let Some(f) = &mut file
                        && let Err(e) = f.write_all(&line)
                    {
                        file = None;
                        if let Ok(mut t) = shared.lock() {
                            t.write_error = Some(e.to_string());
                        }
                    }
                    let text = String::from_utf8_lossy(&line);
                    let text: String = text.trim_end().chars().take(TAIL_LINE_CHARS).collect();
                    if let Ok(mut t) = shared.lock() {
                        if t.last.len() == TAIL_LINES {
                            t.last.pop_front();
                        }
                        t.last.push_back(text);
                    }
                    line.clear();
                }
            })
            .context("cannot start the log thread")?;
        Ok(Self {
            path: path.to_path_buf(),
            tail,
            copier: Some(copier),
        })
    }

    /// The first of the lines copied so far (the last [`TAIL_LINES`]) for which `f` says
    /// something, waiting up to `within` for it while the process runs: a line the process
    /// wrote just before it told its peers may still be in the pipe.
    pub fn find_line<T>(&self, within: Duration, f: impl Fn(&str) -> Option<T>) -> Option<T> {
        let deadline = Instant::now() + within;
        loop {
            let found = self
                .tail
                .lock()
                .ok()
                .and_then(|t| t.last.iter().find_map(|l| f(l)));
            let running = self.copier.as_ref().is_some_and(|c| !c.is_finished());
            if found.is_some() || !running || Instant::now() >= deadline {
                return found;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The last `lines` lines, once the process is gone: waits up to a second for the copier to
    /// reach the end of the pipe, so that the lines written just before the exit are in.
    pub fn tail(&mut self, lines: usize) -> String {
        let deadline = Instant::now() + Duration::from_secs(1);
        if let Some(c) = self.copier.take() {
            while !c.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            if c.is_finished() {
                let _ = c.join();
            } else {
                self.copier = Some(c);
            }
        }
        let Ok(t) = self.tail.lock() else {
            return String::new();
        };
        let mut out: Vec<String> = t
            .last
            .iter()
            .skip(t.last.len().saturating_sub(lines))
            .cloned()
            .collect();
        if let Some(e) = &t.write_error {
            out.push(format!(
                "(the log file {} could not be written: {e})",
                self.path.display()
            ));
        }
        out.join("\n")
    }
}

/// A started process and its log.
#[derive(Debug)]
pub struct Spawned {
    pub child: Child,
    pub log: Log,
}

/// Starts `role` on run `run_id` with the scenario file `scenario` and `extra` arguments; its
/// stderr goes to `log`.
pub fn spawn_role(
    role: Role,
    run_id: &str,
    scenario: &Path,
    extra: &[OsString],
    log: &Path,
) -> anyhow::Result<Spawned> {
    let exe = std::env::current_exe().context("cannot find the nrb executable")?;
    let mut child = Command::new(exe)
        .args(["node", role.name(), "--run", run_id, "--scenario"])
        .arg(scenario)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start the {role} process"))?;
    let stderr = child.stderr.take().context("no stderr pipe")?;
    match Log::start(log, stderr) {
        Ok(log) => Ok(Spawned { child, log }),
        Err(e) => {
            let _ = child.kill();
            let _ = child.wait();
            Err(e)
        }
    }
}
