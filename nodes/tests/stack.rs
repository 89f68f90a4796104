//! The four processes as separate OS processes on the small fixture world: the robot reaches the
//! goal, every process exits cleanly, and the estimate and input streams are bit-identical to the
//! same mission run by the in-process runner with the same seed ("the same results in one
//! process or many"), and the same seed twice gives the same streams. A process killed
//! with SIGKILL mid-run is noticed by the others, which exit naming it; the next run on the same
//! run id works. The test itself is the observer that must see every message.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nrb_bus::Bus;
use nrb_bus::msg::SimEvent;
use nrb_bus::{Role, topic};
use nrb_nodes::{END, announce_until_go};

const SCENARIO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/plan_small.toml"
);

fn spawn(bin: &str, run: &str, extra: &[&str]) -> Child {
    Command::new(bin)
        .args(["--run", run, "--scenario", SCENARIO])
        .args(extra)
        .stderr(Stdio::piped())
        .spawn()
        .expect("process starts")
}

/// sim, perception, controller, planner, in that order (`paced`: the sim at dt per step).
fn spawn_stack(run: &str, seed: &str, paced: bool) -> Processes {
    let mut sim_args = vec![
        "--seed",
        seed,
        "--expect",
        "perception,controller,planner,observer",
    ];
    if paced {
        sim_args.push("--realtime");
    }
    Processes(vec![
        spawn(env!("CARGO_BIN_EXE_nrb-sim"), run, &sim_args),
        spawn(env!("CARGO_BIN_EXE_nrb-perception"), run, &[]),
        spawn(env!("CARGO_BIN_EXE_nrb-controller"), run, &[]),
        spawn(env!("CARGO_BIN_EXE_nrb-planner"), run, &[]),
    ])
}

fn stderr_of(c: &mut Child) -> String {
    use std::io::Read;
    let mut text = String::new();
    if let Some(mut e) = c.stderr.take() {
        let _ = e.read_to_string(&mut text);
    }
    text
}

/// Kills the processes if the test fails half-way, so that a failure never leaves them (or the
/// suite) hanging.
struct Processes(Vec<Child>);

impl Drop for Processes {
    fn drop(&mut self) {
        for c in self.0.iter_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

struct Streams {
    estimates: Vec<(u64, Vec<u64>)>,
    inputs: Vec<(u64, [u64; 2])>,
    last_event: SimEvent,
}

fn run_stack(tag: &str, seed: &str) -> Streams {
    let run = format!("stack-{tag}-{}", std::process::id());
    run_stack_on(&run, seed)
}

fn run_stack_on(run: &str, seed: &str) -> Streams {
    let bus = Bus::join(run, "observer").unwrap();
    let estimates = bus.receiver(topic::ESTIMATE).unwrap();
    let inputs = bus.receiver(topic::INPUT).unwrap();
    let events = bus.receiver(topic::EVENT).unwrap();
    let mut children = spawn_stack(run, seed, false);
    announce_until_go(&bus, Role::Observer).unwrap();
    let mut out = Streams {
        estimates: Vec::new(),
        inputs: Vec::new(),
        last_event: SimEvent {
            t: 0,
            kind: 0,
            obstacle: -1,
            clearance: 0.0,
        },
    };
    loop {
        let e = estimates
            .recv_timeout(Duration::from_secs(120))
            .unwrap()
            .expect("an estimate");
        if e.t == END {
            break;
        }
        out.estimates.push((
            e.t,
            e.mean[..e.len as usize]
                .iter()
                .map(|v| v.to_bits())
                .collect(),
        ));
        while let Some(u) = inputs.try_recv().unwrap() {
            out.inputs.push((u.t, [u.u[0].to_bits(), u.u[1].to_bits()]));
        }
        while let Some(ev) = events.try_recv().unwrap() {
            out.last_event = ev;
        }
    }
    while let Some(u) = inputs.recv_timeout(Duration::from_millis(200)).unwrap() {
        out.inputs.push((u.t, [u.u[0].to_bits(), u.u[1].to_bits()]));
    }
    while let Some(e) = events.recv_timeout(Duration::from_millis(200)).unwrap() {
        out.last_event = e;
    }
    eprintln!(
        "observer: {} estimates, {} inputs, last event {:?}",
        out.estimates.len(),
        out.inputs.len(),
        out.last_event
    );
    for c in children.0.iter_mut() {
        let err = stderr_of(c);
        let status = c.wait().unwrap();
        assert!(status.success(), "a process failed: {status}: {err}");
    }
    out
}

/// The same mission in this process, through the in-process runner (the tasks the processes run).
fn in_process(seed: u64) -> Streams {
    use nrb_bus::Message;
    use nrb_nodes::inprocess;
    let s = nrb_nodes::load_scenario(std::path::Path::new(SCENARIO)).unwrap();
    let config = inprocess::Config {
        seed,
        ..inprocess::Config::of(&s)
    };
    let mut out = Streams {
        estimates: Vec::new(),
        inputs: Vec::new(),
        last_event: SimEvent {
            t: 0,
            kind: 0,
            obstacle: -1,
            clearance: 0.0,
        },
    };
    inprocess::run(&s, &config, None, &mut |m| match m {
        Message::Estimate(e) => out.estimates.push((
            e.t,
            e.mean[..e.len as usize]
                .iter()
                .map(|v| v.to_bits())
                .collect(),
        )),
        Message::Input(u) => out.inputs.push((u.t, [u.u[0].to_bits(), u.u[1].to_bits()])),
        Message::Event(e) => out.last_event = *e,
        _ => {}
    })
    .unwrap();
    out
}

#[test]
fn the_stack_reaches_the_goal_and_matches_the_single_process_run() {
    let a = run_stack("a", "7");
    assert_eq!(
        a.last_event.kind, 3,
        "the run must end at the goal: {:?}",
        a.last_event
    );
    assert!(a.estimates.len() > 50);
    assert_eq!(a.inputs.len(), a.estimates.len(), "one input per estimate");
    for (k, (t, _)) in a.estimates.iter().enumerate() {
        assert_eq!(*t, k as u64, "estimates in step order");
    }
    let again = run_stack("again", "7");
    assert_eq!(
        a.estimates, again.estimates,
        "same seed, different estimates"
    );
    assert_eq!(a.inputs, again.inputs, "same seed, different inputs");
    let b = in_process(7);
    assert_eq!(
        a.estimates, b.estimates,
        "estimate streams differ between the processes and one process"
    );
    assert_eq!(
        a.inputs, b.inputs,
        "input streams differ between the processes and one process"
    );
}

/// SIGKILL of `victim` (an index into sim, perception, controller, planner) after 3 steps: every
/// other process exits with an error that names a lost peer; the same run id then works again.
fn kill_mid_run(victim: usize) {
    let names = ["sim", "perception", "controller", "planner"];
    let run = format!("stack-kill{victim}-{}", std::process::id());
    {
        let bus = Bus::join(&run, "observer").unwrap();
        let estimates = bus.receiver(topic::ESTIMATE).unwrap();
        // Paced, so that the mission cannot end before the kill lands.
        let mut children = spawn_stack(&run, "7", true);
        announce_until_go(&bus, Role::Observer).unwrap();
        let mut seen = 0;
        while seen < 3 {
            let e = estimates.recv_timeout(Duration::from_secs(120)).unwrap();
            seen += usize::from(e.is_some());
        }
        drop(estimates);
        drop(bus);
        children.0[victim].kill().unwrap();
        let killed_at = Instant::now();
        children.0[victim].wait().unwrap();
        for (k, c) in children.0.iter_mut().enumerate() {
            if k == victim {
                continue;
            }
            let err = stderr_of(c);
            let status = c.wait().unwrap();
            eprintln!(
                "{} exited {status} {:.3} s after the kill of {}",
                names[k],
                killed_at.elapsed().as_secs_f64(),
                names[victim]
            );
            assert!(
                err.contains("lost") || err.contains("died"),
                "{} must report the lost peer, said: {err}",
                names[k]
            );
            assert!(
                !status.success() || err.contains("lost"),
                "{}: {err}",
                names[k]
            );
        }
    }
    let next = run_stack_on(&run, "7");
    assert_eq!(
        next.last_event.kind, 3,
        "the next run on {run} reaches the goal"
    );
}

#[test]
fn a_killed_controller_stops_the_others_and_the_next_run_works() {
    kill_mid_run(2);
}

#[test]
fn a_killed_sim_stops_the_others_and_the_next_run_works() {
    kill_mid_run(0);
}
