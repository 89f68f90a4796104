//! `nrb-tests`: helpers for the end-to-end tests in `tests/tests/`, which drive the real `nrb`
//! program (and, as they land, its processes and recordings) as a user would.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository root")
        .to_path_buf()
}

/// The `nrb` executable built by the same `cargo test` run (the launch crate's own integration
/// test makes cargo build it next to the test binaries' `deps/` directory).
pub fn nrb_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test binaries live in target/<profile>/deps");
    let bin = profile_dir.join(format!("nrb{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} does not exist: run the workspace tests (cargo test --workspace), which build it",
        bin.display()
    );
    bin
}

/// `nrb run SCENARIO ARGS --out OUT` from the repository root, to be spawned: no input, its
/// output thrown away, its standard error (the run's summary) piped to the test.
pub fn nrb_run(scenario: &str, args: &[&str], out: &Path) -> Command {
    let mut c = Command::new(nrb_binary());
    c.args(["run", scenario])
        .args(args)
        .arg("--out")
        .arg(out)
        .current_dir(repo_root())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// Runs `nrb` with `args` from the repository root.
pub fn nrb(args: &[&str]) -> Output {
    Command::new(nrb_binary())
        .args(args)
        .current_dir(repo_root())
        .output()
        .expect("nrb starts")
}

/// Runs `nrb` with `args` and requires exit 0 (failing with its stderr otherwise).
pub fn nrb_ok(args: &[&str]) -> Output {
    let out = nrb(args);
    assert_eq!(
        out.status.code(),
        Some(0),
        "nrb {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `nrb run` on the small fixture world with `extra` arguments into a fresh temporary
/// directory named after `tag`, requires exit 0, and returns the directory (with `run.mcap`).
pub fn recorded_run(tag: &str, extra: &[&str]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("nrb-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut args = vec!["run", "tests/fixtures/plan_small.toml", "--quiet", "--out"];
    let out_dir = dir
        .to_str()
        .expect("a UTF-8 temporary directory")
        .to_string();
    args.push(&out_dir);
    args.extend_from_slice(extra);
    nrb_ok(&args);
    dir
}

/// What a run left in shared memory or in iceoryx2's runtime directory: every path under
/// `/dev/shm` and `/tmp/iceoryx2` whose name holds `needle` (a run id, or the `run<pid>-` prefix
/// of the run ids of one `nrb` process).
pub fn leftovers(needle: &str) -> Vec<String> {
    let mut found = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        let mut stack = vec![PathBuf::from(dir)];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p.clone());
                }
                if p.to_string_lossy().contains(needle) {
                    found.push(p.display().to_string());
                }
            }
        }
    }
    found
}

/// Every path under `/dev/shm` and `/tmp/iceoryx2` but iceoryx2's own for the whole machine
/// (its `nodes` and `services` directories, and its node counter `*.global_mgmt`, made by the
/// first node ever and kept by design): what a run leaves there is the difference between two of
/// these (with no other iceoryx2 user on the machine meanwhile). This also finds what carries no
/// run id, such as a dead node's files.
pub fn shared_memory_paths() -> std::collections::BTreeSet<String> {
    let mut found = std::collections::BTreeSet::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        let mut stack = vec![PathBuf::from(dir)];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                let p = e.path();
                let name = p.display().to_string();
                if p.is_dir() {
                    stack.push(p.clone());
                    if name == "/tmp/iceoryx2/nodes" || name == "/tmp/iceoryx2/services" {
                        continue;
                    }
                }
                if !name.ends_with(".global_mgmt") {
                    found.insert(name);
                }
            }
        }
    }
    found
}

/// The pid of the live (not yet exited) child of `parent` that runs `nrb node ROLE`.
pub fn child_pid(parent: u32, role: &str) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // After the parenthesised command name: the state, then the parent pid.
        let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
        let mut fields = after.split_whitespace();
        let state = fields.next().unwrap_or("");
        let ppid: u32 = fields.next().and_then(|v| v.parse().ok()).unwrap_or(0);
        if ppid != parent || state == "Z" {
            continue;
        }
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        if args.len() > 2 && args[1] == b"node" && args[2] == role.as_bytes() {
            return Some(pid);
        }
    }
    None
}

/// The estimate and input streams of a recording, topic by topic (the order across topics is the
/// recorder's arrival order), one JSON line per message without the wall-clock solve time: what
/// two runs of one seed must agree on, bit for bit.
pub fn loop_streams(rec: &nrb_nodes::playback::Recorded) -> String {
    let mut s = String::new();
    for topic in ["/perception/estimate", "/controller/input"] {
        for m in rec.on(topic) {
            let mut v = m.json.clone();
            if let Some(o) = v.as_object_mut() {
                o.remove("solve_seconds");
            }
            s.push_str(topic);
            s.push_str(&v.to_string());
            s.push('\n');
        }
    }
    s
}

/// Where two streams of [`loop_streams`] first differ: line numbers and both lines (cut to 400
/// characters), or `None` when they are equal. What a failed comparison prints, so that a
/// difference names the message and field rather than only "they differ".
pub fn first_difference(a: &str, b: &str) -> Option<String> {
    if a == b {
        return None;
    }
    let cut = |l: Option<&str>| -> String {
        l.map(|l| l.chars().take(400).collect())
            .unwrap_or_else(|| "(none)".into())
    };
    let (la, lb): (Vec<&str>, Vec<&str>) = (a.lines().collect(), b.lines().collect());
    let i = la.iter().zip(&lb).take_while(|(x, y)| x == y).count();
    Some(format!(
        "{} against {} lines; first difference at line {}:\n  {}\n  {}",
        la.len(),
        lb.len(),
        i + 1,
        cut(la.get(i).copied()),
        cut(lb.get(i).copied())
    ))
}

/// A TCP port on loopback that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}
