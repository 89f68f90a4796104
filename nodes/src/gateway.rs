//! The zenoh gateway process: the bus of one run spread over two hosts. On each host the
//! processes keep talking iceoryx2; the gateway forwards each topic that a reader on the other
//! host needs (`nrb_bus::topic::ROUTES`: from the publisher's host to a reader's host) over
//! zenoh, reliable and in order with blocking congestion control (the loop waits, never drops),
//! and republishes what comes from the other host into its own bus.
//!
//! Liveness crosses the hop: each gateway declares a zenoh liveliness token for every role of
//! the loop alive on its host, and holds a stand-in iceoryx2 node (`Bus::stand_in`) for every
//! role whose token the other host declares, so the processes' own liveness checks see a remote
//! role exactly as long as it lives. A role lost on the other host before the run ended (its
//! process gone, or the host unreachable for longer than the 1 s link lease) fails the gateway,
//! naming the role and the host.
//!
//! Start: a gateway holds back the start barrier's `ready` (its own, and those it forwards)
//! until every topic it forwards has a subscriber on the other host, so no message of the loop
//! is sent before its receiver exists there. The listening side (`nrb run --listen`) answers
//! `nrbgw/<run id>/offer` with the scenario, the seed and the roles to join; only peers with
//! the run's key (zenoh's user/password authentication) can connect at all.

use std::any::Any;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use nrb_bus::json::{self, Wire};
use nrb_bus::msg::{Heartbeat, Measurement, SimEvent, StateEstimate};
use nrb_bus::topic::{self, ROUTES, Route, Visit};
use nrb_bus::{Bus, BusError, EventKind, Receiver, Role, Sender, Topic, Wakeable, ZeroCopySend};
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use nrb_core::Scenario;

use crate::{Args, END};

/// The user name of the run's key in zenoh's user/password authentication.
const USER: &str = "nrb";

/// The environment variable that holds the key when no `--key-file` is given.
pub const KEY_ENV: &str = "NRB_KEY";

/// A zenoh link with no traffic for this long is lost (zenoh's default is 10 s): with the stop
/// that follows, a host that vanishes ends the run within about a second. Keep-alives go every
/// quarter of it, so a host must miss four in a row.
const LEASE_MS: u64 = 500;

/// How often the gateway looks at the liveness of its host's roles.
const LOOK: Duration = Duration::from_millis(50);

/// Messages from the other host waiting for the bus (the network side blocks beyond this, and
/// zenoh's blocking congestion control carries that back to the sender).
const INBOUND_QUEUE: usize = 1024;

/// What the listening gateway tells a host that joins (`nrbgw/<run id>/offer`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Offer {
    pub run_id: String,
    /// The host name of the listening side.
    pub host: String,
    /// The scenario file's text, and the flags its processes run with.
    pub scenario_toml: String,
    pub seed: u64,
    pub iterations: Option<usize>,
    pub replan_deviation: Option<f64>,
    pub barrier_timeout_s: f64,
    /// The roles that run on the joining host, and every role of the listening one.
    pub remote: Vec<String>,
    pub local: Vec<String>,
    /// The sim's participants, and whether it paces the loop at dt (for a remote sim).
    pub expect: String,
    pub realtime: bool,
}

/// The key of the offer of run `run_id` (`*` for any).
pub fn offer_key(run_id: &str) -> String {
    format!("nrbgw/{run_id}/offer")
}

fn data_key(run_id: &str, topic: &str) -> String {
    format!("nrbgw/{run_id}/bus/{topic}")
}

fn alive_key(run_id: &str, role: Role, host: &str) -> String {
    format!("nrbgw/{run_id}/alive/{}/{host}", role.name())
}

/// This machine's host name (for messages and liveliness keys).
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".to_string())
}

/// The run's key: the first line of `file`, else `$NRB_KEY`. At least 16 characters, so that it
/// cannot be guessed in the time a run waits.
pub fn key(file: Option<&Path>) -> anyhow::Result<String> {
    let from = file.map_or(format!("${KEY_ENV}"), |f| f.display().to_string());
    let key = match file {
        Some(f) => std::fs::read_to_string(f)
            .with_context(|| format!("cannot read the key file {}", f.display()))?
            .lines()
            .next()
            .unwrap_or_default()
            .trim()
            .to_string(),
        None => std::env::var(KEY_ENV)
            .map_err(|_| anyhow!("no key: give --key-file FILE or set {KEY_ENV}"))?
            .trim()
            .to_string(),
    };
    if key.chars().count() < 16 || key.contains(':') || key.chars().any(char::is_whitespace) {
        bail!("the key in {from} must be at least 16 characters, without spaces or ':'");
    }
    Ok(key)
}

/// A fresh random key (128 bits from the kernel, as hex).
pub fn new_key() -> anyhow::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("cannot read /dev/urandom for a key")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// The gateway's zenoh configuration: the bridge's (one endpoint, no multicast scouting), a 1 s
/// link lease, and the key: a listener accepts only peers that present it, a connecting peer
/// presents it.
pub fn config(
    listen: Option<&str>,
    connect: Option<&str>,
    key: &str,
    dictionary: Option<&Path>,
) -> anyhow::Result<zenoh::Config> {
    let mut c = crate::bridge::config(listen, connect)?;
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh configuration {k}: {e}"))
    };
    set("transport/link/tx/lease", LEASE_MS.to_string())?;
    set("transport/link/tx/keep_alive", "4".into())?;
    set("transport/auth/usrpwd/user", format!("\"{USER}\""))?;
    set("transport/auth/usrpwd/password", format!("\"{key}\""))?;
    if connect.is_some() {
        // A wrong key or endpoint is an error at once, not a session that retries unseen.
        set("connect/timeout_ms", "5000".into())?;
        set("connect/exit_on_failure", "true".into())?;
    }
    if let Some(d) = dictionary {
        set(
            "transport/auth/usrpwd/dictionary_file",
            serde_json::to_string(&d.display().to_string())?,
        )?;
    }
    Ok(c)
}

/// Opens a session that listens on `endpoint` and accepts only the key. zenoh reads the users
/// from a file: it is written readable by this user only and removed once the session is open.
pub fn listen(endpoint: &str, key: &str, run_id: &str) -> anyhow::Result<zenoh::Session> {
    log_refused_peers();
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let path =
        std::env::temp_dir().join(format!("nrb-gateway-{run_id}-{}.users", std::process::id()));
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    f.write_all(format!("{USER}:{key}\n").as_bytes())?;
    drop(f);
    let session = config(Some(endpoint), None, key, Some(&path)).and_then(|c| {
        zenoh::open(c)
            .wait()
            .map_err(|e| anyhow!("zenoh: cannot listen on {endpoint}: {e}"))
    });
    let _ = std::fs::remove_file(&path);
    session
}

/// zenoh refuses a peer without the key in its handshake and says so only in its own debug
/// log: that one line of it goes to the gateway's log.
fn log_refused_peers() {
    let ours = |target: &str| target.starts_with("zenoh_transport::unicast::establishment");
    zenoh_util::init_log_with_callback(
        move |m| ours(m.target()) && m.level().as_str() != "TRACE",
        move |r| {
            // Its handshake errors ("… - Recv OpenSyn. Invalid password."), not its lines
            // about the configuration ("… - From config. …").
            if let Some(m) = r.message.filter(|m| m.contains("UsrPwd extension - Recv")) {
                crate::say!("gateway: refused a peer without the run's key: {m}");
            }
        },
    );
}

/// Opens a session to the listening host with the key.
pub fn connect(endpoint: &str, key: &str) -> anyhow::Result<zenoh::Session> {
    zenoh::open(config(None, Some(endpoint), key, None)?)
        .wait()
        .map_err(|e| anyhow!("zenoh: cannot connect to {endpoint}: {e}"))
}

/// Whether a route goes from the host of `here` to the host of `there`.
fn crosses(r: &Route, here: &[Role], there: &[Role]) -> bool {
    r.from.is_none_or(|p| here.contains(&p)) && r.to.iter().any(|t| there.contains(t))
}

/// The topics this gateway sends to the other host, and those it receives from it. A topic is
/// never both (it would come back).
pub fn directions(
    here: &[Role],
    there: &[Role],
) -> anyhow::Result<(Vec<&'static str>, Vec<&'static str>)> {
    let out: Vec<&str> = ROUTES
        .iter()
        .filter(|r| crosses(r, here, there))
        .map(|r| r.name)
        .collect();
    let inn: Vec<&str> = ROUTES
        .iter()
        .filter(|r| crosses(r, there, here))
        .map(|r| r.name)
        .collect();
    if let Some(both) = out.iter().find(|t| inn.contains(t)) {
        bail!("topic {both} would cross both ways between {here:?} and {there:?}");
    }
    Ok((out, inn))
}

/// Whether a message is one of the run's end markers: a terminal event, or a measurement or
/// estimate at `END`.
fn ends_run<T: 'static>(topic: &str, m: &T) -> bool {
    let m: &dyn Any = m;
    if topic == topic::EVENT.name {
        return m
            .downcast_ref::<SimEvent>()
            .is_some_and(|e| EventKind::from_code(e.kind) != Some(EventKind::Running));
    }
    if topic == topic::MEASUREMENT.name {
        return m.downcast_ref::<Measurement>().is_some_and(|m| m.t == END);
    }
    topic == topic::ESTIMATE.name
        && m.downcast_ref::<StateEstimate>()
            .is_some_and(|e| e.t == END)
}

/// The wall clock in nanoseconds since 1970: each message crosses with its send time in front
/// (8 bytes, little-endian), so the receiving gateway measures the hop, exactly where the two
/// hosts' clocks agree (one machine, or hosts synchronized by PTP) and roughly elsewhere.
fn unix_nanos() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// A message as it crosses: its send time, then its JSON.
fn frame(json: &[u8]) -> Vec<u8> {
    let mut framed = Vec::with_capacity(8 + json.len());
    framed.extend_from_slice(&unix_nanos().to_le_bytes());
    framed.extend_from_slice(json);
    framed
}

/// One-way times of the messages of one topic from the other host (ns, up to a bound).
#[derive(Debug, Default)]
struct Latency {
    samples: Vec<u64>,
    count: u64,
}

/// Samples kept per topic for the percentiles: about a minute of the loop at its fastest.
const LATENCY_SAMPLES: usize = 100_000;

impl Latency {
    fn add(&mut self, ns: u64) {
        self.count += 1;
        if self.samples.len() < LATENCY_SAMPLES {
            self.samples.push(ns);
        }
    }

    /// `topic: N messages, one-way p50 …, p99 …, max …`.
    fn line(&mut self, topic: &str) -> Option<String> {
        if self.samples.is_empty() {
            return None;
        }
        self.samples.sort_unstable();
        let n = self.samples.len();
        let q = |p: f64| self.samples[((n - 1) as f64 * p).round() as usize] as f64 * 1e-3;
        Some(format!(
            "{topic}: {} messages, one-way p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
            self.count,
            q(0.5),
            q(0.99),
            q(1.0)
        ))
    }
}

/// A bus receiver of any topic, drained as JSON.
trait Outbound {
    fn wakeable(&self) -> &dyn Wakeable;
    /// Hands every queued message to `f` as (JSON, whether it ends the run).
    fn drain(&self, f: &mut dyn FnMut(Vec<u8>, bool) -> anyhow::Result<()>) -> anyhow::Result<()>;
}

struct Out<T: Wire + ZeroCopySend> {
    rx: Receiver<T>,
    topic: &'static str,
}

impl<T: Wire + ZeroCopySend> Outbound for Out<T> {
    fn wakeable(&self) -> &dyn Wakeable {
        &self.rx
    }

    fn drain(&self, f: &mut dyn FnMut(Vec<u8>, bool) -> anyhow::Result<()>) -> anyhow::Result<()> {
        while let Some(m) = self.rx.try_recv()? {
            f(json::encode_bytes(&m), ends_run(self.topic, &m))?;
        }
        Ok(())
    }
}

/// A bus sender of any topic, fed JSON.
trait Inbound {
    /// Sends the message; returns whether it ends the run.
    fn send(&self, bytes: &[u8]) -> anyhow::Result<bool>;
}

struct In<T: Wire + ZeroCopySend> {
    tx: Sender<T>,
    topic: &'static str,
}

impl<T: Wire + ZeroCopySend> Inbound for In<T> {
    fn send(&self, bytes: &[u8]) -> anyhow::Result<bool> {
        let m = json::decode_bytes::<T>(bytes)
            .with_context(|| format!("a message on {} from the other host", self.topic))?;
        self.tx.send(&m)?;
        Ok(ends_run(self.topic, &*m))
    }
}

struct MakeOut<'a>(&'a Bus);

impl Visit for MakeOut<'_> {
    type Out = Result<Box<dyn Outbound>, BusError>;
    fn visit<T: Wire + ZeroCopySend>(self, t: Topic<T>) -> Self::Out {
        Ok(Box::new(Out {
            rx: self.0.receiver(t)?,
            topic: t.name,
        }))
    }
}

struct MakeIn<'a>(&'a Bus);

impl Visit for MakeIn<'_> {
    type Out = Result<Box<dyn Inbound>, BusError>;
    fn visit<T: Wire + ZeroCopySend>(self, t: Topic<T>) -> Self::Out {
        Ok(Box::new(In {
            tx: self.0.sender(t)?,
            topic: t.name,
        }))
    }
}

/// What both threads of the gateway share.
#[derive(Debug, Default)]
struct Shared {
    /// The roles of the loop alive on the other host (from its liveliness tokens), with its
    /// host name.
    remote: Mutex<BTreeMap<Role, String>>,
    /// An end marker passed through (either way).
    ended: AtomicBool,
    /// The host of each remote role seen (kept after it is gone, for the message).
    hosts: Mutex<BTreeMap<Role, String>>,
    /// Why the gateway failed, if it did.
    failure: Mutex<Option<String>>,
    /// Set when the gateway stops.
    stop: AtomicBool,
}

impl Shared {
    fn fail(&self, why: String) {
        if let Ok(mut f) = self.failure.lock() {
            f.get_or_insert(why);
        }
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// The gateway process (`nrb node gateway`): `--listen` on the host of `nrb run`, `--connect`
/// on the host of `nrb join`; `--here` and `--there` are the roles on each host.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let key = key(args.key_file.as_deref())?;
    let here = parse_gateway_roles(&args.here)?;
    let there = parse_gateway_roles(&args.there)?;
    let host = args.host.clone().unwrap_or_else(host_name);
    let (out_topics, in_topics) = directions(&here, &there)?;
    let session = match (&args.listen, &args.connect) {
        (Some(l), None) => listen(l, &key, &args.run)?,
        (None, Some(c)) => connect(c, &key)?,
        _ => bail!("the gateway needs exactly one of --listen and --connect"),
    };
    let run_id = args.run.clone();

    // The offer, on the listening side.
    let _offer = if args.listen.is_some() {
        let scenario_toml = std::fs::read_to_string(&args.scenario)
            .with_context(|| format!("cannot read {}", args.scenario.display()))?;
        let s = Scenario::from_toml_str(&scenario_toml, &args.scenario.display().to_string())?;
        let offer = Offer {
            run_id: run_id.clone(),
            host: host.clone(),
            scenario_toml,
            seed: args.seed(&s),
            iterations: args.iterations,
            replan_deviation: args.replan_deviation,
            barrier_timeout_s: args.barrier_timeout,
            remote: there
                .iter()
                .filter(|r| Role::CORE.contains(r))
                .map(|r| r.name().to_string())
                .collect(),
            local: here.iter().map(|r| r.name().to_string()).collect(),
            expect: args.expect.join(","),
            realtime: args.realtime,
        };
        let body = serde_json::to_string(&offer)?;
        let key = offer_key(&run_id);
        Some(
            session
                .declare_queryable(&key)
                .callback(move |q| {
                    let _ = q.reply(q.key_expr().clone(), body.clone()).wait();
                })
                .wait()
                .map_err(|e| anyhow!("zenoh: cannot declare {key}: {e}"))?,
        )
    } else {
        None
    };

    let shared = Arc::new(Shared::default());
    // The other host's roles, from its tokens (history: those declared before this subscriber).
    let watch = Arc::clone(&shared);
    let prefix = format!("nrbgw/{run_id}/alive/");
    let _tokens_sub = session
        .liveliness()
        .declare_subscriber(format!("{prefix}**"))
        .history(true)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let Some((role, host)) = key.strip_prefix(&prefix).and_then(|k| k.split_once('/'))
            else {
                return;
            };
            let Some(role) = Role::from_name(role) else {
                return;
            };
            if let Ok(mut r) = watch.remote.lock() {
                match sample.kind() {
                    zenoh::sample::SampleKind::Put => {
                        r.insert(role, host.to_string());
                        if let Ok(mut h) = watch.hosts.lock() {
                            h.insert(role, host.to_string());
                        }
                    }
                    zenoh::sample::SampleKind::Delete => {
                        r.remove(&role);
                    }
                }
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh liveliness subscriber: {e}"))?;

    // From the other host: one queue for every topic, in the order zenoh delivers.
    let (in_tx, in_rx) = crossbeam::channel::bounded::<(usize, Vec<u8>)>(INBOUND_QUEUE);
    let mut subscribers = Vec::new();
    for (i, t) in in_topics.iter().enumerate() {
        let tx = in_tx.clone();
        let key = data_key(&run_id, t);
        subscribers.push(
            session
                .declare_subscriber(&key)
                .callback(move |sample| {
                    let _ = tx.send((i, sample.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(|e| anyhow!("zenoh: cannot subscribe to {key}: {e}"))?,
        );
    }
    drop(in_tx);

    let inbound = {
        let shared = Arc::clone(&shared);
        let run_id = run_id.clone();
        let in_topics = in_topics.clone();
        let theirs: Vec<Role> = there
            .iter()
            .copied()
            .filter(|r| Role::CORE.contains(r))
            .collect();
        std::thread::Builder::new()
            .name("inbound".into())
            .spawn(move || {
                let r = inbound_loop(&run_id, &in_topics, &in_rx, &shared, &theirs);
                if let Err(e) = &r {
                    shared.fail(format!("{e:#}"));
                }
                shared.stop.store(true, Ordering::Relaxed);
            })?
    };

    let result = outbound_loop(args, &session, &out_topics, &here, &there, &host, &shared);
    shared.stop.store(true, Ordering::Relaxed);
    let _ = inbound.join();
    drop(subscribers);
    let _ = session.close().wait();
    result?;
    if let Some(why) = shared.failure.lock().ok().and_then(|f| f.clone()) {
        bail!("{why}");
    }
    crate::say!("gateway: done");
    Ok(())
}

/// The time one message takes through the gateway's code on both sides, `rounds` times (what
/// `nrb-ipc-bench` reports): from its send on one bus to its arrival on another, a second run id
/// standing for the other host. On the way: the outbound side's receive, encoding and framing,
/// two zenoh sessions on loopback TCP with the gateway's configuration and key, and the inbound
/// side's decoding and send. Not on it: the gateways' thread wake-ups, which `nrb run` over two
/// hosts measures in the gateways' logs.
pub fn hop_times<T: Wire + ZeroCopySend + PartialEq>(
    topic: Topic<T>,
    m: &T,
    rounds: usize,
) -> anyhow::Result<Vec<Duration>> {
    const WAIT: Duration = Duration::from_secs(10);
    let key = new_key()?;
    let run_a = format!("hop-a-{}", std::process::id());
    let run_b = format!("hop-b-{}", std::process::id());
    let a = Bus::stand_in(&run_a, "hop-out")?;
    let b = Bus::stand_in(&run_b, "hop-in")?;
    let source = a.sender(topic)?;
    let out = Out {
        rx: a.receiver(topic)?,
        topic: topic.name,
    };
    let inn = In {
        tx: b.sender(topic)?,
        topic: topic.name,
    };
    let sink = b.receiver(topic)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let here = listen(&endpoint, &key, &run_a)?;
    let there = connect(&endpoint, &key)?;
    let data = data_key(&run_a, topic.name);
    let publisher = here
        .declare_publisher(data.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow!("zenoh: cannot declare {data}: {e}"))?;
    let (tx, rx) = crossbeam::channel::bounded::<Vec<u8>>(INBOUND_QUEUE);
    let _subscriber = there
        .declare_subscriber(&data)
        .callback(move |sample| {
            let _ = tx.send(sample.payload().to_bytes().into_owned());
        })
        .wait()
        .map_err(|e| anyhow!("zenoh: cannot subscribe to {data}: {e}"))?;
    let matched = Instant::now();
    while !publisher
        .matching_status()
        .wait()
        .map_err(|e| anyhow!("zenoh matching status: {e}"))?
        .matching()
    {
        if matched.elapsed() > WAIT {
            bail!("the second zenoh session did not match within {WAIT:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut times = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        let t0 = Instant::now();
        source.send(m)?;
        let mut sent = 0;
        while sent == 0 {
            out.drain(&mut |bytes, _| {
                sent += 1;
                publisher
                    .put(frame(&bytes))
                    .wait()
                    .map_err(|e| anyhow!("zenoh put on {}: {e}", topic.name))
            })?;
        }
        let framed = rx
            .recv_timeout(WAIT)
            .map_err(|e| anyhow!("nothing came through zenoh: {e}"))?;
        let (_, bytes) = framed
            .split_first_chunk::<8>()
            .ok_or_else(|| anyhow!("a framed message is cut"))?;
        inn.send(bytes)?;
        let got = loop {
            if let Some(got) = sink.try_recv()? {
                break got;
            }
            if t0.elapsed() > WAIT {
                bail!("the message did not reach the second bus");
            }
        };
        times.push(t0.elapsed());
        anyhow::ensure!(got == *m, "the message did not come through bit for bit");
    }
    drop(publisher);
    let _ = there.close().wait();
    let _ = here.close().wait();
    Ok(times)
}

fn parse_gateway_roles(names: &[String]) -> anyhow::Result<Vec<Role>> {
    names
        .iter()
        .map(|n| Role::from_name(n).ok_or_else(|| anyhow!("unknown role {n:?}")))
        .collect()
}

/// The bus side of what comes from the other host, and the stand-ins for its roles.
fn inbound_loop(
    run_id: &str,
    topics: &[&'static str],
    rx: &crossbeam::channel::Receiver<(usize, Vec<u8>)>,
    shared: &Shared,
    theirs: &[Role],
) -> anyhow::Result<()> {
    let bus = Bus::stand_in(run_id, "gateway-in")?;
    let senders = topics
        .iter()
        .map(|t| {
            topic::visit(t, MakeIn(&bus))
                .ok_or_else(|| anyhow!("unknown topic {t}"))?
                .map_err(Into::into)
        })
        .collect::<anyhow::Result<Vec<Box<dyn Inbound>>>>()?;
    let mut stand_ins: BTreeMap<Role, Bus> = BTreeMap::new();
    // Nothing from the other host reaches the bus before a stand-in for each of its roles is
    // there: a process here that waits for one of them must find it alive.
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        let remote = shared.remote.lock().map(|r| r.clone()).unwrap_or_default();
        for role in theirs {
            if remote.contains_key(role) && !stand_ins.contains_key(role) {
                stand_ins.insert(*role, Bus::stand_in(run_id, role.name())?);
            }
        }
        if theirs.iter().all(|r| stand_ins.contains_key(r)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut latency: Vec<Latency> = topics.iter().map(|_| Latency::default()).collect();
    let mut deliver = |i: usize, framed: &[u8]| -> anyhow::Result<()> {
        let (sent, bytes) = framed
            .split_first_chunk::<8>()
            .ok_or_else(|| anyhow!("a message on {} from the other host is cut", topics[i]))?;
        if senders[i].send(bytes)? {
            shared.ended.store(true, Ordering::Relaxed);
        }
        latency[i].add(unix_nanos().saturating_sub(u64::from_le_bytes(*sent)));
        Ok(())
    };
    let mut last_look = Instant::now();
    let result = loop {
        match rx.recv_timeout(LOOK) {
            Ok((i, bytes)) => {
                if let Err(e) = deliver(i, &bytes) {
                    break Err(e);
                }
                if last_look.elapsed() < LOOK {
                    continue;
                }
            }
            Err(crossbeam::channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam::channel::RecvTimeoutError::Disconnected) => break Ok(()),
        }
        last_look = Instant::now();
        if shared.stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        let remote = shared.remote.lock().map(|r| r.clone()).unwrap_or_default();
        let gone: Vec<Role> = stand_ins
            .keys()
            .copied()
            .filter(|r| !remote.contains_key(r))
            .collect();
        for role in gone {
            // What it sent before it left is still on its way: deliver what is queued first.
            while let Ok((i, bytes)) = rx.recv_timeout(Duration::from_millis(20)) {
                deliver(i, &bytes)?;
            }
            stand_ins.remove(&role);
            if !shared.ended.load(Ordering::Relaxed) {
                let host = shared.hosts.lock().ok().and_then(|h| h.get(&role).cloned());
                shared.fail(format!(
                    "lost {role} on host {} (its process ended, or the host is unreachable)",
                    host.unwrap_or_else(|| "?".into())
                ));
            }
        }
        if stand_ins.is_empty() && shared.ended.load(Ordering::Relaxed) {
            // Every remote role has ended after the run did.
            shared.stop.store(true, Ordering::Relaxed);
        }
    };
    for (l, t) in latency.iter_mut().zip(topics) {
        if let Some(line) = l.line(t) {
            crate::say!("gateway: from the other host, {line}");
        }
    }
    result
}

/// The bus side of what goes to the other host, this host's liveliness tokens, and the start
/// barrier.
fn outbound_loop(
    args: &Args,
    session: &zenoh::Session,
    topics: &[&'static str],
    here: &[Role],
    there: &[Role],
    host: &str,
    shared: &Shared,
) -> anyhow::Result<()> {
    let run_id = &args.run;
    let bus = Bus::join(run_id, Role::Gateway.name())?;
    let receivers = topics
        .iter()
        .map(|t| {
            topic::visit(t, MakeOut(&bus))
                .ok_or_else(|| anyhow!("unknown topic {t}"))?
                .map_err(Into::into)
        })
        .collect::<anyhow::Result<Vec<Box<dyn Outbound>>>>()?;
    let mut publishers = Vec::new();
    for t in topics {
        let key = data_key(run_id, t);
        publishers.push(
            session
                .declare_publisher(key.clone())
                // Reliable is zenoh's default (choosing it is an unstable API).
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow!("zenoh: cannot declare {key}: {e}"))?,
        );
    }
    // The barrier's `ready`: this gateway's own where the sim is, and the forwarded ones.
    let sim_here = here.contains(&Role::Sim);
    let ready = bus.sender(topic::READY)?;
    let go = bus.receiver(topic::GO)?;
    let ready_index = topics.iter().position(|t| *t == topic::READY.name);
    let ours: Vec<Role> = here
        .iter()
        .copied()
        .filter(|r| Role::CORE.contains(r))
        .collect();
    let theirs: Vec<Role> = there
        .iter()
        .copied()
        .filter(|r| Role::CORE.contains(r))
        .collect();
    let mut tokens: BTreeMap<Role, zenoh::liveliness::LivelinessToken> = BTreeMap::new();
    let mut matched = false;
    let mut went = false;
    let mut seq = 0u64;
    let started = Instant::now();
    let deadline = Duration::try_from_secs_f64(args.join_timeout.unwrap_or(args.barrier_timeout))
        .unwrap_or(Duration::from_secs(60));
    let mut last_look = Instant::now() - LOOK;
    let mut waiting_said = Instant::now();
    let wakeables: Vec<&dyn Wakeable> = receivers.iter().map(|r| r.wakeable()).collect();
    bus.wait_loop(&wakeables, LOOK, || -> anyhow::Result<bool> {
        for (i, r) in receivers.iter().enumerate() {
            if Some(i) == ready_index && !(matched && tokens.len() == ours.len()) {
                // Held back until the other host can receive everything.
                r.drain(&mut |_, _| Ok(()))?;
                continue;
            }
            let publisher = &publishers[i];
            r.drain(&mut |bytes, ends| {
                if ends {
                    shared.ended.store(true, Ordering::Relaxed);
                }
                publisher
                    .put(frame(&bytes))
                    .wait()
                    .map_err(|e| anyhow!("zenoh put on {}: {e}", topics[i]))
            })?;
        }
        if shared.stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        if bus.termination_requested() {
            shared.stop.store(true, Ordering::Relaxed);
            return Ok(false);
        }
        bus.beat()?;
        if last_look.elapsed() < LOOK {
            return Ok(true);
        }
        last_look = Instant::now();
        // This host's roles: a token for each one alive.
        let missing = bus.missing(&ours)?;
        for role in &ours {
            let alive = !missing.contains(role);
            if alive && !tokens.contains_key(role) {
                let key = alive_key(run_id, *role, host);
                let token = session
                    .liveliness()
                    .declare_token(&key)
                    .wait()
                    .map_err(|e| anyhow!("zenoh: cannot declare {key}: {e}"))?;
                tokens.insert(*role, token);
            } else if !alive {
                tokens.remove(role);
            }
        }
        if !matched {
            let mut all = true;
            for p in &publishers {
                all &= p
                    .matching_status()
                    .wait()
                    .map_err(|e| anyhow!("zenoh matching status: {e}"))?
                    .matching();
            }
            matched = all;
            if matched {
                crate::say!("gateway: the other host is connected");
            } else if started.elapsed() > deadline {
                bail!(
                    "no host joined within {:.0} s (roles {})",
                    deadline.as_secs_f64(),
                    nrb_bus::role_names(&theirs)
                );
            } else if waiting_said.elapsed() > Duration::from_secs(5) {
                waiting_said = Instant::now();
                crate::say!("gateway: waiting for the other host");
            }
        }
        if matched && sim_here && !went {
            ready.send(&Heartbeat {
                process: Role::Gateway.code(),
                _reserved: 0,
                seq,
            })?;
            seq += 1;
            went = go.try_recv()?.is_some();
        }
        // The end: nothing of the loop alive on either host.
        let remote_alive = shared
            .remote
            .lock()
            .map(|r| r.keys().any(|k| theirs.contains(k)))
            .unwrap_or(false);
        if went_or_joined(went, shared) && tokens.is_empty() && !remote_alive {
            return Ok(false);
        }
        Ok(true)
    })
}

/// Whether the run got under way (so that nothing alive means it is over, not that it has not
/// started yet).
fn went_or_joined(went: bool, shared: &Shared) -> bool {
    went || shared.ended.load(Ordering::Relaxed)
}

/// Checks `--remote` / `--roles` names: roles of the loop only.
pub fn parse_loop_roles(names: &[String]) -> anyhow::Result<Vec<Role>> {
    let roles = parse_gateway_roles(names)?;
    for r in &roles {
        if !Role::CORE.contains(r) {
            bail!(
                "{r} cannot run on another host (only {})",
                nrb_bus::role_names(&Role::CORE)
            );
        }
    }
    Ok(roles)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_end_markers_are_the_terminal_event_and_the_end_step_only() {
        let mut e = SimEvent {
            t: 5,
            kind: EventKind::Running.code(),
            obstacle: -1,
            clearance: 1.0,
        };
        assert!(!ends_run(topic::EVENT.name, &e));
        e.kind = EventKind::Collision.code();
        assert!(ends_run(topic::EVENT.name, &e));
        let mut y = Measurement {
            t: 5,
            len: 0,
            _reserved: 0,
            y: [0.0; nrb_bus::msg::MAX_OUTPUTS],
        };
        assert!(!ends_run(topic::MEASUREMENT.name, &y));
        y.t = END;
        assert!(ends_run(topic::MEASUREMENT.name, &y));
        assert!(!ends_run(topic::ESTIMATE.name, &y), "not an estimate");
    }
}
