//! `nrb-bus-echo RUN_ID`: a minimal peer process for the bus tests and the IPC benchmark. It
//! joins the run, announces itself on `ready`, then echoes every `StateEstimate` it receives on
//! `estimate` back on `echo`, until a message with `t == u64::MAX` (or 30 s of silence).

use std::time::Duration;

use nrb_bus::msg::Heartbeat;
use nrb_bus::{Bus, topic};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let run = std::env::args()
        .nth(1)
        .ok_or("usage: nrb-bus-echo RUN_ID")?;
    let bus = Bus::join(&run, "echo")?;
    let rx = bus.receiver(topic::ECHO_IN)?;
    let tx = bus.sender(topic::ECHO_OUT)?;
    let ready = bus.sender(topic::READY)?;
    ready.send(&Heartbeat {
        process: std::process::id(),
        _reserved: 0,
        seq: 0,
    })?;
    while let Some(m) = rx.recv_timeout(Duration::from_secs(30))? {
        if m.t == u64::MAX {
            return Ok(());
        }
        tx.send(&m)?;
    }
    Err("no message for 30 s".into())
}
