//! The zenoh bridge process: republishes every topic of the run as JSON under
//! `nrb/<run id>/<topic>` and `nrb/latest/<topic>` (each message encoded once, and only for the
//! keys some subscriber matches: zenoh's matching status, so a bridge nobody listens to costs
//! the loop little more than draining its queues), answers `nrb/<run id>/status` (and
//! `nrb/latest/status`) with the run's state, and accepts no commands (it declares publishers and
//! that read-only queryable, nothing else). It listens on one TCP endpoint with multicast scouting
//! off. Zenoh never slows the control loop: the bus side hands messages to the publishing thread
//! through a bounded queue and counts what it has to drop when the network side falls behind.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use nrb_bus::msg::{PlanProgress, SimEvent};
use nrb_bus::topic::RECORDED;
use nrb_bus::{Bus, EventKind, Message, Role, json};
use serde_json::json;
use zenoh::Wait;

use crate::observe::{Observer, Seen};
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

/// The run's state for the status queryable, kept as messages and encoded only when asked.
#[derive(Debug, Default)]
struct Status {
    state: &'static str,
    step: Option<u64>,
    last_event: Option<SimEvent>,
    planning: Option<PlanProgress>,
    published: BTreeMap<&'static str, u64>,
}

/// Whether some subscriber matches a publisher: kept by zenoh's matching listener, read on
/// every message.
type Matched = Arc<AtomicBool>;

/// A publisher with its matching flag.
struct Out {
    publisher: zenoh::pubsub::Publisher<'static>,
    matched: Matched,
    _listener: zenoh::matching::MatchingListener<()>,
}

fn declare(session: &zenoh::Session, key: String) -> anyhow::Result<Out> {
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow!("zenoh: cannot declare {key}: {e}"))?;
    let matched = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&matched);
    let listener = publisher
        .matching_listener()
        .callback(move |s| flag.store(s.matching(), Ordering::Relaxed))
        .wait()
        .map_err(|e| anyhow!("zenoh: matching listener of {key}: {e}"))?;
    Ok(Out {
        publisher,
        matched,
        _listener: listener,
    })
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let endpoint = args.zenoh.clone().unwrap_or(DEFAULT_ENDPOINT.to_string());
    let session = zenoh::open(config(Some(&endpoint), None)?)
        .wait()
        .map_err(|e| anyhow!("zenoh: cannot listen on {endpoint}: {e}"))?;
    let bus = Bus::join(&args.run, Role::Bridge.name())?;
    // Polled: the bridge need not answer at once, and a woken one would cost the loop a
    // notification and a context switch per message.
    let observer = Observer::subscribe_polled(&bus)?;

    let run_id = args.run.clone();
    let drops = Arc::new(AtomicU64::new(0));
    let status = Arc::new(Mutex::new(Status {
        state: "starting",
        ..Status::default()
    }));
    let (scenario_name, seed) = (s.name.clone(), args.seed(&s));
    let mut queryables = Vec::new();
    for key in [
        format!("nrb/{run_id}/status"),
        "nrb/latest/status".to_string(),
    ] {
        let status = Arc::clone(&status);
        let drops = Arc::clone(&drops);
        let (run_id, scenario_name) = (run_id.clone(), scenario_name.clone());
        let q = session
            .declare_queryable(&key)
            .callback(move |query| {
                let body = status.lock().map_or_else(
                    |_| String::new(),
                    |st| {
                        json!({
                            "run_id": run_id, "scenario": scenario_name, "seed": seed,
                            "state": st.state, "step": st.step,
                            "last_event": st.last_event.as_ref().map(json::encode),
                            "planning": st.planning.as_ref().map(json::encode),
                            "drops": drops.load(Ordering::Relaxed), "published": st.published,
                        })
                        .to_string()
                    },
                );
                let _ = query.reply(query.key_expr().clone(), body).wait();
            })
            .wait()
            .map_err(|e| anyhow!("zenoh: cannot declare {key}: {e}"))?;
        queryables.push(q);
    }

    // Every topic's two keys, declared now so that their matching status is known before the
    // first message: a message nobody subscribes to is neither encoded nor sent.
    let mut outs: Vec<[Out; 2]> = Vec::new();
    for t in &RECORDED {
        outs.push([
            declare(&session, format!("nrb/{run_id}/{}", t.name))?,
            declare(&session, format!("nrb/latest/{}", t.name))?,
        ]);
    }
    let wanted: Vec<[Matched; 2]> = outs
        .iter()
        .map(|[a, b]| [Arc::clone(&a.matched), Arc::clone(&b.matched)])
        .collect();

    let (tx, rx) =
        crossbeam::channel::bounded::<(usize, Vec<u8>)>(args.zenoh_queue.max(1) as usize);
    // Set when the run has ended: the network side sends what is queued until then.
    let drain_until: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let (network_drops, network_drain) = (Arc::clone(&drops), Arc::clone(&drain_until));
    let network = std::thread::spawn(move || -> anyhow::Result<()> {
        for (i, bytes) in rx.iter() {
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
            let topic = RECORDED[i].name;
            for out in outs[i].iter().filter(|o| o.matched.load(Ordering::Relaxed)) {
                out.publisher
                    .put(bytes.clone())
                    .wait()
                    .map_err(|e| anyhow!("zenoh put on {topic}: {e}"))?;
            }
        }
        Ok(())
    });

    announce_within(&bus, Role::Bridge, args.barrier())?;
    let mut published: BTreeMap<&'static str, u64> = BTreeMap::new();
    // The status is updated once a pass (what it last saw of each kind), and what some
    // subscriber wants is queued for the network side.
    let (mut step, mut event, mut planning) = (None, None, None);
    let mut finished = false;
    observer.watch(&bus, |seen| {
        match seen {
            Seen::Message(m) => {
                match &m {
                    Message::Estimate(e) if e.t != END => step = Some(e.t),
                    Message::Event(e) => {
                        finished |= e.kind().is_none_or(EventKind::is_terminal);
                        event = Some(*e);
                    }
                    Message::Progress(p) => planning = Some(*p),
                    _ => {}
                }
                let i = m.index();
                if wanted[i].iter().any(|w| w.load(Ordering::Relaxed)) {
                    *published.entry(m.topic().name).or_insert(0) += 1;
                    if tx.try_send((i, m.json_bytes())).is_err() {
                        drops.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            Seen::Passed => {
                if let Ok(mut st) = status.lock() {
                    st.step = step.take().or(st.step);
                    st.last_event = event.take().or(st.last_event);
                    st.planning = planning.take().or(st.planning);
                    st.state = if finished { "finished" } else { "running" };
                    st.published.clone_from(&published);
                }
            }
        }
        Ok(())
    })?;
    if let Ok(mut d) = drain_until.lock() {
        *d = Some(Instant::now() + DRAIN);
    }
    drop(tx);
    network
        .join()
        .map_err(|_| anyhow!("the zenoh publishing thread panicked"))?
        .context("zenoh bridge")?;
    let dropped = drops.load(Ordering::Relaxed);
    let sent: u64 = status.lock().map_or(0, |st| st.published.values().sum());
    crate::say!("{}", drops_line(dropped, sent));
    drop(queryables);
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("zenoh close: {e}"))?;
    Ok(())
}
