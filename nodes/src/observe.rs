//! Every topic of a run, subscribed by one process that must see all of it (the recorder, the
//! bridge): one receiver per topic, drained in the loop's causal order.

use nrb_bus::msg::{
    ControlInput, Heartbeat, Measurement, PlanProgress, PlanRequest, SimEvent, StateEstimate,
    Trajectory, Tree, Truth,
};
use nrb_bus::{Bus, BusError, Receiver, Wakeable};
use serde_json::Value;

use crate::wire;

/// One message of any topic.
#[derive(Debug, Clone)]
pub enum Message {
    Truth(Truth),
    Measurement(Measurement),
    Estimate(StateEstimate),
    Input(ControlInput),
    Event(SimEvent),
    Progress(PlanProgress),
    Request(PlanRequest),
    Tree(Box<Tree>),
    Trajectory(Box<Trajectory>),
    Heartbeat(Heartbeat),
}

impl Message {
    /// The bus topic (zenoh's is `nrb/<run>/` and this).
    pub fn topic(&self) -> &'static str {
        wire::TOPICS[self.index()].0
    }

    /// The MCAP topic (design.md §4).
    pub fn mcap_topic(&self) -> &'static str {
        wire::TOPICS[self.index()].1
    }

    /// The message's entry in [`wire::TOPICS`].
    fn index(&self) -> usize {
        match self {
            Message::Truth(_) => 0,
            Message::Measurement(_) => 1,
            Message::Event(_) => 2,
            Message::Estimate(_) => 3,
            Message::Input(_) => 4,
            Message::Trajectory(_) => 5,
            Message::Tree(_) => 6,
            Message::Progress(_) => 7,
            Message::Request(_) => 8,
            Message::Heartbeat(_) => 9,
        }
    }

    pub fn json(&self) -> Value {
        match self {
            Message::Truth(m) => wire::truth(m),
            Message::Measurement(m) => wire::measurement(m),
            Message::Estimate(m) => wire::estimate(m),
            Message::Input(m) => wire::input(m),
            Message::Event(m) => wire::event(m),
            Message::Progress(m) => wire::progress(m),
            Message::Request(m) => wire::request(m),
            Message::Tree(m) => wire::tree(m),
            Message::Trajectory(m) => wire::trajectory(m),
            Message::Heartbeat(m) => wire::heartbeat(m),
        }
    }
}

/// A receiver on every topic of the run.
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

impl Observer {
    pub fn subscribe(bus: &Bus) -> Result<Self, BusError> {
        Ok(Self {
            truth: bus.receiver("sim/truth")?,
            measurement: bus.receiver("sim/measurement")?,
            estimate: bus.receiver("perception/estimate")?,
            input: bus.receiver("controller/input")?,
            event: bus.receiver("sim/event")?,
            progress: bus.receiver("planner/progress")?,
            request: bus.receiver("planner/request")?,
            tree: bus.receiver("planner/tree")?,
            trajectory: bus.receiver("planner/trajectory")?,
            heartbeat: bus.receiver("heartbeat")?,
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
