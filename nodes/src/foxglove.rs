//! The Foxglove WebSocket server: a run's channels (the recording's topics, encodings and JSON
//! schemas, `/foxglove/scene` included) over the Foxglove WebSocket protocol, live from a run
//! (the `foxglove` process, `nrb run --foxglove`) or from a recording (`nrb play`, through
//! [`Server`]). Read-only: the server declares no capability that lets a client publish, set
//! parameters or call services, so the SDK refuses each of them. The live process is fed the way
//! the zenoh bridge is: the bus side hands encoded messages to the serving thread through a
//! bounded queue and counts what it has to drop, so a slow or stalled client never slows the
//! loop; each client has its own backlog in the server, which drops its oldest messages when
//! that client falls behind.

use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow, bail};
use foxglove::websocket::{Capability, ChannelView, Client, ServerListener};
pub use foxglove::websocket::{
    PlaybackCommand, PlaybackControlRequest, PlaybackState, PlaybackStatus,
};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use nrb_bus::{Bus, BusError, EventKind, Message, Role};

use crate::observe::Observer;
use crate::recorder::{self, ScenarioRecord};
use crate::scene::{self, Part};
use crate::{Args, END, announce_within, load_scenario};

/// The default address (docs/design.md §7).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages waiting for the serving thread before the live server starts dropping
/// (`--foxglove-queue`).
pub const DEFAULT_QUEUE: u32 = 4096;

/// Messages the server holds for each client: a client further behind loses the oldest. About
/// two seconds of the loop at its fastest, and the SDK's own default.
pub const CLIENT_BACKLOG: usize = 1024;

/// How often the live server drains its queues (as the bridge: a topic's 64-message queue
/// fills in about 30 ms at the loop's fastest).
const POLL: Duration = Duration::from_millis(3);

/// How long the serving thread may go on taking what is queued once the run has ended.
const DRAIN: Duration = Duration::from_secs(1);

/// How long the server stays up after the run while a client is connected: what it logged last
/// is still in the clients' backlogs (which the SDK does not let us watch), and stopping the
/// server drops it. A client that has taken the end of the run and leaves ends the wait.
pub const LINGER: Duration = Duration::from_secs(5);

/// One channel as served: what an MCAP channel and its schema say of it.
#[derive(Debug, Clone)]
pub struct Spec {
    pub topic: String,
    pub encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema: Vec<u8>,
}

impl From<recorder::Channel> for Spec {
    fn from(c: recorder::Channel) -> Self {
        Self {
            topic: c.topic.to_string(),
            encoding: "json".to_string(),
            schema_name: c.schema_name.to_string(),
            schema_encoding: "jsonschema".to_string(),
            schema: c.schema.into_bytes(),
        }
    }
}

/// Splits `HOST:PORT` (an IPv6 host in brackets) and checks that it names an address: the host,
/// the port, and the first address it names.
pub fn parse_addr(addr: &str) -> anyhow::Result<(String, u16, SocketAddr)> {
    let (host, port) = addr
        .rsplit_once(':')
        .with_context(|| format!("the Foxglove address {addr:?} is not HOST:PORT"))?;
    let port: u16 = port
        .parse()
        .with_context(|| format!("the Foxglove address {addr:?}: {port:?} is not a port"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        bail!("the Foxglove address {addr:?} has no host");
    }
    let first = (host, port)
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .with_context(|| format!("the Foxglove address {addr:?}: unknown host {host:?}"))?;
    Ok((host.to_string(), port, first))
}

/// How a server reacts to its clients beyond serving them.
#[derive(Default)]
pub struct Options {
    /// The recording's time range: the server offers playback control (`nrb play`).
    pub playback: Option<(u64, u64)>,
    pub listener: Option<Arc<dyn ServerListener>>,
    /// Messages held for each client (default [`CLIENT_BACKLOG`]).
    pub backlog: Option<usize>,
}

impl std::fmt::Debug for Options {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Options")
            .field("playback", &self.playback)
            .field("listener", &self.listener.is_some())
            .field("backlog", &self.backlog)
            .finish()
    }
}

/// A running server with its channels, in the order they were given.
pub struct Server {
    // Dropped after the server, whose tasks run on it.
    runtime: Option<tokio::runtime::Runtime>,
    handle: Option<foxglove::WebSocketServerHandle>,
    // The channels live as long as their context.
    _ctx: Arc<Context>,
    channels: Vec<Arc<RawChannel>>,
    addr: SocketAddr,
}

impl std::fmt::Debug for Server {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server")
            .field("addr", &self.addr)
            .field("channels", &self.channels.len())
            .finish()
    }
}

impl Server {
    /// Listens on `addr` (port 0: one the system picks, see [`Server::addr`]) and advertises
    /// `channels` to every client.
    pub fn start(addr: &str, channels: &[Spec], options: Options) -> anyhow::Result<Self> {
        let (host, port, mut bound) = parse_addr(addr)?;
        // Its own runtime with one worker: the server's tasks are small, and the machine's
        // other core belongs to the loop.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("foxglove")
            .enable_all()
            .build()
            .context("cannot start the Foxglove server's runtime")?;
        let ctx = Context::new();
        let mut built = Vec::with_capacity(channels.len());
        for c in channels {
            let schema = Schema::new(
                c.schema_name.clone(),
                c.schema_encoding.clone(),
                c.schema.clone(),
            );
            let ch = ctx
                .channel_builder(c.topic.clone())
                .message_encoding(c.encoding.clone())
                .schema(schema)
                .build_raw()
                .map_err(|e| anyhow!("Foxglove channel {}: {e}", c.topic))?;
            built.push(ch);
        }
        let mut server = WebSocketServer::new()
            .name(format!("nrb {}", env!("CARGO_PKG_VERSION")))
            .bind(host, port)
            .context(&ctx)
            .tokio_runtime(runtime.handle())
            .message_backlog_size(options.backlog.unwrap_or(CLIENT_BACKLOG).max(1));
        if let Some((start, end)) = options.playback {
            server = server
                .capabilities([Capability::Time])
                .playback_time_range(start, end);
        }
        if let Some(l) = options.listener {
            server = server.listener(l);
        }
        let handle = server
            .start_blocking()
            .map_err(|e| anyhow!("cannot serve Foxglove on {addr}: {e}"))?;
        bound.set_port(handle.port());
        Ok(Self {
            runtime: Some(runtime),
            handle: Some(handle),
            _ctx: ctx,
            channels: built,
            addr: bound,
        })
    }

    /// The address clients connect to (`ws://ADDR`), with the port actually bound.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Whether some client subscribes to channel `i`.
    pub fn wanted(&self, i: usize) -> bool {
        self.channels.get(i).is_some_and(|c| c.has_sinks())
    }

    /// Sends `bytes` on channel `i` to its subscribers, logged at `t` (ns since the epoch).
    pub fn log(&self, i: usize, bytes: &[u8], t: u64) {
        if let Some(c) = self.channels.get(i) {
            c.log_with_meta(bytes, PartialMetadata::with_log_time(t));
        }
    }

    /// The channel index of `topic`.
    pub fn index(&self, topic: &str) -> Option<usize> {
        self.channels.iter().position(|c| c.topic() == topic)
    }

    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// The playback clock, to every client (servers with a time range only).
    pub fn time(&self, t: u64) {
        if let Some(h) = &self.handle {
            h.broadcast_time(t);
        }
    }

    /// The playback state, to every client (servers with a time range only).
    pub fn playback_state(&self, state: PlaybackState) {
        if let Some(h) = &self.handle {
            h.broadcast_playback_state(state);
        }
    }

    /// Closes every connection and waits for the server's tasks.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(1));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The SDK reports a client that fell behind (and lost its oldest messages) and its other
/// troubles only in its log: those lines go to the process's log, and the first of the former
/// sets the flag the summary reads.
fn hear_sdk(fell_behind: Arc<AtomicBool>) {
    let loud = |level: &str| matches!(level, "ERROR" | "WARN");
    zenoh_util::init_log_with_callback(
        move |m| {
            m.target().starts_with("foxglove")
                && (loud(m.level().as_str()) || m.level().as_str() == "INFO")
        },
        move |r| {
            let Some(m) = r.message else { return };
            if m.contains("outbox for client") {
                if !fell_behind.swap(true, Ordering::Relaxed) {
                    crate::say!(
                        "foxglove: a client fell behind; the server drops its oldest messages for it ({m})"
                    );
                }
            } else if loud(r.level.as_str()) {
                crate::say!("foxglove: {m}");
            }
        },
    );
}

/// The live server's last line, which `nrb run`'s summary reads back (`parse_summary`).
fn summary_line(dropped: u64, published: u64, fell_behind: bool) -> String {
    format!(
        "foxglove: done, {dropped} of {published} messages dropped in the queue{}",
        if fell_behind {
            "; a client fell behind and lost its oldest messages"
        } else {
            ""
        }
    )
}

/// What the live server's last line says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Summary {
    /// Messages its queue could not take.
    pub dropped: u64,
    pub published: u64,
    /// Some client fell behind and lost its oldest messages.
    pub fell_behind: bool,
}

pub fn parse_summary(line: &str) -> Option<Summary> {
    let rest = line.strip_prefix("foxglove: done, ")?;
    let (dropped, rest) = rest.split_once(" of ")?;
    let (published, rest) = rest.split_once(' ')?;
    Some(Summary {
        dropped: dropped.parse().ok()?,
        published: published.parse().ok()?,
        fell_behind: rest.contains("fell behind"),
    })
}

/// The live server's first line: where to connect.
pub fn serving_line(addr: SocketAddr) -> String {
    format!("foxglove: serving ws://{addr}")
}

/// The address of a `serving_line`.
pub fn parse_serving(line: &str) -> Option<String> {
    Some(
        line.strip_prefix("foxglove: serving ws://")?
            .trim()
            .to_string(),
    )
}

/// Channels whose last message a client that subscribes late is sent again: what describes the
/// run rather than its moment (the scenario, the plan, the scene's parts).
const LATCHED: [&str; 4] = [
    recorder::SCENARIO_TOPIC,
    nrb_bus::topic::TREE.mcap,
    nrb_bus::topic::TRAJECTORY.mcap,
    scene::TOPIC,
];

/// A latched message kept for late subscribers: its scene part, bytes and log time.
type Kept = (Option<Part>, Vec<u8>, u64);

/// One message for the serving thread.
struct Item {
    channel: usize,
    /// For the scene: the part it redraws (each part's last is sent again).
    part: Option<Part>,
    bytes: Vec<u8>,
    t: u64,
}

/// Which channels a client has just subscribed to, for the serving thread to send their
/// latched messages again (the server's callbacks must not block, so they only mark).
#[derive(Debug)]
pub struct Subscribed {
    topics: Vec<String>,
    marks: Vec<AtomicBool>,
}

impl Subscribed {
    pub fn new(specs: &[Spec]) -> Self {
        Self {
            topics: specs.iter().map(|c| c.topic.clone()).collect(),
            marks: specs.iter().map(|_| AtomicBool::new(false)).collect(),
        }
    }

    /// Whether channel `i` got a subscriber since the last call (and clears the mark).
    pub fn take(&self, i: usize) -> bool {
        self.marks
            .get(i)
            .is_some_and(|m| m.swap(false, Ordering::Relaxed))
    }

    pub fn len(&self) -> usize {
        self.marks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.marks.is_empty()
    }
}

/// What a player (`nrb play`) hears of its clients.
pub trait Player: Send + Sync {
    /// A client's play, pause, speed or seek: the new state, which every client is sent.
    fn control(&self, r: PlaybackControlRequest) -> PlaybackState;
    /// A client connected.
    fn connected(&self);
}

/// The server's listener: marks subscriptions, and hands playback control to the player.
pub struct Listener {
    pub subscribed: Arc<Subscribed>,
    pub player: Option<Arc<dyn Player>>,
}

impl std::fmt::Debug for Listener {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Listener")
            .field("subscribed", &self.subscribed)
            .field("player", &self.player.is_some())
            .finish()
    }
}

impl ServerListener for Listener {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        let s = &self.subscribed;
        if let Some(i) = s.topics.iter().position(|t| t == channel.topic()) {
            s.marks[i].store(true, Ordering::Relaxed);
        }
    }

    fn on_playback_control_request(&self, r: PlaybackControlRequest) -> Option<PlaybackState> {
        self.player.as_ref().map(|p| p.control(r))
    }

    fn on_client_connect(&self) {
        if let Some(p) = &self.player {
            p.connected();
        }
    }
}

/// Whether a channel is latched (see [`LATCHED`]).
pub fn latched(topic: &str) -> bool {
    LATCHED.contains(&topic)
}

/// The `foxglove` process of `nrb run --foxglove`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let toml = std::fs::read_to_string(&args.scenario)
        .with_context(|| format!("cannot read scenario file {}", args.scenario.display()))?;
    let addr = args.foxglove.clone().unwrap_or(DEFAULT_ADDR.to_string());
    let fell_behind = Arc::new(AtomicBool::new(false));
    hear_sdk(Arc::clone(&fell_behind));

    let specs: Vec<Spec> = recorder::channels().into_iter().map(Spec::from).collect();
    let latched: Vec<bool> = specs.iter().map(|c| self::latched(&c.topic)).collect();
    let resend = Arc::new(Subscribed::new(&specs));
    let listener: Arc<dyn ServerListener> = Arc::new(Listener {
        subscribed: Arc::clone(&resend),
        player: None,
    });
    let server = Arc::new(Server::start(
        &addr,
        &specs,
        Options {
            playback: None,
            listener: Some(listener),
            backlog: Some(args.foxglove_backlog),
        },
    )?);
    crate::say!("{}", serving_line(server.addr()));
    let channel_of = |topic: &str| {
        server
            .index(topic)
            .with_context(|| format!("no Foxglove channel {topic}"))
    };
    let scenario_channel = channel_of(recorder::SCENARIO_TOPIC)?;
    let scene_channel = channel_of(scene::TOPIC)?;
    let topic_channel: Vec<usize> = nrb_bus::topic::RECORDED
        .iter()
        .map(|t| channel_of(t.mcap))
        .collect::<anyhow::Result<_>>()?;

    let bus = Bus::join(&args.run, Role::Foxglove.name())?;
    // Polled, as the bridge: a woken server would cost the loop a notification per message.
    let observer = Observer::subscribe_polled(&bus)?;

    let (tx, rx) = crossbeam::channel::bounded::<Item>(args.foxglove_queue.max(1) as usize);
    let drops = Arc::new(AtomicU64::new(0));
    let drain_until: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let serving = {
        let (server, resend, drops) =
            (Arc::clone(&server), Arc::clone(&resend), Arc::clone(&drops));
        let drain_until = Arc::clone(&drain_until);
        let latched = latched.clone();
        std::thread::Builder::new()
            .name("foxglove-send".into())
            .spawn(move || {
                // The last message of each latched channel (of each part, for the scene).
                let mut last: Vec<Vec<Kept>> = latched.iter().map(|_| Vec::new()).collect();
                loop {
                    let item = rx.recv_timeout(Duration::from_millis(50));
                    for (i, kept) in last.iter().enumerate() {
                        if resend.take(i) {
                            for (_, bytes, t) in kept {
                                server.log(i, bytes, *t);
                            }
                        }
                    }
                    let item = match item {
                        Ok(item) => item,
                        Err(crossbeam::channel::RecvTimeoutError::Timeout) => continue,
                        Err(crossbeam::channel::RecvTimeoutError::Disconnected) => break,
                    };
                    let late = drain_until
                        .lock()
                        .ok()
                        .and_then(|d| *d)
                        .is_some_and(|d| Instant::now() >= d);
                    if late {
                        let left = 1 + rx.try_iter().count() as u64;
                        drops.fetch_add(left, Ordering::Relaxed);
                        break;
                    }
                    server.log(item.channel, &item.bytes, item.t);
                    if latched[item.channel] {
                        let kept = &mut last[item.channel];
                        kept.retain(|(p, _, _)| *p != item.part);
                        kept.push((item.part, item.bytes, item.t));
                    }
                }
            })
            .context("cannot start the Foxglove sending thread")?
    };
    let mut published = 0u64;
    let mut send = |item: Item| {
        published += 1;
        if tx.try_send(item).is_err() {
            drops.fetch_add(1, Ordering::Relaxed);
        }
    };
    let t0 = recorder::now_ns();
    let record = ScenarioRecord {
        scenario: serde_json::to_value(&s)?,
        toml,
        seed: args.seed(&s),
    };
    send(Item {
        channel: scenario_channel,
        part: None,
        bytes: serde_json::to_vec(&record)?,
        t: t0,
    });
    let mut painter = scene::Painter::new(&s);
    send(Item {
        channel: scene_channel,
        part: Some(Part::World),
        bytes: serde_json::to_vec(&painter.start(t0))?,
        t: t0,
    });

    announce_within(&bus, Role::Foxglove, args.barrier())?;
    let (mut ended_estimates, mut ended_events) = (false, false);
    let mut last_check = Instant::now();
    let mut pass = || -> anyhow::Result<bool> {
        observer.drain(|m| {
            match &m {
                Message::Estimate(e) if e.t == END => ended_estimates = true,
                Message::Event(e) => ended_events |= e.kind().is_none_or(EventKind::is_terminal),
                _ => {}
            }
            let t = recorder::now_ns();
            let channel = topic_channel[m.index()];
            // Encoded only for a subscriber, or to be sent again to a late one.
            if latched[channel] || server.wanted(channel) {
                send(Item {
                    channel,
                    part: None,
                    bytes: m.json_bytes(),
                    t,
                });
            }
            let live = server.wanted(scene_channel);
            painter.feed(&m, t, live, |part, v| {
                send(Item {
                    channel: scene_channel,
                    part: Some(part),
                    bytes: serde_json::to_vec(&v)?,
                    t,
                });
                Ok(())
            })
        })?;
        Ok(ended_estimates && ended_events)
    };
    let mut step = || -> anyhow::Result<bool> {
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
                pass()?;
                return Ok(false);
            }
        }
        Ok(true)
    };
    while step()? {
        std::thread::sleep(POLL);
    }
    if let Ok(mut d) = drain_until.lock() {
        *d = Some(Instant::now() + DRAIN);
    }
    drop(tx);
    serving
        .join()
        .map_err(|_| anyhow!("the Foxglove sending thread panicked"))?;
    let linger = Instant::now() + LINGER;
    while server.clients() > 0 && Instant::now() < linger {
        std::thread::sleep(Duration::from_millis(20));
    }
    crate::say!(
        "{}",
        summary_line(
            drops.load(Ordering::Relaxed),
            published,
            fell_behind.load(Ordering::Relaxed)
        )
    );
    match Arc::try_unwrap(server) {
        Ok(server) => server.stop(),
        Err(_) => bail!("the Foxglove server is still in use"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_line_reads_back() {
        for (d, p, f) in [(0, 0, false), (3, 1200, true)] {
            let s = parse_summary(&summary_line(d, p, f)).unwrap();
            assert_eq!((s.dropped, s.published, s.fell_behind), (d, p, f));
        }
        let a: SocketAddr = "127.0.0.1:8765".parse().unwrap();
        assert_eq!(
            parse_serving(&serving_line(a)).as_deref(),
            Some("127.0.0.1:8765")
        );
    }

    #[test]
    fn a_bad_address_is_named() {
        assert_eq!(parse_addr("127.0.0.1:8765").unwrap().1, 8765);
        assert_eq!(parse_addr("[::1]:0").unwrap().0, "::1");
        for (bad, says) in [
            ("8765", "is not HOST:PORT"),
            ("127.0.0.1:http", "is not a port"),
            ("127.0.0.1:70000", "is not a port"),
            (":8765", "has no host"),
        ] {
            let e = parse_addr(bad).unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
