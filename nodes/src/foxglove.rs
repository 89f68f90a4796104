//! The Foxglove WebSocket server: a run's channels (the recording's topics, encodings and JSON
//! schemas, `/foxglove/scene` included) over the Foxglove WebSocket protocol, live from a run
//! (the `foxglove` process, `nrb run --foxglove`) or from a recording (`nrb play`, through
//! [`Server`]). Read-only: the server declares no capability that lets a client publish, set
//! parameters or call services, so the SDK refuses each of them. The live process is fed the way
//! the zenoh bridge is: the bus side moves each message into a bounded queue and counts what it
//! has to drop, and the serving thread encodes, paints the scene and sends, so a slow or stalled
//! client never slows the loop (the bus side, which the loop waits for when its queues are full,
//! does no more than a move per message); each client has its own backlog in the server, which
//! drops its oldest messages when that client falls behind.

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
use nrb_bus::{Bus, Message, Role};

use crate::observe::{Observer, Seen};
use crate::recorder::{self, ScenarioRecord};
use crate::scene::{self, Part};
use crate::{Args, announce_within, load_scenario};

/// The default address (docs/design.md §7).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages waiting for the serving thread before the live server starts dropping
/// (`--foxglove-queue`).
pub const DEFAULT_QUEUE: u32 = 4096;

/// Messages the server holds for each client: a client further behind loses the oldest. About
/// 190 steps of a run (some 5.4 messages a step): 38 s of a `--realtime` run at dt = 0.2 s, a
/// few tens of milliseconds at the loop's full speed. The SDK's own default.
pub const CLIENT_BACKLOG: usize = 1024;

/// How long the serving thread may go on taking what is queued once the run has ended.
const DRAIN: Duration = Duration::from_secs(1);

/// How long the server stays up after the run while a client is connected: what it logged last
/// is still in the clients' backlogs (which the SDK does not let us watch), and stopping the
/// server drops it. A client that has taken the end of the run and leaves ends the wait.
pub const LINGER: Duration = Duration::from_secs(5);

/// How long stopping waits for the clients to take their close. The SDK sends each a close
/// frame and waits for it to be written; to a client that never reads, it never is.
const CLOSE_WAIT: Duration = Duration::from_secs(1);

/// The nice value of the live server's sending thread and of its runtime's threads: on a
/// loaded machine the loop's processes go first, and the bounded queue (drops counted) takes the
/// difference. On Linux a nice value is a thread's own, so the thread that drains the bus (whose
/// full queues the loop would wait for) keeps its priority.
const VIEWER_NICE: i32 = 19;

fn lower_priority() {
    // Best effort: a thread that stays at its priority only competes with the loop as before.
    let _ = rustix::process::setpriority_process(None, VIEWER_NICE);
}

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
    /// Run the server's threads at the lowest CPU priority (the live server).
    pub low_priority: bool,
}

impl std::fmt::Debug for Options {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Options")
            .field("playback", &self.playback)
            .field("listener", &self.listener.is_some())
            .field("backlog", &self.backlog)
            .field("low_priority", &self.low_priority)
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
        let mut runtime = tokio::runtime::Builder::new_multi_thread();
        runtime
            .worker_threads(1)
            .thread_name("foxglove")
            .enable_all();
        if options.low_priority {
            runtime.on_thread_start(lower_priority);
        }
        let runtime = runtime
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

    /// Closes every connection and waits for the server's tasks, at most [`CLOSE_WAIT`].
    /// Returns whether every client took its close; those that did not are cut off (their
    /// connections dropped with the runtime).
    pub fn stop(mut self) -> bool {
        self.shutdown()
    }

    fn shutdown(&mut self) -> bool {
        let mut closed = true;
        if let (Some(h), Some(rt)) = (self.handle.take(), self.runtime.as_ref()) {
            let wait = h.stop().wait();
            closed = rt.block_on(async { tokio::time::timeout(CLOSE_WAIT, wait).await.is_ok() });
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(1));
        }
        closed
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The SDK reports a client that fell behind (and lost its oldest messages) and its other
/// troubles only in its log: those lines go to the process's standard error (the live server's
/// log, `nrb play`'s terminal), and the first of the former sets the flag the summary reads.
/// Once per process: it installs the process's log hook.
pub fn hear_sdk(fell_behind: Arc<AtomicBool>) {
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
    let s = Summary {
        dropped,
        published,
        fell_behind,
    };
    format!("foxglove: done, {s}")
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

/// As `nrb run`'s summary says it: `N of M messages dropped in the queue[; a client fell …]`.
impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} of {} messages dropped in the queue",
            self.dropped, self.published
        )?;
        if self.fell_behind {
            write!(f, "; a client fell behind and lost its oldest messages")?;
        }
        Ok(())
    }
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

/// One message for the serving thread, which encodes it (and paints the scene from it): the bus
/// side only moves it into the queue, so it drains the bus as fast as the bus fills.
// Nearly every item is a bus message: boxing it would add an allocation per message to the
// thread the loop waits for, to save space only in the one scenario item.
#[allow(clippy::large_enum_variant)]
enum Item {
    /// The `/scenario` record, as the recorder writes it.
    Scenario(Vec<u8>),
    /// A bus message and when it was taken off the bus (ns since the epoch).
    Bus(Message, u64),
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
            low_priority: true,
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
    let t0 = recorder::now_ns();
    let serving = {
        let (server, resend, drops) =
            (Arc::clone(&server), Arc::clone(&resend), Arc::clone(&drops));
        let drain_until = Arc::clone(&drain_until);
        let latched = latched.clone();
        let s = s.clone();
        std::thread::Builder::new()
            .name("foxglove-send".into())
            .spawn(move || -> anyhow::Result<()> {
                lower_priority();
                let mut painter = scene::Painter::new(&s);
                // The last message of each latched channel (of each part, for the scene).
                let mut last: Vec<Vec<Kept>> = latched.iter().map(|_| Vec::new()).collect();
                let serve = |last: &mut Vec<Vec<Kept>>,
                             channel: usize,
                             part: Option<Part>,
                             bytes: Vec<u8>,
                             t: u64| {
                    server.log(channel, &bytes, t);
                    if latched[channel] {
                        let kept = &mut last[channel];
                        kept.retain(|(p, _, _)| *p != part);
                        kept.push((part, bytes, t));
                    }
                };
                serve(
                    &mut last,
                    scene_channel,
                    Some(Part::World),
                    serde_json::to_vec(&painter.start(t0))?,
                    t0,
                );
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
                    let (m, t) = match item {
                        Item::Scenario(bytes) => {
                            serve(&mut last, scenario_channel, None, bytes, t0);
                            continue;
                        }
                        Item::Bus(m, t) => (m, t),
                    };
                    let channel = topic_channel[m.index()];
                    // Encoded only for a subscriber, or to be sent again to a late one.
                    if latched[channel] || server.wanted(channel) {
                        serve(&mut last, channel, None, m.json_bytes(), t);
                    }
                    let live = server.wanted(scene_channel);
                    painter.feed(&m, t, live, |part, u| {
                        serve(
                            &mut last,
                            scene_channel,
                            Some(part),
                            serde_json::to_vec(&u)?,
                            t,
                        );
                        Ok(())
                    })?;
                }
                Ok(())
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
    let record = ScenarioRecord::new(&s, &toml, args.seed(&s))?;
    send(Item::Scenario(serde_json::to_vec(&record)?));

    announce_within(&bus, Role::Foxglove, args.barrier())?;
    observer.watch(&bus, |seen| {
        if let Seen::Message(m) = seen {
            send(Item::Bus(m, recorder::now_ns()));
        }
        Ok(())
    })?;
    if let Ok(mut d) = drain_until.lock() {
        *d = Some(Instant::now() + DRAIN);
    }
    drop(tx);
    serving
        .join()
        .map_err(|_| anyhow!("the Foxglove sending thread panicked"))??;
    let linger = Instant::now() + LINGER;
    while server.clients() > 0 && Instant::now() < linger {
        std::thread::sleep(Duration::from_millis(20));
    }
    let closed = match Arc::try_unwrap(server) {
        Ok(server) => server.stop(),
        Err(_) => bail!("the Foxglove server is still in use"),
    };
    if !closed {
        crate::say!("a client took no close within {CLOSE_WAIT:?}: its connection was cut");
    }
    // A client that could not take its close had not read what was sent before it either.
    crate::say!(
        "{}",
        summary_line(
            drops.load(Ordering::Relaxed),
            published,
            fell_behind.load(Ordering::Relaxed) || !closed
        )
    );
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

    /// A WebSocket client by hand, so that its receive buffer can be made small: it connects,
    /// subscribes to the one channel and never reads again.
    fn stalled_client(addr: SocketAddr) -> std::net::TcpStream {
        use std::io::{Read, Write};
        let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None)
            .expect("socket");
        sock.set_recv_buffer_size(4096).expect("SO_RCVBUF");
        sock.connect(&addr.into()).expect("connect");
        let mut s: std::net::TcpStream = sock.into();
        write!(
            s,
            "GET / HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        )
        .expect("upgrade request");
        // The answer, then frames (a server's are unmasked) until the advertisement.
        let mut buf = Vec::new();
        let mut chunk = [0u8; 4096];
        let mut at = None;
        let channel = loop {
            let n = s.read(&mut chunk).expect("read");
            assert!(
                n > 0,
                "the server closed: {}",
                String::from_utf8_lossy(&buf)
            );
            buf.extend_from_slice(&chunk[..n]);
            let start = match at {
                Some(a) => a,
                None => match buf.windows(4).position(|w| w == b"\r\n\r\n") {
                    Some(p) => {
                        assert!(buf.starts_with(b"HTTP/1.1 101"), "{buf:?}");
                        p + 4
                    }
                    None => continue,
                },
            };
            let mut p = start;
            let mut found = None;
            while buf.len() >= p + 2 {
                let (op, len7) = (buf[p] & 0x0f, usize::from(buf[p + 1] & 0x7f));
                let (len, head) = match len7 {
                    126 if buf.len() >= p + 4 => {
                        (usize::from(u16::from_be_bytes([buf[p + 2], buf[p + 3]])), 4)
                    }
                    127 if buf.len() >= p + 10 => {
                        let b: [u8; 8] = buf[p + 2..p + 10].try_into().expect("8 bytes");
                        (usize::try_from(u64::from_be_bytes(b)).expect("length"), 10)
                    }
                    126 | 127 => break,
                    n => (n, 2),
                };
                if buf.len() < p + head + len {
                    break;
                }
                let payload = &buf[p + head..p + head + len];
                if op == 1 {
                    let v: serde_json::Value = serde_json::from_slice(payload).expect("json");
                    if v["op"] == "advertise" {
                        found = v["channels"][0]["id"].as_u64();
                    }
                }
                p += head + len;
            }
            at = Some(p);
            if let Some(id) = found {
                break id;
            }
        };
        let sub =
            format!(r#"{{"op":"subscribe","subscriptions":[{{"id":1,"channelId":{channel}}}]}}"#);
        // Masked with the zero key, which leaves the payload as it is.
        let mut frame = vec![0x81, 0x80 | u8::try_from(sub.len()).expect("short")];
        frame.extend_from_slice(&[0, 0, 0, 0]);
        frame.extend_from_slice(sub.as_bytes());
        s.write_all(&frame).expect("subscribe");
        s
    }

    #[test]
    fn a_client_that_never_reads_does_not_hold_the_stop() {
        let spec = Spec {
            topic: "/x".into(),
            encoding: "json".into(),
            schema_name: "x".into(),
            schema_encoding: "jsonschema".into(),
            schema: b"{}".to_vec(),
        };
        let server = Server::start("127.0.0.1:0", &[spec], Options::default()).expect("start");
        let _client = stalled_client(server.addr());
        while !server.wanted(0) {
            std::thread::sleep(Duration::from_millis(5));
        }
        // Far more than the kernel's buffers (4 KiB to receive, at most 4 MiB to send) and the
        // client's backlog hold: the socket is full, and the close frame cannot be written.
        let msg = vec![b' '; 16 * 1024];
        for i in 0..2000u64 {
            server.log(0, &msg, i);
            if i % 100 == 0 {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(server.stop()));
        let closed = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("stop did not return with a client that never reads");
        assert!(!closed, "the stalled client took its close");
    }
}
