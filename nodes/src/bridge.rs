//! The zenoh bridge process: republishes every topic of the run as JSON under
//! `nrb/<run id>/<topic>` and `nrb/latest/<topic>`, answers `nrb/<run id>/status` (and
//! `nrb/latest/status`) with the run's state, and accepts no commands (it declares publishers and
//! that read-only queryable, nothing else). It listens on one TCP endpoint with multicast scouting
//! off. Zenoh never slows the control loop: the bus side hands messages to the publishing thread
//! through a bounded queue and counts what it has to drop when the network side falls behind.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use nrb_bus::{Bus, BusError, EventKind, Message, Role};
use serde_json::json;
use zenoh::Wait;

use crate::observe::Observer;
use crate::{Args, END, announce_within, load_scenario};

/// The default endpoint (docs/design.md §4).
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Messages waiting for the network side before the bridge starts dropping (`--zenoh-queue`).
pub const DEFAULT_QUEUE: u32 = 4096;

/// How long the network side may go on sending what is queued once the run has ended: a slow
/// subscriber must not hold the run's end hostage; what is left then counts as dropped.
const DRAIN: Duration = Duration::from_secs(1);

/// The bridge's last line, which `nrb run`'s summary reads back (`parse_drops`).
fn drops_line(dropped: u64, published: u64) -> String {
    format!("bridge: done, {dropped} of {published} messages dropped for slow zenoh subscribers")
}

/// The (dropped, published) counts of the bridge's last line.
pub fn parse_drops(line: &str) -> Option<(u64, u64)> {
    let rest = line.strip_prefix("bridge: done, ")?;
    let (dropped, rest) = rest.split_once(" of ")?;
    let (published, _) = rest.split_once(' ')?;
    Some((dropped.parse().ok()?, published.parse().ok()?))
}

/// A zenoh configuration that listens on `endpoint` only, with multicast scouting off.
pub fn config(listen: Option<&str>, connect: Option<&str>) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh configuration {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    let list = |e: Option<&str>| e.map_or("[]".to_string(), |e| format!("[\"{e}\"]"));
    set(&mut c, "listen/endpoints", list(listen))?;
    set(&mut c, "connect/endpoints", list(connect))?;
    Ok(c)
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let endpoint = args.zenoh.clone().unwrap_or(DEFAULT_ENDPOINT.to_string());
    let session = zenoh::open(config(Some(&endpoint), None)?)
        .wait()
        .map_err(|e| anyhow!("zenoh: cannot listen on {endpoint}: {e}"))?;
    let bus = Bus::join(&args.run, Role::Bridge.name())?;
    let observer = Observer::subscribe(&bus)?;

    let run_id = args.run.clone();
    let drops = Arc::new(AtomicU64::new(0));
    let status = Arc::new(Mutex::new(json!({
        "run_id": run_id, "scenario": s.name, "seed": args.seed(&s), "state": "starting",
        "step": null, "last_event": null, "planning": null, "drops": 0, "published": {}
    })));
    let mut queryables = Vec::new();
    for key in [
        format!("nrb/{run_id}/status"),
        "nrb/latest/status".to_string(),
    ] {
        let status = Arc::clone(&status);
        let q = session
            .declare_queryable(&key)
            .callback(move |query| {
                let body = status.lock().map(|v| v.to_string()).unwrap_or_default();
                let _ = query.reply(query.key_expr().clone(), body).wait();
            })
            .wait()
            .map_err(|e| anyhow!("zenoh: cannot declare {key}: {e}"))?;
        queryables.push(q);
    }

    let (tx, rx) =
        crossbeam::channel::bounded::<(&'static str, Vec<u8>)>(args.zenoh_queue.max(1) as usize);
    let publisher_session = session.clone();
    let publish_run = run_id.clone();
    // Set when the run has ended: the network side sends what is queued until then.
    let drain_until: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let (network_drops, network_drain) = (Arc::clone(&drops), Arc::clone(&drain_until));
    let network = std::thread::spawn(move || -> anyhow::Result<()> {
        let mut publishers = BTreeMap::new();
        for (topic, bytes) in rx.iter() {
            let late = network_drain
                .lock()
                .ok()
                .and_then(|d| *d)
                .is_some_and(|d| Instant::now() >= d);
            if late {
                // This message and every one still queued.
                let left = 1 + rx.try_iter().count() as u64;
                network_drops.fetch_add(left, Ordering::Relaxed);
                break;
            }
            if !publishers.contains_key(topic) {
                let mut pair = Vec::new();
                for key in [
                    format!("nrb/{publish_run}/{topic}"),
                    format!("nrb/latest/{topic}"),
                ] {
                    pair.push(
                        publisher_session
                            .declare_publisher(key.clone())
                            .congestion_control(zenoh::qos::CongestionControl::Block)
                            .wait()
                            .map_err(|e| anyhow!("zenoh: cannot declare {key}: {e}"))?,
                    );
                }
                publishers.insert(topic, pair);
            }
            for p in &publishers[topic] {
                p.put(bytes.clone())
                    .wait()
                    .map_err(|e| anyhow!("zenoh put on {topic}: {e}"))?;
            }
        }
        Ok(())
    });

    announce_within(&bus, Role::Bridge, args.barrier())?;
    let mut published: BTreeMap<&'static str, u64> = BTreeMap::new();
    let (mut ended_estimates, mut ended_events) = (false, false);
    let mut last_check = Instant::now();
    // One pass over what is queued: forwarded, and the status updated. Returns whether both
    // end markers have been seen.
    let mut pass = || -> anyhow::Result<bool> {
        let mut st = json!({});
        observer.drain(|m| {
            let v = m.json();
            match &m {
                Message::Estimate(e) if e.t == END => ended_estimates = true,
                Message::Estimate(e) => st["step"] = json!(e.t),
                Message::Event(e) => {
                    ended_events |= e.kind().is_none_or(EventKind::is_terminal);
                    st["last_event"] = v.clone();
                }
                Message::Progress(_) => st["planning"] = v.clone(),
                _ => {}
            }
            let topic = m.topic().name;
            *published.entry(topic).or_insert(0) += 1;
            if tx.try_send((topic, v.to_string().into_bytes())).is_err() {
                drops.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        })?;
        if let Ok(mut s) = status.lock() {
            for key in ["step", "last_event", "planning"] {
                if let Some(v) = st.get(key) {
                    s[key] = v.clone();
                }
            }
            s["state"] = json!(if ended_events { "finished" } else { "running" });
            s["drops"] = json!(drops.load(Ordering::Relaxed));
            s["published"] = json!(published);
        }
        Ok(ended_estimates && ended_events)
    };
    let receivers = observer.receivers();
    bus.wait_loop(
        &receivers,
        Duration::from_millis(100),
        || -> anyhow::Result<bool> {
            if pass()? {
                return Ok(false);
            }
            match bus.beat() {
                Ok(()) | Err(BusError::Terminated { .. }) => {}
                Err(e) => return Err(e.into()),
            }
            if bus.termination_requested() {
                return Ok(false);
            }
            if last_check.elapsed() >= Duration::from_millis(100) {
                last_check = Instant::now();
                if bus.missing(&Role::CORE)?.len() == Role::CORE.len() {
                    // What the peers sent before leaving is still in the queues.
                    pass()?;
                    return Ok(false);
                }
            }
            Ok(true)
        },
    )?;
    if let Ok(mut d) = drain_until.lock() {
        *d = Some(Instant::now() + DRAIN);
    }
    drop(tx);
    network
        .join()
        .map_err(|_| anyhow!("the zenoh publishing thread panicked"))?
        .context("zenoh bridge")?;
    let dropped = drops.load(Ordering::Relaxed);
    crate::say!("{}", drops_line(dropped, published.values().sum()));
    drop(queryables);
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("zenoh close: {e}"))?;
    Ok(())
}
