//! `Bus`, `Sender`, `Receiver`: typed iceoryx2 publish-subscribe, each topic paired with an event
//! service of the same name so that a receiver *sleeps* until a sample is announced (no polling).
//!
//! Every run has its own namespace: its services are `<run id>/<topic>` and its nodes
//! `<run id>/<process>`, all in one iceoryx2 domain (prefix `nrb_`), so two runs on one machine
//! never see each other, and whatever a killed run left behind is removed by the dead-node
//! cleanup of the next process that joins any run, and a receiver that must see every message gets lossless delivery: safe overflow
//! off, so a full queue makes the sender wait instead of overwriting.

use std::cell::Cell;
use std::fmt::Debug;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::BackpressureAction;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::messaging_pattern::MessagingPattern;
use iceoryx2::service::service_hash::ServiceHash;

use crate::codes::Role;
use crate::msg::Heartbeat;
use crate::topic::{self, Topic};

/// Queue depth per receiver: the lockstep loop has at most one message per topic in flight, the
/// rest is slack for recorders that fall behind briefly.
const BUFFER: usize = 64;

/// Queue depth of a topic: large messages (the reference, the tree) come once per planning round,
/// and a deep queue of them would reserve hundreds of megabytes of shared memory.
fn buffer_for<T>() -> usize {
    if std::mem::size_of::<T>() > 64 * 1024 {
        4
    } else {
        BUFFER
    }
}

/// How long a receiver sleeps between liveness checks of the peers it waits for: a peer that dies
/// is noticed within about this long.
const SLICE: Duration = Duration::from_millis(100);

/// How long a receiver polls before it sleeps in the kernel.
const SPIN: Duration = Duration::from_micros(20);

/// How often a process says it is alive on `heartbeat`.
const HEARTBEAT_PERIOD: Duration = Duration::from_millis(200);

/// A blocked sender checks whether a node of the run died at most this often.
const BACKPRESSURE_CHECK: Duration = Duration::from_millis(100);

/// Role names joined for a message.
pub fn role_names(roles: &[Role]) -> String {
    roles
        .iter()
        .map(|r| r.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// iceoryx2's global configuration (a user's `iceoryx2.toml` if there is one, else its
/// defaults), loaded once without the warning iceoryx2 logs when there is no file. Every node
/// uses exactly this one: iceoryx2 removes a dead node whose details are gone (a process killed
/// while it started or cleaned up) with the global configuration, so a node made with any other
/// would stay in /dev/shm and /tmp/iceoryx2 for good.
fn iceoryx2_config() -> &'static Config {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| {
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
        let _ = Config::global_config();
        iceoryx2::prelude::set_log_level_from_env_or_default();
    });
    Config::global_config()
}

/// Latched: iceoryx2's signal handler reports SIGINT / SIGTERM once, and several loops ask.
static TERMINATION: AtomicBool = AtomicBool::new(false);

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    #[error("invalid run id {0:?}: use letters, digits, '-' and '_'")]
    RunId(String),
    #[error("iceoryx2: {context}: {message}")]
    Ipc { context: String, message: String },
    #[error(
        "{process}: lost {peers} while waiting on `{topic}` (the process exited or was killed)"
    )]
    PeerLost {
        process: String,
        topic: String,
        peers: String,
    },
    #[error("{process}: a receiver of `{topic}` died with a full queue; message not delivered")]
    ReceiverDead { process: String, topic: String },
    #[error("{process}: stopped by SIGINT/SIGTERM")]
    Terminated { process: String },
}

fn ipc<E: Debug>(context: impl Into<String>) -> impl FnOnce(E) -> BusError {
    let context = context.into();
    move |e| BusError::Ipc {
        context,
        message: format!("{e:?}"),
    }
}

/// One process's connection to the bus of one run.
#[derive(Debug)]
pub struct Bus {
    node: Node<ipc::Service>,
    run_id: String,
    process: String,
    heartbeat: Option<Sender<Heartbeat>>,
    heartbeat_seq: Cell<u64>,
    last_beat: Cell<Instant>,
}

impl Bus {
    /// Joins the bus of run `run_id` as process `process`. Dead nodes of the run (processes
    /// killed earlier) are cleaned up first, so a SIGKILL never breaks the next start.
    pub fn join(run_id: &str, process: &str) -> Result<Self, BusError> {
        Self::join_node(run_id, process, true)
    }

    /// A node named `<run id>/<process>` that sends no heartbeat: the zenoh gateway holds one
    /// for each role that runs on the other host, so that the local processes' liveness checks
    /// (`Bus::missing`) see that role exactly as long as the other host says it is alive.
    pub fn stand_in(run_id: &str, process: &str) -> Result<Self, BusError> {
        Self::join_node(run_id, process, false)
    }

    fn join_node(run_id: &str, process: &str, heartbeat: bool) -> Result<Self, BusError> {
        if run_id.is_empty()
            || !run_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(BusError::RunId(run_id.to_string()));
        }
        // One domain for every run, iceoryx2's own: a per-run prefix would leave iceoryx2's
        // persistent node counter of each run behind in /dev/shm.
        let name = NodeName::new(&format!("{run_id}/{process}")).map_err(ipc("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(iceoryx2_config())
            .create::<ipc::Service>()
            .map_err(ipc(format!("create node {process}")))?;
        Node::<ipc::Service>::try_cleanup_dead_nodes(&node);
        let mut bus = Self {
            node,
            run_id: run_id.to_string(),
            process: process.to_string(),
            heartbeat: None,
            heartbeat_seq: Cell::new(0),
            last_beat: Cell::new(Instant::now()),
        };
        // Installs iceoryx2's handler now, so that a SIGTERM at any time is seen as a request
        // to stop (and the process leaves through its destructors) rather than killing it.
        bus.termination_requested();
        if heartbeat {
            bus.heartbeat = Some(bus.sender(topic::HEARTBEAT)?);
            bus.beat_now()?;
        }
        Ok(bus)
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    pub fn process(&self) -> &str {
        &self.process
    }

    /// Whether SIGINT or SIGTERM arrived (latched).
    pub fn termination_requested(&self) -> bool {
        if TERMINATION.load(Ordering::Relaxed) {
            return true;
        }
        if self.node.wait(Duration::ZERO).is_err() {
            TERMINATION.store(true, Ordering::Relaxed);
            return true;
        }
        false
    }

    /// `Err(Terminated)` once SIGINT or SIGTERM arrived.
    pub fn check_termination(&self) -> Result<(), BusError> {
        if self.termination_requested() {
            return Err(BusError::Terminated {
                process: self.process.clone(),
            });
        }
        Ok(())
    }

    fn beat_now(&self) -> Result<(), BusError> {
        if let Some(h) = &self.heartbeat {
            let seq = self.heartbeat_seq.get();
            h.send(&Heartbeat {
                process: Role::from_name(&self.process).unwrap_or(Role::Other).code(),
                _reserved: 0,
                seq,
            })?;
            self.heartbeat_seq.set(seq + 1);
        }
        self.last_beat.set(Instant::now());
        Ok(())
    }

    /// Sends this process's heartbeat if the last one is older than the heartbeat period, and
    /// reports a pending SIGINT/SIGTERM. Cheap enough to call every step.
    pub fn beat(&self) -> Result<(), BusError> {
        if self.last_beat.get().elapsed() >= HEARTBEAT_PERIOD {
            self.check_termination()?;
            self.beat_now()?;
        }
        Ok(())
    }

    /// The names of the processes of this run whose nodes are alive.
    pub fn alive(&self) -> Result<Vec<String>, BusError> {
        let mut names = Vec::new();
        let ours = format!("{}/", self.run_id);
        Node::<ipc::Service>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = state
                && let Some(d) = view.details()
                && let Some(name) = d.name().as_str().strip_prefix(&ours)
            {
                names.push(name.to_string());
            }
            CallbackProgression::Continue
        })
        .map_err(ipc("list nodes"))?;
        Ok(names)
    }

    /// Which of `peers` have no live node in this run.
    pub fn missing(&self, peers: &[Role]) -> Result<Vec<Role>, BusError> {
        let alive = self.alive()?;
        Ok(peers
            .iter()
            .copied()
            .filter(|p| !alive.iter().any(|a| a == p.name()))
            .collect())
    }

    /// Removes what dead processes of this run left behind (their nodes, ports, and services
    /// nobody else holds), through iceoryx2's own cleanup. Returns how many nodes were removed.
    pub fn cleanup_dead(&self) -> u64 {
        Node::<ipc::Service>::try_cleanup_dead_nodes(&self.node).cleanups
    }
}

/// Removes what is left of run `run_id` once none of its processes lives: its services (their
/// static configs in iceoryx2's directory and their segments in /dev/shm) and the nodes that
/// used them. Returns the paths removed.
///
/// iceoryx2's dead-node cleanup (`Bus::cleanup_dead`) removes what a process killed while it
/// ran left behind, but not what one killed while it created a service or cleaned up after
/// another leaves (iceoryx2 issues 1584 and 1967): a soak with random SIGKILLs left such files
/// after 2 of 24 runs. A run's services are known by the hashes of their names (the run id and a
/// topic of `topic.rs`), and its nodes by their details or by their tags of those services; a
/// dead node whose details are gone is removed whichever run it was of.
pub fn sweep_run(run_id: &str) -> Vec<String> {
    let config = iceoryx2_config();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    let root = std::path::PathBuf::from(text(config.global.root_path().as_bytes()));
    let prefix = text(config.global.prefix.as_bytes());
    let services = root.join(text(config.global.service.directory.as_bytes()));
    let nodes = root.join(text(config.global.node.directory.as_bytes()));
    let shm = std::path::Path::new("/dev/shm");
    let list = |dir: &std::path::Path| -> Vec<std::path::PathBuf> {
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .collect()
    };
    let name_of = |p: &std::path::Path| {
        p.file_name()
            .map_or(String::new(), |n| text(n.as_encoded_bytes()))
    };
    // Every service the run could have made: each topic as publish-subscribe and as event, by
    // iceoryx2's own hash of the name (the hash names all of a service's files).
    type Hasher = <ipc::Service as iceoryx2::service::Service>::ServiceNameHasher;
    let hashes: Vec<String> = topic::names()
        .filter_map(|t| ServiceName::new(&format!("{run_id}/{t}")).ok())
        .flat_map(|name| {
            [MessagingPattern::PublishSubscribe, MessagingPattern::Event].map(|pattern| {
                ServiceHash::new::<Hasher>(&name, pattern)
                    .as_str()
                    .to_string()
            })
        })
        .collect();
    let mut removed = Vec::new();
    let mut remove = |p: &std::path::Path| {
        let gone = if p.is_dir() {
            std::fs::remove_dir_all(p)
        } else {
            std::fs::remove_file(p)
        };
        if gone.is_ok() {
            removed.push(p.display().to_string());
        }
    };
    let node_name = format!("{run_id}/");
    // Dead nodes without details, of any run: iceoryx2 cannot remove them (it needs the details
    // to find their resources), and nothing can use them.
    let mut orphans: Vec<String> = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = &state
            && view.details().is_none()
        {
            orphans.push(view.id().value().to_string());
        }
        CallbackProgression::Continue
    });
    // A node dir without its monitor is one whose process died while it made the node (the
    // details come first) or removed it: gone for good once that process is.
    let monitor_suffix = text(config.global.node.monitor_suffix.as_bytes());
    let half_made = |dir: &std::path::Path, inside: &[std::path::PathBuf]| {
        let monitor = nodes.join(format!("{prefix}{}{monitor_suffix}", name_of(dir)));
        !monitor.exists()
            && inside.iter().any(|f| {
                std::fs::read_to_string(f).is_ok_and(|t| {
                    t.lines()
                        .find_map(|l| l.strip_prefix("process = "))
                        .and_then(|p| p.trim().parse::<u32>().ok())
                        .is_some_and(|pid| !std::path::Path::new(&format!("/proc/{pid}")).exists())
                })
            })
    };
    for dir in list(&nodes).into_iter().filter(|p| p.is_dir()) {
        let inside = list(&dir);
        let is_ours = orphans.contains(&name_of(&dir))
            || half_made(&dir, &inside)
            || inside.iter().any(|f| {
                let name = name_of(f);
                hashes.iter().any(|h| name.contains(h.as_str()))
                    || (name.ends_with(".details")
                        && std::fs::read(f).is_ok_and(|b| {
                            b.windows(node_name.len())
                                .any(|w| w == node_name.as_bytes())
                        }))
            });
        if is_ours {
            let id = name_of(&dir);
            for f in list(&nodes) {
                if name_of(&f).starts_with(&format!("{prefix}{id}.")) {
                    remove(&f);
                }
            }
            remove(&dir);
        }
    }
    for p in list(&services).into_iter().chain(list(shm)) {
        let name = name_of(&p);
        if hashes
            .iter()
            .any(|h| name.starts_with(&format!("{prefix}{h}")))
        {
            remove(&p);
        }
    }
    // A listener's wake-up socket (`<prefix><port>.event` in iceoryx2's directory, with its
    // `…_<port>.event_mgmt` segment) that no process has bound any more: its listener died
    // before iceoryx2 recorded it anywhere it cleans up. Bound sockets answer; a dead one
    // refuses at once, so a listener being made right now is never taken.
    let suffix = text(config.global.service.event_connection_suffix.as_bytes());
    for socket in list(&root) {
        let name = name_of(&socket);
        let Some(port) = name
            .strip_prefix(&prefix)
            .and_then(|n| n.strip_suffix(&suffix))
            .map(str::to_string)
        else {
            continue;
        };
        let refused = std::os::unix::net::UnixDatagram::unbound()
            .and_then(|s| s.connect(&socket))
            .is_err_and(|e| e.kind() == std::io::ErrorKind::ConnectionRefused);
        if refused {
            let mgmt = format!("_{port}{suffix}_mgmt");
            for p in list(shm) {
                let n = name_of(&p);
                if n.starts_with(&prefix) && n.ends_with(&mgmt) {
                    remove(&p);
                }
            }
            remove(&socket);
        }
    }
    removed
}

impl Bus {
    fn service_name(&self, topic: &str) -> Result<ServiceName, BusError> {
        if !topic::is_known(topic) {
            return Err(BusError::Ipc {
                context: format!("service name {topic}"),
                message: "not a topic of bus/src/topic.rs".into(),
            });
        }
        ServiceName::new(&format!("{}/{topic}", self.run_id))
            .map_err(ipc(format!("service name {topic}")))
    }

    fn event(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
        self.node
            .service_builder(&self.service_name(topic)?)
            .event()
            .max_notifiers(16)
            .max_listeners(16)
            .open_or_create()
            .map_err(ipc(format!("event service {topic}")))
    }

    fn pubsub<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        BusError,
    > {
        self.node
            .service_builder(&self.service_name(topic)?)
            .publish_subscribe::<T>()
            .max_publishers(16)
            .max_subscribers(16)
            .subscriber_max_buffer_size(buffer_for::<T>())
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(ipc(format!("publish-subscribe service {topic}")))
    }

    /// A sender on `topic`.
    pub fn sender<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        topic: Topic<T>,
    ) -> Result<Sender<T>, BusError> {
        let topic = topic.name;
        // A receiver that died with a full queue would block this sender for ever: while blocked,
        // look (at most every BACKPRESSURE_CHECK) for a dead node in the run, and give up then.
        let config = self.node.config().clone();
        let ours = format!("{}/", self.run_id);
        let last_check = Arc::new(AtomicU64::new(0));
        let handler = move |info: &iceoryx2::port::BackpressureInfo| {
            let ms = info.elapsed_time.as_millis() as u64;
            let step = BACKPRESSURE_CHECK.as_millis() as u64;
            if ms / step <= last_check.load(Ordering::Relaxed) {
                return BackpressureAction::Retry;
            }
            last_check.store(ms / step, Ordering::Relaxed);
            let mut dead = false;
            let _ = Node::<ipc::Service>::list(&config, |state| {
                if let NodeState::Dead(view) = state
                    && let Some(d) = view.details()
                {
                    dead |= d.name().as_str().starts_with(&ours);
                }
                CallbackProgression::Continue
            });
            if dead {
                BackpressureAction::DiscardDataAndFail
            } else {
                BackpressureAction::Retry
            }
        };
        let publisher = self
            .pubsub::<T>(topic)?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(handler)
            .create()
            .map_err(ipc(format!("publisher {topic}")))?;
        let notifier = self
            .event(topic)?
            .notifier_builder()
            .create()
            .map_err(ipc(format!("notifier {topic}")))?;
        Ok(Sender {
            publisher,
            notifier,
            topic: topic.to_string(),
            process: self.process.clone(),
        })
    }

    /// A receiver on `topic`. Messages sent before it exists are not delivered.
    pub fn receiver<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        topic: Topic<T>,
    ) -> Result<Receiver<T>, BusError> {
        self.make_receiver(topic, true)
    }

    /// A receiver on `topic` that is never woken: its owner looks with `try_recv` every few
    /// milliseconds. For a watcher that must drain a topic but need not answer at once (the
    /// zenoh bridge): a sender then notifies one listener fewer and wakes no process.
    pub fn polled_receiver<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        topic: Topic<T>,
    ) -> Result<Receiver<T>, BusError> {
        self.make_receiver(topic, false)
    }

    fn make_receiver<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        topic: Topic<T>,
        woken: bool,
    ) -> Result<Receiver<T>, BusError> {
        let topic = topic.name;
        let subscriber = self
            .pubsub::<T>(topic)?
            .subscriber_builder()
            .buffer_size(buffer_for::<T>())
            .create()
            .map_err(ipc(format!("subscriber {topic}")))?;
        let listener = if woken {
            Some(
                self.event(topic)?
                    .listener_builder()
                    .create()
                    .map_err(ipc(format!("listener {topic}")))?,
            )
        } else {
            None
        };
        Ok(Receiver {
            subscriber,
            listener,
            topic: topic.to_string(),
        })
    }
}

/// The sending end of a topic.
#[derive(Debug)]
pub struct Sender<T: ZeroCopySend + Debug + Copy + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    topic: String,
    process: String,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Sender<T> {
    /// Writes `msg` into shared memory and wakes the receivers. Returns how many received it.
    pub fn send(&self, msg: &T) -> Result<usize, BusError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(ipc(format!("loan on {}", self.topic)))?;
        let delivered = match sample.write_payload(*msg).send() {
            Ok(n) => n,
            Err(iceoryx2::port::SendError::UnableToDeliver) => {
                return Err(BusError::ReceiverDead {
                    process: self.process.clone(),
                    topic: self.topic.clone(),
                });
            }
            Err(e) => return Err(ipc(format!("send on {}", self.topic))(e)),
        };
        self.notifier
            .notify()
            .map_err(ipc(format!("notify on {}", self.topic)))?;
        Ok(delivered)
    }
}

/// A receiver that [`Bus::wait_loop`] can sleep on, whatever its message type.
pub trait Wakeable {
    /// `None` for a polled receiver (`Bus::polled_receiver`), which `wait_loop` does not wait on.
    fn listener(&self) -> Option<&Listener<ipc::Service>>;
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Wakeable for Receiver<T> {
    fn listener(&self) -> Option<&Listener<ipc::Service>> {
        self.listener.as_ref()
    }
}

impl Bus {
    /// Sleeps until any of `receivers` is announced or `tick` passes, then calls `on_wake`, for
    /// as long as it returns `Ok(true)`. For processes that serve many topics (the recorder, the
    /// bridge): one iceoryx2 WaitSet over all their event listeners, no polling.
    pub fn wait_loop<E: From<BusError>>(
        &self,
        receivers: &[&dyn Wakeable],
        tick: Duration,
        mut on_wake: impl FnMut() -> Result<bool, E>,
    ) -> Result<(), E> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(ipc("create waitset"))?;
        let mut guards = Vec::with_capacity(receivers.len());
        for l in receivers.iter().filter_map(|r| r.listener()) {
            guards.push(
                waitset
                    .attach_notification(l)
                    .map_err(ipc("attach to waitset"))?,
            );
        }
        loop {
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, tick)
                .map_err(ipc("wait on waitset"))?;
            for l in receivers.iter().filter_map(|r| r.listener()) {
                l.try_wait(|_| {}).map_err(ipc("drain listener"))?;
            }
            if !on_wake()? {
                return Ok(());
            }
        }
    }
}

/// The receiving end of a topic.
#[derive(Debug)]
pub struct Receiver<T: ZeroCopySend + Debug + Copy + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Option<Listener<ipc::Service>>,
    topic: String,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Receiver<T> {
    /// The next message if one is queued.
    pub fn try_recv(&self) -> Result<Option<T>, BusError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(ipc(format!("receive on {}", self.topic)))?
            .map(|s| *s.payload()))
    }

    /// The next message, sleeping until one is announced or `timeout` passes (`None` then).
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<T>, BusError> {
        let start = std::time::Instant::now();
        let deadline = start + timeout;
        // A peer in lockstep usually answers within tens of microseconds, while a kernel wake-up
        // through the event socket costs about 30 µs on this VM: look for the sample for a
        // moment before going to sleep.
        let spin_until = start + SPIN.min(timeout);
        loop {
            if let Some(m) = self.try_recv()? {
                return Ok(Some(m));
            }
            if std::time::Instant::now() >= spin_until {
                break;
            }
            std::thread::yield_now();
        }
        loop {
            if let Some(m) = self.try_recv()? {
                return Ok(Some(m));
            }
            let now = std::time::Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let Some(listener) = &self.listener else {
                // A polled receiver: nothing will wake it, so it looks again shortly.
                std::thread::sleep((deadline - now).min(Duration::from_millis(1)));
                continue;
            };
            // Sleeps in the kernel until a notification (or the timeout); the callback only drains.
            match listener.timed_wait(|_| {}, deadline - now) {
                Ok(_) => {}
                // A signal (SIGTERM, say) cut the sleep short: the caller decides what it means,
                // as after a timeout.
                Err(ListenerWaitError::InterruptSignal) => return Ok(None),
                Err(e) => return Err(ipc(format!("wait on {}", self.topic))(e)),
            }
        }
    }

    /// The next message, however long it takes, as long as the processes in `from` (the ones
    /// that publish it) are alive: a lost peer is an error within about `SLICE`, as is a
    /// SIGINT/SIGTERM to this process. Sends this process's heartbeat while it waits.
    pub fn recv(&self, bus: &Bus, from: &[Role]) -> Result<T, BusError> {
        bus.beat()?;
        loop {
            if let Some(m) = self.recv_timeout(SLICE)? {
                return Ok(m);
            }
            bus.check_termination()?;
            bus.beat()?;
            let missing = bus.missing(from)?;
            if !missing.is_empty() {
                // A peer that sent its last message and then exited is not lost: look again.
                if let Some(m) = self.try_recv()? {
                    return Ok(m);
                }
                return Err(BusError::PeerLost {
                    process: bus.process.clone(),
                    topic: self.topic.clone(),
                    peers: role_names(&missing),
                });
            }
        }
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}
