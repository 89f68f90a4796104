//! A zenoh subscriber that takes 50 ms over every message, on every key of the bridge: it never
//! slows the loop. The run with it gives the same estimate and input streams and the same
//! recording counts as the run without it (nothing but the bridge's copies is lost), the bridge
//! drops what its queue cannot hold and counts it, in the status queryable and in the summary, and
//! the run still ends (the bridge's drain at the end is bounded). The loop rates with and without
//! the subscriber are printed for docs/reliability.md, not compared: a test holds no wall-clock
//! threshold.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nrb_nodes::playback;
use nrb_tests::{first_difference, free_port, loop_streams, nrb_run};
use serde_json::Value;
use zenoh::Wait;

const FIXTURE: &str = "tests/fixtures/plan_small.toml";
/// So small that the bridge must drop within the run whatever zenoh and the kernel buffer (a
/// step's messages come in a burst): the test is of the counting, not of the buffers' sizes.
const QUEUE: &str = "1";

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nrb-slow-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn start(dir: &Path, endpoint: &str, queue: &str) -> std::process::Child {
    // A plan of a second or two: time for the status to be asked while the bridge is up.
    let args = [
        "--zenoh",
        endpoint,
        "--zenoh-queue",
        queue,
        "--iterations",
        "1000",
    ];
    nrb_run(FIXTURE, &args, dir).spawn().unwrap()
}

/// The estimate and input streams (without the wall-clock solve time) and the per-topic counts
/// of the lockstep topics.
fn streams(dir: &Path) -> (String, Vec<(String, usize)>) {
    let rec = playback::read(&std::fs::read(dir.join("run.mcap")).unwrap()).unwrap();
    assert!(rec.truncated.is_none(), "{:?}", rec.truncated);
    let s = loop_streams(&rec);
    let counts = [
        "/sim/truth",
        "/sim/measurement",
        "/sim/event",
        "/perception/estimate",
        "/controller/input",
        "/planner/trajectory",
        "/planner/tree",
    ]
    .iter()
    .map(|t| (t.to_string(), rec.on(t).count()))
    .collect();
    (s, counts)
}

fn summary_value<'a>(stderr: &'a str, key: &str) -> Option<&'a str> {
    stderr
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .map(str::trim)
}

#[test]
fn a_slow_zenoh_subscriber_never_slows_the_loop_and_its_drops_are_counted() {
    // Without a subscriber, with the default queue.
    let fast_dir = out_dir("alone");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let queue = nrb_nodes::bridge::DEFAULT_QUEUE.to_string();
    let out = start(&fast_dir, &endpoint, &queue)
        .wait_with_output()
        .unwrap();
    let fast = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(0), "{fast}");
    // Nobody subscribed: nothing was encoded or sent (the bridge publishes only what some
    // subscriber matches).
    assert!(
        summary_value(&fast, "zenoh bridge:").is_some_and(|l| l.starts_with("0 of 0 ")),
        "{fast}"
    );

    // With a subscriber that takes 50 ms over each message of every key.
    let slow_dir = out_dir("slow");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut child = start(&slow_dir, &endpoint, QUEUE);
    let session = zenoh::open(nrb_nodes::bridge::config(None, Some(&endpoint)).unwrap())
        .wait()
        .unwrap();
    let received = Arc::new(AtomicU64::new(0));
    let last_t: Arc<Mutex<Vec<u64>>> = Arc::new(Mutex::new(Vec::new()));
    let (r, t) = (Arc::clone(&received), Arc::clone(&last_t));
    let _slow = session
        .declare_subscriber("nrb/**")
        .callback(move |sample| {
            std::thread::sleep(Duration::from_millis(50));
            r.fetch_add(1, Ordering::Relaxed);
            if sample.key_expr().as_str() == "nrb/latest/perception/estimate"
                && let Ok(text) = sample.payload().try_to_string()
                && let Ok(v) = serde_json::from_str::<Value>(&text)
                && let Some(step) = v["t"].as_u64()
            {
                t.lock().unwrap().push(step);
            }
        })
        .wait()
        .unwrap();
    // The status queryable carries the drop count while the run goes (asked over a session of
    // its own: the slow one's replies would queue behind its samples).
    let asker = zenoh::open(nrb_nodes::bridge::config(None, Some(&endpoint)).unwrap())
        .wait()
        .unwrap();
    // Asked all along the run; the last answer is kept (the bridge answers for its last second,
    // while it drains, too).
    let mut status_drops: Option<u64> = None;
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(120) && child.try_wait().unwrap().is_none() {
        if let Ok(replies) = asker.get("nrb/latest/status").wait()
            && let Ok(Some(reply)) = replies.recv_timeout(Duration::from_secs(2))
            && let Ok(sample) = reply.result()
            && let Ok(v) = serde_json::from_str::<Value>(&sample.payload().try_to_string().unwrap())
            && v["state"] != "starting"
        {
            status_drops = v["drops"].as_u64();
        }
    }
    let out = child.wait_with_output().unwrap();
    let slow = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(0), "{slow}");
    let status_drops = status_drops.expect("the status queryable never answered");

    // The bridge dropped, and said how much.
    let line = summary_value(&slow, "zenoh bridge:").unwrap_or_else(|| panic!("{slow}"));
    let dropped: u64 = line.split(' ').next().unwrap().parse().unwrap();
    let published: u64 = line.split(' ').nth(2).unwrap().parse().unwrap();
    assert!(
        dropped > 0,
        "a one-message queue and a 20 Hz subscriber: {line}"
    );
    assert!(dropped < published, "{line}");
    assert!(
        status_drops <= dropped,
        "status {status_drops}, summary {line}"
    );
    // The subscriber got no more than the bridge sent, two keys per message, and each key's
    // estimates in order.
    let got = received.load(Ordering::Relaxed);
    assert!(got > 0 && got <= 2 * (published - dropped), "{got} {line}");
    let steps = last_t.lock().unwrap().clone();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");

    // Nothing else lost: the same streams and counts as the run without the subscriber.
    let (fast_streams, fast_counts) = streams(&fast_dir);
    let (slow_streams, slow_counts) = streams(&slow_dir);
    assert_eq!(fast_counts, slow_counts);
    if let Some(d) = first_difference(&fast_streams, &slow_streams) {
        panic!("the streams differ: {d}");
    }
    eprintln!(
        "loop without a subscriber: {}; with the slow one: {}; bridge: {line} (the status said \
         {status_drops} at its last answer); subscriber got {got}",
        summary_value(&fast, "loop:").unwrap_or("?"),
        summary_value(&slow, "loop:").unwrap_or("?")
    );
    let _ = std::fs::remove_dir_all(&fast_dir);
    let _ = std::fs::remove_dir_all(&slow_dir);
}
