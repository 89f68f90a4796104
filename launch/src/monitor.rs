//! `nrb monitor [--connect ENDPOINT]`: the live state of a run from another process or machine,
//! through the zenoh bridge only (read-only: it subscribes and queries, never publishes).

use std::time::{Duration, Instant};

use anyhow::anyhow;
use nrb_bus::{EventKind, Message, topic};
use serde_json::Value;
use zenoh::Wait;

#[derive(Debug, Clone)]
pub struct MonitorOptions {
    pub connect: String,
    pub run: Option<String>,
    pub json: bool,
    /// Give up when nothing arrives for this long.
    pub idle_timeout: Duration,
}

/// Returns whether the run was seen to finish (a terminal sim event).
pub fn monitor(o: &MonitorOptions) -> anyhow::Result<bool> {
    let session = zenoh::open(nrb_nodes::bridge::config(None, Some(&o.connect))?)
        .wait()
        .map_err(|e| anyhow!("zenoh: cannot connect to {}: {e}", o.connect))?;
    let scope = o.run.clone().unwrap_or("latest".to_string());
    // The line shows the estimate, the planning progress and the events; `--json` prints
    // everything. The bridge encodes and sends only what some subscriber matches, so asking for
    // less is what keeps a watched loop fast.
    let keys: Vec<String> = if o.json {
        vec![format!("nrb/{scope}/**")]
    } else {
        [
            topic::ESTIMATE.name,
            topic::PROGRESS.name,
            topic::EVENT.name,
        ]
        .iter()
        .map(|t| format!("nrb/{scope}/{t}"))
        .collect()
    };
    let (tx, subscriber) = samples_queue();
    let mut subscribers = Vec::new();
    for key in &keys {
        let tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(key)
                .callback(move |sample| {
                    let _ = tx.send(sample);
                })
                .wait()
                .map_err(|e| anyhow!("zenoh subscribe to {key}: {e}"))?,
        );
    }
    drop(tx);
    let status_key = format!("nrb/{scope}/status");
    let mut last_msg = Instant::now();
    let mut last_status = Instant::now() - Duration::from_secs(10);
    let mut progress = crate::progress::Progress::new();
    let mut line = Line::default();
    loop {
        if last_status.elapsed() >= Duration::from_secs(1) {
            last_status = Instant::now();
            if let Ok(replies) = session.get(&status_key).wait() {
                while let Ok(Some(r)) = replies.recv_timeout(Duration::from_millis(200)) {
                    if let Ok(sample) = r.result()
                        && let Ok(text) = sample.payload().try_to_string()
                        && let Ok(v) = serde_json::from_str::<Value>(&text)
                    {
                        line.drops = v["drops"].as_u64();
                        line.run_id = v["run_id"].as_str().map(str::to_string);
                        if o.json {
                            println!("{}", serde_json::json!({"key": status_key, "value": v}));
                        }
                    }
                }
            }
        }
        let sample = match subscriber.recv_timeout(Duration::from_millis(200)) {
            Ok(s) => Some(s),
            Err(crossbeam::channel::RecvTimeoutError::Timeout) => None,
            Err(crossbeam::channel::RecvTimeoutError::Disconnected) => {
                return Err(anyhow!("zenoh receive: the subscribers are gone"));
            }
        };
        let Some(sample) = sample else {
            if last_msg.elapsed() > o.idle_timeout {
                eprintln!();
                return Err(anyhow!(
                    "no message from a run at {} for {:?}",
                    o.connect,
                    o.idle_timeout
                ));
            }
            continue;
        };
        last_msg = Instant::now();
        let key = sample.key_expr().as_str().to_string();
        let Ok(text) = sample.payload().try_to_string() else {
            continue;
        };
        let Ok(v) = serde_json::from_str::<Value>(&text) else {
            continue;
        };
        if o.json {
            println!("{}", serde_json::json!({"key": key, "value": v}));
        }
        let topic = key.splitn(3, '/').nth(2).unwrap_or("");
        let finished = line.update(topic, &v);
        if !o.json {
            progress.update(finished, || line.render());
        }
        if finished {
            progress.finish();
            return Ok(true);
        }
    }
}

/// One queue for the samples of every subscriber, in arrival order.
fn samples_queue() -> (
    crossbeam::channel::Sender<zenoh::sample::Sample>,
    crossbeam::channel::Receiver<zenoh::sample::Sample>,
) {
    // Bounded as zenoh's own default handler is: a monitor that falls behind holds the network
    // side back instead of growing without end.
    crossbeam::channel::bounded(256)
}

#[derive(Debug, Default)]
struct Line {
    run_id: Option<String>,
    step: Option<u64>,
    pos: Option<(f64, f64)>,
    trace: Option<f64>,
    planning: Option<String>,
    event: Option<String>,
    drops: Option<u64>,
}

impl Line {
    /// Returns true on a terminal sim event. `topic` is the bus name (the zenoh key's tail);
    /// the message is decoded through its topic's type.
    fn update(&mut self, topic: &str, v: &Value) -> bool {
        let Some(decoded) = Message::decode(&format!("/{topic}"), v) else {
            return false;
        };
        let m = match decoded {
            Ok(m) => m,
            Err(e) => {
                self.event = Some(format!("a damaged message on {topic}: {e}"));
                return false;
            }
        };
        match m {
            Message::Estimate(e) if e.len >= 2 => {
                let n = e.len as usize;
                self.step = Some(e.t);
                self.pos = Some((e.mean[0], e.mean[1]));
                self.trace = Some((0..n).map(|i| e.covariance[i * n + i]).sum());
            }
            Message::Progress(p) => {
                self.planning = Some(format!(
                    "{} iterations, {} nodes, {} in the goal{}",
                    p.iterations,
                    p.nodes,
                    p.goal_nodes,
                    if p.done == 1 { " (done)" } else { "" }
                ));
            }
            Message::Event(e) => {
                let kind = e.kind();
                self.event = Some(kind.map_or("unknown", EventKind::name).to_string());
                return kind.is_none_or(EventKind::is_terminal);
            }
            _ => {}
        }
        false
    }

    fn render(&self) -> String {
        let opt = |v: Option<String>| v.unwrap_or("-".to_string());
        format!(
            "run {} | step {} | position {} | tr(P) {} | planning: {} | {} | drops {}",
            opt(self.run_id.clone()),
            opt(self.step.map(|s| s.to_string())),
            opt(self.pos.map(|(x, y)| format!("({x:.2}, {y:.2})"))),
            opt(self.trace.map(|t| format!("{t:.3e}"))),
            opt(self.planning.clone()),
            opt(self.event.clone()),
            opt(self.drops.map(|d| d.to_string()))
        )
    }
}
