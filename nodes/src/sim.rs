//! The sim process: the plant of `nrb-sim` on the bus. Publishes `y_t`, the truth and the step's
//! event, waits for `u_t`, steps; coordinates the start barrier and the end of the run.

use std::time::{Duration, Instant};

use anyhow::bail;
use nrb_bus::Bus;
use nrb_bus::msg::{ControlInput, MAX_OUTPUTS, MAX_STATE, Measurement, SimEvent, Truth};
use nrb_sim::{Outcome, Plant};

use crate::{Args, END, load_scenario, parse_roles, wait_for_participants};

/// The `SimEvent` code of an outcome: (kind, obstacle).
pub fn event_code(o: Outcome) -> (u32, i32) {
    match o {
        Outcome::Running => (0, -1),
        Outcome::Collision { obstacle } => (1, obstacle as i32),
        Outcome::LeftWorld => (2, -1),
        Outcome::GoalReached => (3, -1),
        Outcome::Timeout => (4, -1),
    }
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, "sim")?;
    let measurement = bus.sender::<Measurement>("sim/measurement")?;
    let truth = bus.sender::<Truth>("sim/truth")?;
    let event = bus.sender::<SimEvent>("sim/event")?;
    let input = bus.receiver::<ControlInput>("controller/input")?;
    wait_for_participants(&bus, &parse_roles(&args.expect)?)?;

    let mut plant = Plant::new(&s, args.seed(&s));
    let p = plant.output_dim();
    let mut y = vec![0.0; p];
    let mut outcome = plant.outcome();
    let mut t = 0u64;
    let start = Instant::now();
    let dt = Duration::from_secs_f64(s.model.dt_s);
    let result = (|| -> anyhow::Result<()> {
        while !outcome.is_terminal() {
            if args.realtime {
                // Pacing, not polling: the step is due at t·dt after the start.
                let due = dt * t as u32;
                if let Some(wait) = due.checked_sub(start.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            bus.beat()?;
            plant.measure(&mut y);
            let mut m = Measurement {
                t,
                len: p as u32,
                _reserved: 0,
                y: [0.0; MAX_OUTPUTS],
            };
            m.y[..p].copy_from_slice(&y);
            let z = plant.state();
            let mut tr = Truth {
                t,
                len: z.len() as u32,
                _reserved: 0,
                z: [0.0; MAX_STATE],
            };
            tr.z[..z.len()].copy_from_slice(z);
            truth.send(&tr)?;
            measurement.send(&m)?;
            let u = input.recv(&bus, &["controller"])?;
            if u.t != t {
                bail!("input for step {} while the sim is at step {t}", u.t);
            }
            outcome = plant.apply(&u.u)?;
            t += 1;
            let (kind, obstacle) = event_code(outcome);
            event.send(&SimEvent {
                t,
                kind,
                obstacle,
                clearance: plant.clearance(),
            })?;
        }
        Ok(())
    })();
    // On a failure the others notice that the sim is gone and say so themselves.
    result?;
    measurement.send(&Measurement {
        t: END,
        len: 0,
        _reserved: 0,
        y: [0.0; MAX_OUTPUTS],
    })?;
    eprintln!("sim: {outcome:?} after {t} steps");
    Ok(())
}
