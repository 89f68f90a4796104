//! The perception process: the UKF of `nrb-perception` on the bus. For each `y_t` it predicts
//! with `u_{t−1}` (and `y_{t−1}` for the decorrelation), updates, and publishes the estimate at t.

use anyhow::bail;
use nrb_bus::Bus;
use nrb_bus::msg::{ControlInput, MAX_STATE, Measurement, StateEstimate};
use nrb_perception::AnyUkf;

use crate::{Args, END, announce_until_go, load_scenario, role};

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let bus = Bus::join(&args.run, "perception")?;
    let measurement = bus.receiver::<Measurement>("sim/measurement")?;
    let input = bus.receiver::<ControlInput>("controller/input")?;
    let estimate = bus.sender::<StateEstimate>("perception/estimate")?;
    let mut ukf = AnyUkf::from_scenario(&s)?;
    announce_until_go(&bus, role::PERCEPTION)?;
    let n = ukf.state_dim();
    let mut y_prev: Option<Vec<f64>> = None;
    loop {
        let m = measurement.recv(&bus, &["sim"])?;
        if m.t == END {
            let end = StateEstimate {
                t: END,
                len: 0,
                status: 0,
                mean: [0.0; MAX_STATE],
                covariance: [0.0; MAX_STATE * MAX_STATE],
            };
            estimate.send(&end)?;
            return Ok(());
        }
        let y = &m.y[..m.len as usize];
        if let Some(prev) = &y_prev {
            let u = input.recv(&bus, &["controller", "sim"])?;
            if u.t + 1 != m.t {
                bail!("input of step {} for the measurement of step {}", u.t, m.t);
            }
            ukf.predict(&u.u, Some(prev))?;
        }
        ukf.update(y)?;
        let mut e = StateEstimate {
            t: m.t,
            len: n as u32,
            status: 0,
            mean: [0.0; MAX_STATE],
            covariance: [0.0; MAX_STATE * MAX_STATE],
        };
        e.mean[..n].copy_from_slice(ukf.mean());
        // Column-major in the filter, symmetric: row-major on the wire is the same numbers.
        e.covariance[..n * n].copy_from_slice(ukf.covariance());
        estimate.send(&e)?;
        y_prev = Some(y.to_vec());
    }
}
