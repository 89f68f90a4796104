//! `nrb run` end to end, as a user runs it: the mission reaches the goal and exits 0; the
//! recording holds every message of every topic (counts agree with the lockstep protocol and
//! with the recorder's own tally), in JSON that satisfies each channel's JSON schema; a broken
//! scenario exits 2 before any process starts; SIGKILL of each process in turn makes `nrb` exit 3
//! naming it, with a readable recording and nothing left in shared memory; the zenoh bridge
//! streams estimates to a subscriber (and to `nrb monitor`) while the run goes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nrb_nodes::playback::{self, Recorded};
use nrb_tests::{child_pid, free_port, leftovers, nrb, nrb_binary, nrb_ok, repo_root};
use serde_json::Value;

const FIXTURE: &str = "tests/fixtures/plan_small.toml";

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nrb-run-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn read(dir: &Path) -> Recorded {
    let bytes = std::fs::read(dir.join("run.mcap")).expect("the recording exists");
    playback::read(&bytes).expect("the recording is MCAP")
}

/// The message is valid against its channel's JSON Schema (a real validator, draft 2020-12), and
/// decodes through its topic's type.
fn check_schema(m: &playback::Message, validators: &mut BTreeMap<String, jsonschema::Validator>) {
    let v = validators.entry(m.topic.clone()).or_insert_with(|| {
        let schema: Value = serde_json::from_str(&m.schema_data).expect("schema is JSON");
        jsonschema::validator_for(&schema)
            .unwrap_or_else(|e| panic!("{}: the schema does not compile: {e}", m.topic))
    });
    let errors: Vec<String> = v.iter_errors(&m.json).map(|e| e.to_string()).collect();
    assert!(
        errors.is_empty(),
        "{} at {}: {errors:?}\n{}",
        m.topic,
        m.log_time,
        m.json
    );
    if let Some(decoded) = nrb_bus::Message::decode(&m.topic, &m.json) {
        decoded.unwrap_or_else(|e| panic!("{}: {e}", m.topic));
    }
}

#[test]
fn a_run_reaches_the_goal_and_records_every_message() {
    let dir = out_dir("ok");
    let out = nrb(&["run", FIXTURE, "--out", dir.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(
        stderr.contains("outcome:          goal reached"),
        "{stderr}"
    );
    assert!(stderr.contains("min clearance:"), "{stderr}");
    // Standard error is a pipe here: the live line is written as plain lines (every 5 s and at
    // the end), without carriage returns or escape codes.
    assert!(!stderr.contains(['\r', '\x1b']), "{stderr:?}");
    assert!(stderr.lines().any(|l| l.starts_with("step ")), "{stderr}");

    let rec = read(&dir);
    assert!(
        rec.truncated.is_none(),
        "complete file: {:?}",
        rec.truncated
    );
    let counts = rec.counts();
    for topic in [
        "/scenario",
        "/sim/truth",
        "/sim/measurement",
        "/sim/event",
        "/perception/estimate",
        "/controller/input",
        "/planner/trajectory",
        "/planner/tree",
        "/planner/progress",
        "/heartbeat",
        "/foxglove/scene",
    ] {
        assert!(
            counts.get(topic).copied().unwrap_or(0) > 0,
            "{topic} missing: {counts:?}"
        );
    }
    // The lockstep protocol fixes the counts: N steps give N truths, inputs and events, and
    // N + 1 measurements and estimates (the last ones are the end markers).
    let steps = counts["/sim/truth"];
    assert_eq!(counts["/controller/input"], steps);
    assert_eq!(counts["/sim/event"], steps);
    assert_eq!(counts["/sim/measurement"], steps + 1);
    assert_eq!(counts["/perception/estimate"], steps + 1);
    assert_eq!(counts["/scenario"], 1);
    // The recorder's own tally, written at the end, agrees with what the file holds.
    let tally = &rec.metadata["counts"];
    for (topic, n) in &counts {
        assert_eq!(tally[topic], n.to_string(), "{topic}");
    }
    assert_eq!(tally["ended"], "complete");
    // Steps in order, and the run ended at the goal.
    for (k, m) in rec
        .on("/perception/estimate")
        .take(steps as usize)
        .enumerate()
    {
        assert_eq!(m.json["t"], k as u64);
        let n = m.json["mean"].as_array().unwrap().len();
        assert_eq!(m.json["covariance"].as_array().unwrap().len(), n);
    }
    let last = rec.on("/sim/event").last().unwrap();
    assert_eq!(last.json["kind"], "goal_reached");
    let mut validators = BTreeMap::new();
    for m in &rec.messages {
        assert_eq!(m.encoding, "json/jsonschema", "{}", m.topic);
        if m.topic != "/foxglove/scene" {
            check_schema(m, &mut validators);
        }
    }
    // The validator is not vacuous: a message with a field of the wrong type fails it.
    let estimate = rec.on("/perception/estimate").next().unwrap();
    let mut broken = estimate.json.clone();
    broken["mean"] = Value::from("not numbers");
    assert!(!validators["/perception/estimate"].is_valid(&broken));
    let scene = rec.on("/foxglove/scene").next().unwrap();
    assert_eq!(scene.schema, "foxglove.SceneUpdate");
    assert!(scene.json["entities"].as_array().unwrap().len() >= 3);
    // Metadata: the resolved scenario and the seed.
    assert_eq!(rec.metadata["run"]["seed"], "1");
    assert!(rec.metadata["scenario"]["toml"].contains("plan-small"));
    let run_id = rec.metadata["run"]["run_id"].clone();
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));

    // `nrb inspect` reads it back.
    let inspect = nrb_ok(&["inspect", dir.join("run.mcap").to_str().unwrap(), "--json"]);
    let doc: Value = serde_json::from_slice(&inspect.stdout).unwrap();
    assert_eq!(doc["truncated"], false);
    assert_eq!(doc["messages"], rec.messages.len());
    // A copy cut in the middle reads up to its last complete chunk and says it is truncated.
    let bytes = std::fs::read(dir.join("run.mcap")).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let inspect = nrb_ok(&["inspect", cut.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&inspect.stdout);
    assert!(text.contains("TRUNCATED"), "{text}");
    let partial = playback::read(&std::fs::read(&cut).unwrap()).unwrap();
    assert!(partial.truncated.is_some());
    assert!(partial.messages.len() < rec.messages.len());
    // The shipped Foxglove layout plots fields that the recording has.
    let layout: Value = serde_json::from_str(
        &std::fs::read_to_string(repo_root().join("docs/foxglove-layout.json")).unwrap(),
    )
    .unwrap();
    let mut plotted = 0;
    for panel in layout["configById"].as_object().unwrap().values() {
        for path in panel["paths"].as_array().into_iter().flatten() {
            let value = path["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            let name = field.split('[').next().unwrap();
            let m = rec
                .on(topic)
                .next()
                .unwrap_or_else(|| panic!("layout: no {topic}"));
            assert!(m.json.get(name).is_some(), "layout: {topic} has no {name}");
            plotted += 1;
        }
    }
    assert!(plotted >= 6);
    // And `nrb plot` draws it.
    let png = dir.join("run.png");
    let plot = nrb(&[
        "plot",
        dir.join("run.mcap").to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert_eq!(
        plot.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&plot.stderr)
    );
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_scenario_exits_2_before_any_process_starts() {
    let dir = out_dir("bad");
    let out = nrb(&[
        "run",
        "tests/fixtures/invalid/alpha_out_of_range.toml",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("alpha") || stderr.contains("risk"),
        "{stderr}"
    );
    assert!(!dir.exists(), "nothing may be started or written");
}

#[test]
fn the_zenoh_bridge_streams_estimates_while_the_run_goes() {
    use std::io::BufRead;
    use zenoh::Wait;
    let dir = out_dir("zenoh");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut child = Command::new(nrb_binary())
        .args([
            "run",
            FIXTURE,
            "--realtime",
            "--quiet",
            "--zenoh",
            &endpoint,
            "--out",
        ])
        .arg(&dir)
        .current_dir(repo_root())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let session = zenoh::open(nrb_nodes::bridge::config(None, Some(&endpoint)).unwrap())
        .wait()
        .unwrap();
    let estimates = session
        .declare_subscriber("nrb/latest/perception/estimate")
        .wait()
        .unwrap();
    let mut steps = Vec::new();
    let started = Instant::now();
    while steps.len() < 5 && started.elapsed() < Duration::from_secs(90) {
        if let Ok(Some(sample)) = estimates.recv_timeout(Duration::from_millis(500)) {
            let v: Value =
                serde_json::from_str(&sample.payload().try_to_string().unwrap()).unwrap();
            assert_eq!(v["mean"].as_array().unwrap().len(), 5, "{v}");
            steps.push(v["t"].as_u64().unwrap());
        }
    }
    assert!(steps.len() >= 5, "estimates over zenoh: {steps:?}");
    assert!(
        steps.windows(2).all(|w| w[1] == w[0] + 1),
        "in order: {steps:?}"
    );
    let replies = session.get("nrb/latest/status").wait().unwrap();
    let reply = replies
        .recv_timeout(Duration::from_secs(5))
        .unwrap()
        .unwrap();
    let status: Value =
        serde_json::from_str(&reply.result().unwrap().payload().try_to_string().unwrap()).unwrap();
    assert_eq!(status["state"], "running", "{status}");
    assert_eq!(status["drops"], 0, "{status}");
    let run_id = status["run_id"].as_str().unwrap().to_string();
    // The run's own key carries the same stream.
    let own = session
        .declare_subscriber(format!("nrb/{run_id}/perception/estimate"))
        .wait()
        .unwrap();
    assert!(own.recv_timeout(Duration::from_secs(10)).unwrap().is_some());
    // `nrb monitor` sees it from another process.
    let mut monitor = Command::new(nrb_binary())
        .args([
            "monitor",
            "--json",
            "--idle-timeout",
            "10",
            "--connect",
            &endpoint,
        ])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(monitor.stdout.take().unwrap()).lines();
    let seen = lines
        .by_ref()
        .take(200)
        .map_while(Result::ok)
        .any(|l| l.contains("nrb/latest/perception/estimate"));
    let _ = monitor.kill();
    let _ = monitor.wait();
    assert!(seen, "nrb monitor received no estimate");
    rustix::process::kill_process(
        rustix::process::Pid::from_raw(child.id() as i32).unwrap(),
        rustix::process::Signal::TERM,
    )
    .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let rec = read(&dir);
    assert_eq!(rec.metadata["run"]["run_id"], run_id);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Starts a paced run (the fixture's mission then lasts ~50 s, long enough to act mid-run)
/// and returns once the loop is stepping: estimates in the (flushed) recording.
// The caller waits for the returned child; the lint cannot see through the return.
#[allow(clippy::zombie_processes)]
fn start_paced(dir: &Path, extra: &[&str]) -> std::process::Child {
    let mut child = Command::new(nrb_binary())
        .args(["run", FIXTURE, "--realtime", "--quiet", "--out"])
        .arg(dir)
        .args(extra)
        .current_dir(repo_root())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    loop {
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the run never started stepping");
        }
        std::thread::sleep(Duration::from_millis(100));
        if let Ok(bytes) = std::fs::read(dir.join("run.mcap"))
            && let Ok(rec) = playback::read(&bytes)
            && rec.on("/perception/estimate").count() >= 3
        {
            return child;
        }
    }
}

#[test]
fn sigterm_stops_everything_with_the_recording_finished() {
    let dir = out_dir("term");
    let child = start_paced(&dir, &[]);
    let nrb_pid = child.id();
    rustix::process::kill_process(
        rustix::process::Pid::from_raw(nrb_pid as i32).unwrap(),
        rustix::process::Signal::TERM,
    )
    .unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    for r in ["sim", "perception", "controller", "planner", "recorder"] {
        assert!(child_pid(nrb_pid, r).is_none(), "{r} left running");
    }
    let rec = read(&dir);
    assert!(rec.truncated.is_none(), "{:?}", rec.truncated);
    assert_eq!(rec.metadata["counts"]["ended"], "stopped");
    let run_id = rec.metadata["run"]["run_id"].clone();
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
    let _ = std::fs::remove_dir_all(&dir);
}

fn kill_during_run(role: &str) {
    let dir = out_dir(&format!("kill-{role}"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let child = start_paced(&dir, &["--zenoh", &endpoint]);
    let pid = child_pid(child.id(), role).unwrap_or_else(|| panic!("no {role} process"));
    rustix::process::kill_process(
        rustix::process::Pid::from_raw(pid).unwrap(),
        rustix::process::Signal::KILL,
    )
    .unwrap();
    let killed = Instant::now();
    let nrb_pid = child.id();
    let out = child.wait_with_output().unwrap();
    let stopped = killed.elapsed();
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!(
        "SIGKILL {role}: nrb exited {} after {stopped:?}",
        out.status
    );
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains(&format!("process {role} failed: killed by SIGKILL")),
        "{stderr}"
    );
    for r in [
        "sim",
        "perception",
        "controller",
        "planner",
        "recorder",
        "bridge",
    ] {
        assert!(child_pid(nrb_pid, r).is_none(), "{r} left running");
    }
    let rec = read(&dir);
    assert!(rec.on("/perception/estimate").count() >= 3);
    if role == "recorder" {
        let inspect = nrb_ok(&["inspect", dir.join("run.mcap").to_str().unwrap(), "--json"]);
        let doc: Value = serde_json::from_slice(&inspect.stdout).unwrap();
        assert_eq!(doc["truncated"], true, "a killed recorder leaves no footer");
        assert!(doc["messages"].as_u64().unwrap() > 0);
    } else {
        let log = std::fs::read_to_string(dir.join("logs/recorder.log")).unwrap_or_default();
        assert!(rec.truncated.is_none(), "{role}: {:?} {log}", rec.truncated);
        let counts = rec
            .metadata
            .get("counts")
            .unwrap_or_else(|| panic!("{role}: {log}"));
        let ended = &counts["ended"];
        assert!(
            ended == "stopped" || ended == "peers_gone",
            "{role}: {ended}"
        );
    }
    let run_id = rec.metadata["run"]["run_id"].clone();
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigkill_of_each_process_exits_3_naming_it() {
    for role in [
        "sim",
        "perception",
        "controller",
        "planner",
        "recorder",
        "bridge",
    ] {
        kill_during_run(role);
    }
}
