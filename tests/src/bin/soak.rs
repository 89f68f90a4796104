//! The soak (`scripts/soak`): many consecutive `nrb run`s with varying seeds, a third of them
//! with a random process of the stack SIGKILLed at a random moment, then pairs of runs at the
//! same time. After every run: the exit code fits what happened, the recording reads back,
//! nothing of the run is left in shared memory or in iceoryx2's runtime directory, and no process
//! is left running; over the soak, no process's peak memory grows from run to run; and two runs
//! at once give the same estimate and input streams as each gave alone. Prints a report and
//! exits 1 naming every failed check.
//!
//!     soak [--quick] [--runs N] [--paper-runs M] [--pairs P] [--seed S] [--nrb PATH] [--out DIR]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use nrb_nodes::playback;
use nrb_tests::{child_pid, leftovers, loop_streams, repo_root, shared_memory_paths};
use std::collections::BTreeSet;

const FIXTURE: &str = "tests/fixtures/plan_small.toml";
const PAPER: &str = "scenarios/unicycle.toml";
const ROLES: [&str; 5] = ["sim", "perception", "controller", "planner", "recorder"];
/// A run that has not ended by then is hung.
const HANG: Duration = Duration::from_secs(180);
/// A process's peak memory has grown if the median of the last fifth of the runs exceeds the
/// largest of the first fifth by more than this share (and 1 MB). The largest, because the
/// summary's figure is sampled every 250 ms and a short run's sample can miss its peak.
const GROWTH: f64 = 0.10;

#[derive(Debug)]
struct Options {
    runs: usize,
    paper_runs: usize,
    pairs: usize,
    seed: u64,
    nrb: PathBuf,
    out: PathBuf,
}

fn usage() -> ! {
    eprintln!(
        "usage: soak [--quick] [--runs N] [--paper-runs M] [--pairs P] [--seed S] [--nrb PATH] [--out DIR]"
    );
    std::process::exit(2)
}

fn options() -> Options {
    let exe = std::env::current_exe().unwrap_or_default();
    let mut o = Options {
        runs: 200,
        paper_runs: 20,
        pairs: 10,
        seed: 1,
        nrb: exe.with_file_name("nrb"),
        out: std::env::temp_dir().join(format!("nrb-soak-{}", std::process::id())),
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| usage());
        match a.as_str() {
            "--quick" => {
                o.runs = 24;
                o.paper_runs = 0;
                o.pairs = 2;
            }
            "--runs" => o.runs = value().parse().unwrap_or_else(|_| usage()),
            "--paper-runs" => o.paper_runs = value().parse().unwrap_or_else(|_| usage()),
            "--pairs" => o.pairs = value().parse().unwrap_or_else(|_| usage()),
            "--seed" => o.seed = value().parse().unwrap_or_else(|_| usage()),
            "--nrb" => o.nrb = PathBuf::from(value()),
            "--out" => o.out = PathBuf::from(value()),
            _ => usage(),
        }
    }
    o
}

/// SplitMix64: the soak's own choices (which run, which process, when), from `--seed`.
#[derive(Debug)]
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// What one run gave.
#[derive(Debug)]
struct Outcome {
    code: Option<i32>,
    stderr: String,
    secs: f64,
    /// The role SIGKILLed while it was alive, if the kill landed.
    killed: Option<&'static str>,
    /// Peak memory per role (MB), from the run's summary.
    memory: BTreeMap<String, f64>,
    /// The estimate and input streams, as recorded (their JSON keeps every bit).
    streams: Option<String>,
}

fn start(o: &Options, scenario: &str, seed: u64, dir: &Path) -> std::io::Result<Child> {
    let _ = std::fs::remove_dir_all(dir);
    Command::new(&o.nrb)
        .args(["run", scenario, "--seed", &seed.to_string(), "--out"])
        .arg(dir)
        .current_dir(repo_root())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
}

fn kill(pid: i32) -> bool {
    rustix::process::Pid::from_raw(pid)
        .is_some_and(|p| rustix::process::kill_process(p, rustix::process::Signal::KILL).is_ok())
}

/// Waits for the run (killing it if it hangs), then reads what it left.
fn finish(child: Child, started: Instant, killed: Option<&'static str>, dir: &Path) -> Outcome {
    let pid = child.id();
    let waiter = std::thread::spawn(move || child.wait_with_output());
    while !waiter.is_finished() && started.elapsed() < HANG {
        std::thread::sleep(Duration::from_millis(20));
    }
    if !waiter.is_finished() {
        kill(pid as i32);
    }
    let out = waiter.join().ok().and_then(Result::ok);
    let secs = started.elapsed().as_secs_f64();
    let (code, stderr) = out.map_or((None, "(no output)".to_string()), |o| {
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    });
    let memory = stderr
        .lines()
        .find_map(|l| l.strip_prefix("peak memory (MB):"))
        .map(|l| {
            l.split(',')
                .filter_map(|p| {
                    let (name, mb) = p.trim().split_once(' ')?;
                    Some((name.to_string(), mb.parse().ok()?))
                })
                .collect()
        })
        .unwrap_or_default();
    let streams = std::fs::read(dir.join("run.mcap"))
        .ok()
        .and_then(|b| playback::read(&b).ok())
        .map(|rec| loop_streams(&rec));
    Outcome {
        code,
        stderr,
        secs,
        killed,
        memory,
        streams,
    }
}

/// What appeared in shared memory since `before`.
fn new_paths(before: &BTreeSet<String>) -> Vec<String> {
    shared_memory_paths().difference(before).cloned().collect()
}

/// The checks every run must pass; each failure is a line naming the run.
fn check(label: &str, nrb_pid: u32, dir: &Path, r: &Outcome, failures: &mut Vec<String>) {
    let mut fail = |what: String| failures.push(format!("{label}: {what}"));
    let last = r.stderr.lines().last().unwrap_or("");
    match (r.killed, r.code) {
        (None, Some(0 | 1)) => {}
        (Some(role), Some(3)) => {
            let named = format!("process {role} failed: killed by SIGKILL");
            if !r.stderr.contains(&named) {
                fail(format!("exit 3 without naming {role}: {last}"));
            }
        }
        (k, c) => fail(format!("exit {c:?} after kill {k:?}: {last}")),
    }
    match std::fs::read(dir.join("run.mcap")) {
        // A kill at the start may stop the run before the recorder made its file; then the
        // summary says so.
        Err(_) if r.killed.is_some() && r.stderr.contains("recording:        none") => {}
        Err(e) => fail(format!("no recording: {e}")),
        Ok(bytes) => match playback::read(&bytes) {
            Err(e) => fail(format!("the recording does not read: {e:#}")),
            Ok(rec) => {
                // Only a recorder killed before it finished leaves the file without its end.
                if rec.truncated.is_some() && r.killed != Some("recorder") {
                    fail(format!(
                        "the recording is truncated ({:?}) though the recorder was not killed",
                        rec.truncated
                    ));
                }
            }
        },
    }
    let left = leftovers(&format!("run{nrb_pid}-"));
    if !left.is_empty() {
        fail(format!("left in shared memory: {left:?}"));
    }
    for role in ROLES {
        if let Some(p) = child_pid(nrb_pid, role) {
            fail(format!("{role} (pid {p}) still running"));
            kill(p);
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Runs `count` consecutive runs of `scenario`, a third of them with a kill; returns the
/// outcomes with their seeds.
fn series(
    o: &Options,
    rng: &mut Rng,
    scenario: &str,
    count: usize,
    failures: &mut Vec<String>,
) -> Vec<(u64, Outcome)> {
    let mut outcomes: Vec<(u64, Outcome)> = Vec::with_capacity(count);
    let name = Path::new(scenario)
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy().into_owned());
    for i in 0..count {
        let seed = o.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
        let dir = o.out.join(format!("{name}-{i}"));
        // The kill lands somewhere in a clean run's span so far.
        let clean: Vec<f64> = outcomes
            .iter()
            .filter(|(_, r)| r.killed.is_none() && r.code == Some(0))
            .map(|(_, r)| r.secs)
            .collect();
        let plan_kill = i % 3 == 2 && !clean.is_empty();
        let role = ROLES[rng.below(ROLES.len())];
        let span = if clean.is_empty() { 0.0 } else { median(clean) };
        let at = Duration::from_secs_f64(span * (0.05 + 0.9 * rng.unit()));
        let before = shared_memory_paths();
        let started = Instant::now();
        let child = match start(o, scenario, seed, &dir) {
            Ok(c) => c,
            Err(e) => {
                failures.push(format!("{name} run {i}: cannot start nrb: {e}"));
                continue;
            }
        };
        let pid = child.id();
        let mut killed = None;
        if plan_kill {
            std::thread::sleep(at.saturating_sub(started.elapsed()));
            if let Some(p) = child_pid(pid, role)
                && kill(p)
            {
                killed = Some(role);
            }
        }
        let r = finish(child, started, killed, &dir);
        let label = format!("{name} run {i} (seed {seed})");
        check(&label, pid, &dir, &r, failures);
        let left = new_paths(&before);
        if !left.is_empty() {
            failures.push(format!("{label}: left behind: {left:?}"));
        }
        eprintln!(
            "{name} run {i:>3}: seed {seed}, {}exit {:?}, {:.2} s",
            match (plan_kill, killed) {
                (true, Some(k)) => format!("SIGKILL {k} at {:.2} s, ", at.as_secs_f64()),
                (true, None) => format!(
                    "SIGKILL {role} missed (gone at {:.2} s), ",
                    at.as_secs_f64()
                ),
                _ => String::new(),
            },
            r.code,
            r.secs
        );
        // Kept for a look once any check has failed.
        if failures.is_empty() {
            let _ = std::fs::remove_dir_all(&dir);
        }
        outcomes.push((seed, r));
    }
    outcomes
}

/// Per role: the largest peak memory of the first fifth of the runs without a kill, and the
/// median of the last fifth.
fn memory_trend(outcomes: &[(u64, Outcome)]) -> BTreeMap<String, (f64, f64, usize)> {
    let clean: Vec<&Outcome> = outcomes
        .iter()
        .map(|(_, r)| r)
        .filter(|r| r.killed.is_none() && !r.memory.is_empty())
        .collect();
    let fifth = (clean.len() / 5).max(1);
    let mut trend = BTreeMap::new();
    for role in ROLES {
        let series: Vec<f64> = clean
            .iter()
            .filter_map(|r| r.memory.get(role).copied())
            .collect();
        if series.len() < 2 {
            continue;
        }
        let first = series[..fifth.min(series.len())]
            .iter()
            .copied()
            .fold(f64::NAN, f64::max);
        let last = median(series[series.len() - fifth.min(series.len())..].to_vec());
        trend.insert(role.to_string(), (first, last, series.len()));
    }
    trend
}

fn main() -> ExitCode {
    let o = options();
    if !o.nrb.exists() {
        eprintln!(
            "soak: {} does not exist (build it: cargo build --release)",
            o.nrb.display()
        );
        return ExitCode::from(2);
    }
    let mut rng = Rng(o.seed);
    let mut failures = Vec::new();
    let t0 = Instant::now();
    let fixture = series(&o, &mut rng, FIXTURE, o.runs, &mut failures);
    let paper = series(&o, &mut rng, PAPER, o.paper_runs, &mut failures);

    // Two runs at once, each of a seed already run alone without a kill: the same streams.
    let alone: Vec<&(u64, Outcome)> = fixture
        .iter()
        .filter(|(_, r)| r.killed.is_none() && r.code == Some(0) && r.streams.is_some())
        .collect();
    let mut pairs_done = 0;
    for k in 0..o.pairs {
        if alone.len() < 2 {
            failures.push("pairs: fewer than two clean runs to compare with".into());
            break;
        }
        let a = alone[rng.below(alone.len())];
        let b = loop {
            let b = alone[rng.below(alone.len())];
            if b.0 != a.0 {
                break b;
            }
        };
        let dirs = [
            o.out.join(format!("pair-{k}-a")),
            o.out.join(format!("pair-{k}-b")),
        ];
        let before = shared_memory_paths();
        let started = Instant::now();
        let children: Vec<_> = [a.0, b.0]
            .iter()
            .zip(&dirs)
            .map(|(seed, d)| start(&o, FIXTURE, *seed, d))
            .collect();
        for ((child, dir), (seed, solo)) in children.into_iter().zip(&dirs).zip([a, b]) {
            let label = format!("pair {k} (seed {seed})");
            let Ok(child) = child else {
                failures.push(format!("{label}: cannot start nrb"));
                continue;
            };
            let pid = child.id();
            let r = finish(child, started, None, dir);
            check(&label, pid, dir, &r, &mut failures);
            if r.streams != solo.streams {
                let (mine, theirs) = (dir.join("streams.txt"), dir.join("streams-alone.txt"));
                let _ = std::fs::write(&mine, r.streams.as_deref().unwrap_or(""));
                let _ = std::fs::write(&theirs, solo.streams.as_deref().unwrap_or(""));
                failures.push(format!(
                    "{label}: the estimate/input streams differ from the same seed run alone \
                     (both in {})",
                    dir.display()
                ));
            }
        }
        let left = new_paths(&before);
        if !left.is_empty() {
            failures.push(format!("pair {k}: left behind: {left:?}"));
        }
        pairs_done += 1;
    }

    // The report.
    let kills = |v: &[(u64, Outcome)]| v.iter().filter(|(_, r)| r.killed.is_some()).count();
    let by_code = |v: &[(u64, Outcome)]| {
        let mut m: BTreeMap<String, usize> = BTreeMap::new();
        for (_, r) in v {
            *m.entry(r.code.map_or("none".into(), |c| c.to_string()))
                .or_default() += 1;
        }
        m
    };
    println!(
        "# soak: seed {}, {:.0} s",
        o.seed,
        t0.elapsed().as_secs_f64()
    );
    for (name, v) in [("fixture", &fixture), ("paper", &paper)] {
        if v.is_empty() {
            continue;
        }
        let mut secs: Vec<f64> = v.iter().map(|(_, r)| r.secs).collect();
        secs.sort_by(f64::total_cmp);
        println!(
            "{name}: {} runs, {} SIGKILLs landed, exits {:?}, wall time per run median {:.2} s, max {:.2} s",
            v.len(),
            kills(v),
            by_code(v),
            median(secs.clone()),
            secs.last().copied().unwrap_or(0.0)
        );
        let killed: BTreeMap<&str, usize> =
            v.iter()
                .filter_map(|(_, r)| r.killed)
                .fold(BTreeMap::new(), |mut m, k| {
                    *m.entry(k).or_default() += 1;
                    m
                });
        println!("  killed: {killed:?}");
        for (role, (first, last, n)) in memory_trend(v) {
            let grown = last > first * (1.0 + GROWTH) + 1.0;
            println!(
                "  peak memory {role:<10} first fifth at most {first:6.1} MB, last fifth median {last:6.1} MB, over {n} runs{}",
                if grown { "  GROWN" } else { "" }
            );
            if grown {
                failures.push(format!(
                    "{name}: {role}'s peak memory grew from {first:.1} MB to {last:.1} MB"
                ));
            }
        }
    }
    println!("pairs at the same time: {pairs_done}, each compared with its seed run alone");
    if failures.is_empty() {
        println!("all checks passed; no run left anything in /dev/shm or /tmp/iceoryx2");
        let _ = std::fs::remove_dir_all(&o.out);
        ExitCode::SUCCESS
    } else {
        println!("{} failed checks:", failures.len());
        for f in &failures {
            println!("  {f}");
        }
        println!("run directories kept under {}", o.out.display());
        ExitCode::from(1)
    }
}
