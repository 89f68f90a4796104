//! The Foxglove WebSocket server through the protocol's own client (`@foxglove/ws-protocol`, run
//! with node from `tests/foxglove-client/`, which `scripts/test` installs): `nrb run --foxglove`
//! advertises every channel of the recording with its schema, streams the estimates in step
//! order, refuses a client's publishing and parameters, and a stalled client (connected, never
//! reading) changes nothing in the run but its own losses, which the summary reports; `nrb play`
//! serves a recording on its clock with seeking and looping. The loop rates with and without the
//! stalled client are printed for docs/reliability.md, not compared: a test holds no wall-clock
//! threshold.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use nrb_nodes::playback;
use nrb_tests::{first_difference, free_port, loop_streams, nrb_binary, nrb_run, repo_root};
use serde_json::Value;

const FIXTURE: &str = "tests/fixtures/plan_small.toml";

fn client_dir() -> PathBuf {
    let d = repo_root().join("tests/foxglove-client");
    assert!(
        d.join("node_modules/@foxglove/ws-protocol").is_dir(),
        "the protocol client is not installed: run `npm ci --prefix tests/foxglove-client` \
         (scripts/test does)"
    );
    d
}

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nrb-foxglove-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn client(url: &str, args: &[&str]) -> Child {
    Command::new("node")
        .arg("client.mjs")
        .arg(url)
        .args(args)
        .current_dir(client_dir())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("node runs (the test needs Node.js)")
}

/// The client's JSON lines.
fn events(child: Child) -> Vec<Value> {
    let out = child.wait_with_output().unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn of<'a>(events: &'a [Value], kind: &'a str) -> impl Iterator<Item = &'a Value> + 'a {
    events.iter().filter(move |e| e["event"] == kind)
}

/// The estimates' steps the client got, in the order it got them (the end marker as `u64::MAX`).
fn steps(events: &[Value]) -> Vec<u64> {
    of(events, "message")
        .filter(|e| e["topic"] == "/perception/estimate")
        .map(|e| {
            let t = e["t"].as_f64().expect("an estimate has a step");
            if t > 1e19 { u64::MAX } else { t as u64 }
        })
        .collect()
}

/// Waits for a line of `file` that `parse` accepts.
fn wait_for_line<T>(file: &Path, parse: impl Fn(&str) -> Option<T>, child: &mut Child) -> T {
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(60) {
        if let Ok(text) = std::fs::read_to_string(file)
            && let Some(v) = text.lines().find_map(&parse)
        {
            return v;
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!(
                "ended ({st}) before its line: {:?}",
                std::fs::read_to_string(file)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("no line in {} within a minute", file.display());
}

fn start_run(dir: &Path, extra: &[&str]) -> Child {
    // A plan of a few seconds: time for the client to connect before the loop.
    let args = [
        &["--foxglove", "127.0.0.1:0", "--iterations", "1000"],
        extra,
    ]
    .concat();
    nrb_run(FIXTURE, &args, dir).spawn().unwrap()
}

fn summary_value<'a>(stderr: &'a str, key: &str) -> Option<&'a str> {
    stderr
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .map(str::trim)
}

/// The advertised channels as (topic, encoding, schema name, schema encoding, schema).
fn advertised(events: &[Value]) -> BTreeMap<String, [String; 4]> {
    let mut out = BTreeMap::new();
    for a in of(events, "advertise") {
        for c in a["channels"].as_array().unwrap() {
            let s = |k: &str| c[k].as_str().unwrap_or_default().to_string();
            out.insert(
                s("topic"),
                [
                    s("encoding"),
                    s("schemaName"),
                    s("schemaEncoding"),
                    s("schema"),
                ],
            );
        }
    }
    out
}

fn same_channels(got: &BTreeMap<String, [String; 4]>, want: &BTreeMap<String, [String; 4]>) {
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (topic, c) in want {
        assert_eq!(&got[topic], c, "{topic}");
    }
}

/// The recording's channels in the same form.
fn recorded_channels(file: &Path) -> BTreeMap<String, [String; 4]> {
    let raw = playback::read_raw(&std::fs::read(file).unwrap()).unwrap();
    assert!(raw.truncated.is_none(), "{:?}", raw.truncated);
    raw.channels
        .into_iter()
        .map(|c| {
            (
                c.topic,
                [
                    c.encoding,
                    c.schema_name,
                    c.schema_encoding,
                    String::from_utf8(c.schema).unwrap(),
                ],
            )
        })
        .collect()
}

/// What `docs/foxglove-layout.json` reads: (topic, plotted field) for each plot path, and
/// (topic, None) for the topics its 3D and raw-message panels show.
fn layout_uses() -> Vec<(String, Option<String>)> {
    let layout: Value = serde_json::from_str(
        &std::fs::read_to_string(repo_root().join("docs/foxglove-layout.json")).unwrap(),
    )
    .unwrap();
    let mut uses = Vec::new();
    for panel in layout["configById"].as_object().unwrap().values() {
        for path in panel["paths"].as_array().into_iter().flatten() {
            let (topic, field) = path["value"].as_str().unwrap().split_once('.').unwrap();
            let name = field.split('[').next().unwrap();
            uses.push((topic.to_string(), Some(name.to_string())));
        }
        for topic in panel["topics"]
            .as_object()
            .into_iter()
            .flat_map(|t| t.keys())
        {
            uses.push((topic.clone(), None));
        }
        if let Some(topic) = panel["topicPath"].as_str() {
            uses.push((topic.to_string(), None));
        }
    }
    assert!(uses.len() >= 8, "{uses:?}");
    uses
}

#[test]
fn a_live_run_is_served_to_the_protocol_client_and_a_stalled_client_costs_it_nothing() {
    // A client that reads everything, and tries to publish and to set a parameter.
    let dir = out_dir("live");
    let mut run = start_run(&dir, &[]);
    let url = wait_for_line(
        &dir.join("logs/foxglove.log"),
        |l| nrb_nodes::foxglove::parse_serving(l).map(|a| format!("ws://{a}")),
        &mut run,
    );
    // It leaves once it has the end of the run (the server waits for that, up to LINGER).
    let reader = client(
        &url,
        &["--exit-after-ends", "1", "--exit-on-close", "--try-publish"],
    );
    let out = run.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let ev = events(reader);

    // Read-only: no capability at all, and both requests refused.
    let info = of(&ev, "serverInfo").next().expect("serverInfo");
    assert_eq!(info["capabilities"], serde_json::json!([]), "{info}");
    let refusals: Vec<&str> = of(&ev, "status")
        .filter(|s| s["level"] == 2)
        .filter_map(|s| s["message"].as_str())
        .collect();
    assert!(
        refusals.iter().any(|m| m.contains("clientPublish"))
            && refusals.iter().any(|m| m.contains("parameters")),
        "{refusals:?}"
    );

    // Every channel of the recording, with its encoding and schema, and nothing else.
    let file = dir.join("run.mcap");
    let recorded = recorded_channels(&file);
    same_channels(&advertised(&ev), &recorded);
    assert!(recorded.contains_key("/foxglove/scene"));
    let ours: std::collections::BTreeSet<&str> = nrb_nodes::recorder::channels()
        .iter()
        .map(|c| c.topic)
        .collect();
    assert_eq!(
        recorded
            .keys()
            .map(String::as_str)
            .collect::<std::collections::BTreeSet<_>>(),
        ours
    );

    // The estimates in step order, ending with the end marker; either every one the recording
    // has from the first the client got (it connected after the estimate of step 0) or the
    // summary says the client fell behind.
    let got = steps(&ev);
    assert!(got.windows(2).all(|w| w[0] < w[1]), "{got:?}");
    assert_eq!(
        got.last(),
        Some(&u64::MAX),
        "{got:?}; the client's last events: {:?}",
        &ev[ev.len().saturating_sub(4)..]
    );
    let rec = playback::read(&std::fs::read(&file).unwrap()).unwrap();
    let recorded_steps: Vec<u64> = rec
        .on("/perception/estimate")
        .map(|m| m.json["t"].as_u64().unwrap())
        .collect();
    assert!(got.iter().all(|t| recorded_steps.contains(t)));
    let from = recorded_steps.iter().position(|t| *t == got[0]).unwrap();
    let line = summary_value(&stderr, "foxglove:").unwrap_or_else(|| panic!("{stderr}"));
    assert!(
        got == recorded_steps[from..] || line.contains("fell behind"),
        "{} of {} estimates from step {}, and the summary: {line}",
        got.len(),
        recorded_steps.len() - from,
        got[0]
    );
    // The scene was drawn: the world (sent again to this late subscriber), the plan, the robot.
    let scene_ids: Vec<String> = of(&ev, "message")
        .filter(|e| e["topic"] == "/foxglove/scene")
        .flat_map(|e| e["ids"].as_array().cloned().unwrap_or_default())
        .filter_map(|i| i.as_str().map(String::from))
        .collect();
    for id in ["world", "goal", "obstacles", "tree", "path", "robot"] {
        assert!(
            scene_ids.iter().any(|i| i == id),
            "no {id} in {scene_ids:?}"
        );
    }
    assert!(of(&ev, "message").any(|e| e["topic"] == "/scenario"));
    // The shipped layout works unchanged on the live server: every topic it shows is advertised,
    // and every field it plots is in the messages this client got.
    let advertised_topics = advertised(&ev);
    for (topic, field) in layout_uses() {
        assert!(
            advertised_topics.contains_key(&topic),
            "layout: {topic} not advertised"
        );
        if let Some(field) = field {
            let has = of(&ev, "message")
                .filter(|e| e["topic"] == topic.as_str())
                .any(|e| {
                    e["keys"]
                        .as_array()
                        .is_some_and(|k| k.contains(&field.clone().into()))
                });
            assert!(has, "layout: no {topic} with {field} reached the client");
        }
    }

    // A client that subscribes to everything and never reads, with a backlog of 8 messages so
    // that it is surely left behind whatever the kernel buffers. The run must end all the same
    // (that the server's stop returns with such a client is nodes' foxglove unit test).
    let stalled_dir = out_dir("stalled");
    let mut run = start_run(&stalled_dir, &["--foxglove-backlog", "8"]);
    let url = wait_for_line(
        &stalled_dir.join("logs/foxglove.log"),
        |l| nrb_nodes::foxglove::parse_serving(l).map(|a| format!("ws://{a}")),
        &mut run,
    );
    let mut stalled = client(&url, &["--stall"]);
    let deadline = Instant::now() + Duration::from_secs(120);
    while run.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = run.kill();
            let _ = stalled.kill();
            panic!("the run did not end with a stalled Foxglove client connected");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = run.wait_with_output().unwrap();
    let stalled_stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(0), "{stalled_stderr}");
    let _ = stalled.kill();
    let ev = events(stalled);
    assert!(of(&ev, "stalled").next().is_some(), "{ev:?}");
    let line =
        summary_value(&stalled_stderr, "foxglove:").unwrap_or_else(|| panic!("{stalled_stderr}"));
    assert!(
        line.contains("fell behind"),
        "{line}; the stalled client's first events: {:?}",
        &ev[..ev.len().min(6)]
    );

    // Nothing else changed: the same loop streams and counts as the run with the reading client.
    let rec_stalled =
        playback::read(&std::fs::read(stalled_dir.join("run.mcap")).unwrap()).unwrap();
    assert!(rec_stalled.truncated.is_none());
    if let Some(d) = first_difference(&loop_streams(&rec), &loop_streams(&rec_stalled)) {
        // Kept for a look: the two recordings whose loops differ.
        panic!(
            "the streams differ ({} and {} kept): {d}",
            dir.display(),
            stalled_dir.display()
        );
    }
    eprintln!(
        "loop with a reading client: {}; with a stalled one: {}; foxglove: {line}",
        summary_value(&stderr, "loop:").unwrap_or("?"),
        summary_value(&stalled_stderr, "loop:").unwrap_or("?")
    );

    play_serves_the_recording(&file);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&stalled_dir);
}

/// `nrb play FILE --foxglove 127.0.0.1:PORT EXTRA`, once it has said that it serves: the process,
/// and every later line of its standard error as it comes (ending when the process does).
fn start_play(file: &Path, port: u16, extra: &[&str]) -> (Child, mpsc::Receiver<String>) {
    let mut child = Command::new(nrb_binary())
        .arg("play")
        .arg(file)
        .args(["--foxglove", &format!("127.0.0.1:{port}")])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let first = rx.recv().unwrap_or_default();
    assert!(first.starts_with("nrb play: serving"), "{first}");
    (child, rx)
}

/// What a client with `client_args` saw of `nrb play FILE PLAY_ARGS` (it gives up after two
/// minutes).
fn played(file: &Path, play_args: &[&str], client_args: &[&str]) -> Vec<Value> {
    let port = free_port();
    let (mut play, _) = start_play(file, port, play_args);
    let args = [client_args, &["--duration-ms", "120000"]].concat();
    let ev = events(client(&format!("ws://127.0.0.1:{port}"), &args));
    let _ = play.kill();
    let _ = play.wait();
    ev
}

/// `nrb play` of a live run's recording: the same channels, time and playback control
/// advertised, messages in log-time order, a seek back from the end that plays the run again
/// (with the scenario sent again), and `--loop`.
fn play_serves_the_recording(file: &Path) {
    let ev = played(
        file,
        &["--rate", "20"],
        // Not every channel: at 20× a fast loop's steps come in a burst, and a client that
        // subscribes to all of them may be left behind (what the stalled client below shows).
        &[
            "--subscribe",
            "/perception/estimate,/scenario",
            "--seek-at-end",
            "--seek-speed",
            "20",
            "--exit-after-ends",
            "2",
        ],
    );

    let info = of(&ev, "serverInfo").next().expect("serverInfo");
    let caps: Vec<&str> = info["capabilities"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        caps.contains(&"time") && caps.contains(&"playbackControl"),
        "{caps:?}"
    );
    assert!(!caps.contains(&"clientPublish") && !caps.contains(&"parameters"));
    same_channels(&advertised(&ev), &recorded_channels(file));
    // The timeline a Foxglove app shows starts at the recording's first message: the client
    // seeks there (it may have connected after the first steps were played).
    let rec = playback::read(&std::fs::read(file).unwrap()).unwrap();
    let first = rec.messages.iter().map(|m| m.log_time).min().unwrap();
    assert_eq!(info["dataStart"], first.to_string(), "{info}");

    // Before the seek, log times never go back (what is sent again to a late subscriber is
    // stamped with the playback time), and neither does the server's time. The seek's own
    // messages may reach the client before the server's answer to it (the SDK sends data and
    // control on two queues), so "before" ends where the client asked.
    assert!(
        ev.iter()
            .any(|e| e["event"] == "playbackState" && e["didSeek"] == true),
        "the server answered the seek"
    );
    let seek_at = ev
        .iter()
        .position(|e| e["event"] == "seekSent")
        .expect("the client asked for a seek");
    let before: Vec<u64> = ev[..seek_at]
        .iter()
        .filter(|e| e["event"] == "message")
        .map(|e| e["logTime"].as_str().unwrap().parse().unwrap())
        .collect();
    assert!(before.windows(2).all(|w| w[0] <= w[1]));
    let times: Vec<u64> = of(&ev[..seek_at], "time")
        .map(|e| e["timestamp"].as_str().unwrap().parse().unwrap())
        .collect();
    assert!(!times.is_empty() && times.windows(2).all(|w| w[0] <= w[1]));
    // After it: the scenario again (latched), and the run from its first step to its end.
    let after = &ev[seek_at..];
    assert!(of(after, "message").any(|e| e["topic"] == "/scenario"));
    let s = steps(after);
    let restart = s.iter().position(|&t| t == 1).unwrap_or_else(|| {
        let states: Vec<&Value> = of(&ev, "playbackState").collect();
        panic!(
            "the run again from step 1: the steps after the seek {:?}, playback states {states:?}",
            &s[..s.len().min(40)]
        )
    });
    assert!(s[restart..].windows(2).all(|w| w[0] < w[1]), "{s:?}");
    assert_eq!(s.last(), Some(&u64::MAX));

    // --loop: the recording again from its start after its end, told to the client as a seek.
    let ev = played(
        file,
        &["--rate", "50", "--loop"],
        &[
            "--subscribe",
            "/perception/estimate",
            "--exit-after-ends",
            "2",
        ],
    );
    let s = steps(&ev);
    assert_eq!(s.iter().filter(|&&t| t == u64::MAX).count(), 2, "{s:?}");
    assert!(of(&ev, "playbackState").any(|e| e["didSeek"] == true));

    // A client that never reads, on a recording played again and again: once the kernel's
    // buffers and the client's backlog are full, the server drops its oldest messages, and
    // `nrb play` says so.
    let port = free_port();
    let (mut play, said) = start_play(file, port, &["--rate", "50", "--loop"]);
    let mut stalled = client(&format!("ws://127.0.0.1:{port}"), &["--stall"]);
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut lines = Vec::new();
    while Instant::now() < deadline {
        match said.recv_timeout(Duration::from_millis(200)) {
            Ok(line) => {
                let behind = line.contains("a client fell behind");
                lines.push(line);
                if behind {
                    break;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    let _ = stalled.kill();
    let _ = stalled.wait();
    let _ = play.kill();
    let _ = play.wait();
    assert!(
        lines.iter().any(|l| l.contains("a client fell behind")),
        "nrb play said: {lines:?}"
    );

    // Not a recording: refused, named.
    let bad = std::env::temp_dir().join(format!("nrb-foxglove-bad-{}.mcap", std::process::id()));
    std::fs::write(&bad, b"not mcap").unwrap();
    let out = Command::new(nrb_binary())
        .arg("play")
        .arg(&bad)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{text}");
    assert!(text.contains("not an MCAP file"), "{text}");
    let _ = std::fs::remove_file(&bad);
}
