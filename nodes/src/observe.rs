//! Every recorded topic of a run, subscribed by one process that must see all of it (the
//! recorder, the bridge): one receiver per topic of [`nrb_bus::topic::RECORDED`], drained in
//! the loop's causal order.

use nrb_bus::msg::{
    ControlInput, Heartbeat, Measurement, PlanProgress, PlanRequest, SimEvent, StateEstimate,
    Trajectory, Tree, Truth,
};
use nrb_bus::{Bus, BusError, Message, Receiver, Wakeable, ZeroCopySend, topic};

/// A receiver on every recorded topic of the run.
#[derive(Debug)]
pub struct Observer {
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
}
