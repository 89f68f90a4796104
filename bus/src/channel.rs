//! `Bus`, `Sender`, `Receiver`: typed iceoryx2 publish-subscribe, each topic paired with an event
//! service of the same name so that a receiver *sleeps* until a sample is announced (no polling).
//!
//! Every run has its own iceoryx2 prefix (`nrb_<run id>_`), so two runs on one machine never see
//! each other, and a receiver that must see every message gets lossless delivery: safe overflow
//! off, so a full queue makes the sender wait instead of overwriting.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// Queue depth per receiver: the lockstep loop has at most one message per topic in flight, the
/// rest is slack for recorders that fall behind briefly.
const BUFFER: usize = 64;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    #[error("invalid run id {0:?}: use letters, digits, '-' and '_'")]
    RunId(String),
    #[error("iceoryx2: {context}: {message}")]
    Ipc { context: String, message: String },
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
}

impl Bus {
    /// Joins the bus of run `run_id` as process `process`. Dead nodes of the run (processes
    /// killed earlier) are cleaned up first, so a SIGKILL never breaks the next start.
    pub fn join(run_id: &str, process: &str) -> Result<Self, BusError> {
        if run_id.is_empty()
            || !run_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(BusError::RunId(run_id.to_string()));
        }
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(format!("nrb_{run_id}_").as_bytes()).map_err(ipc("run prefix"))?;
        let name = NodeName::new(process).map_err(ipc("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .create::<ipc::Service>()
            .map_err(ipc(format!("create node {process}")))?;
        Node::<ipc::Service>::try_cleanup_dead_nodes(&node);
        Ok(Self {
            node,
            run_id: run_id.to_string(),
        })
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    fn service_name(topic: &str) -> Result<ServiceName, BusError> {
        ServiceName::new(topic).map_err(ipc(format!("service name {topic}")))
    }

    fn event(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
        self.node
            .service_builder(&Self::service_name(topic)?)
            .event()
            .max_notifiers(8)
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
            .service_builder(&Self::service_name(topic)?)
            .publish_subscribe::<T>()
            .max_publishers(4)
            .max_subscribers(16)
            .subscriber_max_buffer_size(BUFFER)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(ipc(format!("publish-subscribe service {topic}")))
    }

    /// A sender on `topic`.
    pub fn sender<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<Sender<T>, BusError> {
        let publisher = self
            .pubsub::<T>(topic)?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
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
        })
    }

    /// A receiver on `topic`. Messages sent before it exists are not delivered.
    pub fn receiver<T: ZeroCopySend + Debug + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<Receiver<T>, BusError> {
        let subscriber = self
            .pubsub::<T>(topic)?
            .subscriber_builder()
            .buffer_size(BUFFER)
            .create()
            .map_err(ipc(format!("subscriber {topic}")))?;
        let listener = self
            .event(topic)?
            .listener_builder()
            .create()
            .map_err(ipc(format!("listener {topic}")))?;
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
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Sender<T> {
    /// Writes `msg` into shared memory and wakes the receivers. Returns how many received it.
    pub fn send(&self, msg: &T) -> Result<usize, BusError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(ipc(format!("loan on {}", self.topic)))?;
        let delivered = sample
            .write_payload(*msg)
            .send()
            .map_err(ipc(format!("send on {}", self.topic)))?;
        self.notifier
            .notify()
            .map_err(ipc(format!("notify on {}", self.topic)))?;
        Ok(delivered)
    }
}

/// The receiving end of a topic.
#[derive(Debug)]
pub struct Receiver<T: ZeroCopySend + Debug + Copy + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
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
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(m) = self.try_recv()? {
                return Ok(Some(m));
            }
            let now = std::time::Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            // Sleeps in the kernel until a notification (or the timeout); the callback only drains.
            self.listener
                .timed_wait(|_| {}, deadline - now)
                .map_err(ipc(format!("wait on {}", self.topic)))?;
        }
    }
}
