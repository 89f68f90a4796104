//! Every recorded topic of a run, subscribed by one process that must see all of it (the
//! recorder, the bridge, the Foxglove server): one receiver per topic of
//! [`nrb_bus::topic::RECORDED`], drained in the loop's causal order, and the one loop those
//! watchers run until the run ends ([`Observer::watch`]).

use std::time::{Duration, Instant};

use nrb_bus::msg::{
    ControlInput, Heartbeat, Measurement, PlanProgress, PlanRequest, SimEvent, StateEstimate,
    Trajectory, Tree, Truth,
};
use nrb_bus::{Bus, BusError, EventKind, Message, Receiver, Role, Wakeable, ZeroCopySend, topic};

use crate::END;

/// How often a polled observer drains its queues: the loop's fastest seen (about 7,000 steps/s)
/// fills a topic's 64-message queue in 9 ms.
const POLL: Duration = Duration::from_millis(3);

/// How often a watcher looks whether every loop process has left (a look reads the bus's
/// heartbeat table).
const LOOK: Duration = Duration::from_millis(100);

/// What [`Observer::watch`] hands its watcher.
#[derive(Debug)]
#[expect(
    clippy::large_enum_variant,
    reason = "moved once into the watcher, never stored: a box would cost an allocation a message"
)]
pub enum Seen {
    /// The next message, in [`Observer::drain`]'s order.
    Message(Message),
    /// A pass over the queues is over.
    Passed,
}

/// Why [`Observer::watch`] returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ended {
    /// Both end markers seen: the estimates' (perception's last) and a terminal sim event.
    Complete,
    /// `nrb run` asked the run to stop; what was queued then was handed on.
    Stopped,
    /// Every loop process left without both end markers (what they sent is handed on).
    PeersGone,
}

impl Ended {
    /// The recording's `ended` metadata value.
    pub fn name(self) -> &'static str {
        match self {
            Ended::Complete => "complete",
            Ended::Stopped => "stopped",
            Ended::PeersGone => "peers_gone",
        }
    }
}

/// A receiver on every recorded topic of the run.
#[derive(Debug)]
pub struct Observer {
    /// Whether the receivers wake the process (else they are polled every [`POLL`]).
    woken: bool,
    truth: Receiver<Truth>,
    measurement: Receiver<Measurement>,
    estimate: Receiver<StateEstimate>,
    input: Receiver<ControlInput>,
    event: Receiver<SimEvent>,
    progress: Receiver<PlanProgress>,
    request: Receiver<PlanRequest>,
    tree: Receiver<Tree>,
    trajectory: Receiver<Trajectory>,
    heartbeat: Receiver<Heartbeat>,
}

/// Makes the receivers: woken ones, or polled ones.
struct Make<'a>(&'a Bus, bool);

impl Make<'_> {
    fn on<T: ZeroCopySend + std::fmt::Debug + Copy + 'static>(
        &self,
        t: nrb_bus::Topic<T>,
    ) -> Result<Receiver<T>, BusError> {
        if self.1 {
            self.0.receiver(t)
        } else {
            self.0.polled_receiver(t)
        }
    }
}

impl Observer {
    /// Receivers that wake the process (`Bus::wait_loop` over [`Observer::receivers`]).
    pub fn subscribe(bus: &Bus) -> Result<Self, BusError> {
        Self::make(&Make(bus, true))
    }

    /// Receivers that wake nobody: the owner drains them every few milliseconds (the queues hold
    /// 64 messages per topic, a few tens of milliseconds of the loop at its fastest).
    pub fn subscribe_polled(bus: &Bus) -> Result<Self, BusError> {
        Self::make(&Make(bus, false))
    }

    fn make(m: &Make<'_>) -> Result<Self, BusError> {
        Ok(Self {
            woken: m.1,
            truth: m.on(topic::TRUTH)?,
            measurement: m.on(topic::MEASUREMENT)?,
            estimate: m.on(topic::ESTIMATE)?,
            input: m.on(topic::INPUT)?,
            event: m.on(topic::EVENT)?,
            progress: m.on(topic::PROGRESS)?,
            request: m.on(topic::REQUEST)?,
            tree: m.on(topic::TREE)?,
            trajectory: m.on(topic::TRAJECTORY)?,
            heartbeat: m.on(topic::HEARTBEAT)?,
        })
    }

    /// For `Bus::wait_loop`.
    pub fn receivers(&self) -> [&dyn Wakeable; 10] {
        [
            &self.truth,
            &self.measurement,
            &self.estimate,
            &self.input,
            &self.event,
            &self.progress,
            &self.request,
            &self.tree,
            &self.trajectory,
            &self.heartbeat,
        ]
    }

    /// Hands every queued message to `f`, topic by topic in the loop's causal order (truth,
    /// measurement, estimate, input, event, planner), and again until a pass finds nothing but
    /// heartbeats: the end markers arrive on other topics than the last truths and
    /// measurements, which may still be queued behind them.
    pub fn drain(&self, mut f: impl FnMut(Message) -> anyhow::Result<()>) -> anyhow::Result<()> {
        loop {
            let mut n = 0usize;
            let mut take = |m: Message, f: &mut dyn FnMut(Message) -> anyhow::Result<()>| {
                n += usize::from(!matches!(m, Message::Heartbeat(_)));
                f(m)
            };
            while let Some(m) = self.truth.try_recv()? {
                take(Message::Truth(m), &mut f)?;
            }
            while let Some(m) = self.measurement.try_recv()? {
                take(Message::Measurement(m), &mut f)?;
            }
            while let Some(m) = self.estimate.try_recv()? {
                take(Message::Estimate(m), &mut f)?;
            }
            while let Some(m) = self.input.try_recv()? {
                take(Message::Input(m), &mut f)?;
            }
            while let Some(m) = self.event.try_recv()? {
                take(Message::Event(m), &mut f)?;
            }
            while let Some(m) = self.progress.try_recv()? {
                take(Message::Progress(m), &mut f)?;
            }
            while let Some(m) = self.request.try_recv()? {
                take(Message::Request(m), &mut f)?;
            }
            while let Some(m) = self.tree.try_recv()? {
                take(Message::Tree(Box::new(m)), &mut f)?;
            }
            while let Some(m) = self.trajectory.try_recv()? {
                take(Message::Trajectory(Box::new(m)), &mut f)?;
            }
            while let Some(m) = self.heartbeat.try_recv()? {
                take(Message::Heartbeat(m), &mut f)?;
            }
            if n == 0 {
                return Ok(());
            }
        }
    }

    /// The watchers' loop, until the run ends: every message to `seen` as [`Observer::drain`]
    /// hands it on, then [`Seen::Passed`] after each pass (the recorder flushes, the bridge
    /// updates its status). It beats the heartbeat, and ends on both end markers, on a stop
    /// request (not an error: the file is finished, the last messages sent), and when every
    /// loop process has left; in the last two cases one more pass hands on what was queued.
    pub fn watch(
        &self,
        bus: &Bus,
        mut seen: impl FnMut(Seen) -> anyhow::Result<()>,
    ) -> anyhow::Result<Ended> {
        let (mut ended_estimates, mut ended_events) = (false, false);
        let mut pass = || -> anyhow::Result<bool> {
            self.drain(|m| {
                match &m {
                    Message::Estimate(e) if e.t == END => ended_estimates = true,
                    Message::Event(e) => {
                        ended_events |= e.kind().is_none_or(EventKind::is_terminal);
                    }
                    _ => {}
                }
                seen(Seen::Message(m))
            })?;
            seen(Seen::Passed)?;
            Ok(ended_estimates && ended_events)
        };
        let mut ended = Ended::Complete;
        let mut last_look = Instant::now();
        let mut step = || -> anyhow::Result<bool> {
            if pass()? {
                return Ok(false);
            }
            match bus.beat() {
                Ok(()) | Err(BusError::Terminated { .. }) => {}
                Err(e) => return Err(e.into()),
            }
            if bus.termination_requested() {
                pass()?;
                ended = Ended::Stopped;
                return Ok(false);
            }
            if last_look.elapsed() >= LOOK {
                last_look = Instant::now();
                if bus.missing(&Role::CORE)?.len() == Role::CORE.len() {
                    // The last messages may have arrived between the pass above and this look:
                    // the peers are gone, but what they sent is still in the queues.
                    if !pass()? {
                        ended = Ended::PeersGone;
                    }
                    return Ok(false);
                }
            }
            Ok(true)
        };
        if self.woken {
            bus.wait_loop(&self.receivers(), LOOK, &mut step)?;
        } else {
            while step()? {
                std::thread::sleep(POLL);
            }
        }
        Ok(ended)
    }
}
