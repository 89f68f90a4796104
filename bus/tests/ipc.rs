//! The bus across real OS processes: messages arrive bit for bit and in order through the
//! `nrb-bus-echo` peer; a peer killed with SIGKILL does not break the next one on the same run;
//! two runs with the same topics do not see each other.

use std::process::{Child, Command};
use std::time::Duration;

use nrb_bus::msg::{MAX_STATE, StateEstimate};
use nrb_bus::{Bus, topic};

fn run_id(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    format!("test-{tag}-{}-{nanos}", std::process::id())
}

fn spawn_echo(run: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_nrb-bus-echo"))
        .arg(run)
        .spawn()
        .expect("echo starts")
}

// The values only need to vary: what is tested is that they arrive bit for bit, whatever
// computed them (this crate has no `nrb_core::math`).
#[allow(clippy::disallowed_methods)]
fn estimate(t: u64) -> StateEstimate {
    let mut m = StateEstimate {
        t,
        len: 5,
        status: 0,
        mean: [0.0; MAX_STATE],
        covariance: [0.0; MAX_STATE * MAX_STATE],
    };
    for i in 0..MAX_STATE {
        m.mean[i] = (t as f64).sin() * i as f64 + 1e-300 * t as f64;
    }
    m.covariance[7] = f64::from_bits(0x7ff8_dead_beef_0001); // a NaN payload survives bit for bit
    m
}

struct Peer {
    bus: Bus,
    child: Child,
}

fn start(
    run: &str,
) -> (
    Peer,
    nrb_bus::Sender<StateEstimate>,
    nrb_bus::Receiver<StateEstimate>,
) {
    let bus = Bus::join(run, "test").unwrap();
    let ready = bus.receiver(topic::READY).unwrap();
    let rx = bus.receiver(topic::ECHO_OUT).unwrap();
    let tx = bus.sender(topic::ECHO_IN).unwrap();
    let child = spawn_echo(run);
    let hello = ready.recv_timeout(Duration::from_secs(20)).unwrap();
    assert!(hello.is_some(), "the echo process did not come up");
    (Peer { bus, child }, tx, rx)
}

#[test]
fn messages_cross_processes_bit_for_bit_and_in_order() {
    let run = run_id("echo");
    let (mut peer, tx, rx) = start(&run);
    for t in 0..500 {
        tx.send(&estimate(t)).unwrap();
        let back = rx
            .recv_timeout(Duration::from_secs(10))
            .unwrap()
            .expect("echo");
        assert_eq!(back.t, t);
        assert_eq!(
            back.mean.map(f64::to_bits),
            estimate(t).mean.map(f64::to_bits)
        );
        assert_eq!(back.covariance[7].to_bits(), 0x7ff8_dead_beef_0001);
    }
    tx.send(&StateEstimate {
        t: u64::MAX,
        ..estimate(0)
    })
    .unwrap();
    assert!(peer.child.wait().unwrap().success());
    assert_eq!(peer.bus.run_id(), run);
}

#[test]
fn a_killed_peer_does_not_break_the_next_one() {
    let run = run_id("kill");
    {
        let (mut peer, tx, rx) = start(&run);
        tx.send(&estimate(1)).unwrap();
        assert!(rx.recv_timeout(Duration::from_secs(10)).unwrap().is_some());
        peer.child.kill().unwrap(); // SIGKILL
        peer.child.wait().unwrap();
    }
    // Same run id: the dead node's leftovers are cleaned up on join.
    let (mut peer, tx, rx) = start(&run);
    tx.send(&estimate(2)).unwrap();
    assert_eq!(
        rx.recv_timeout(Duration::from_secs(10)).unwrap().unwrap().t,
        2
    );
    tx.send(&StateEstimate {
        t: u64::MAX,
        ..estimate(0)
    })
    .unwrap();
    assert!(peer.child.wait().unwrap().success());
}

#[test]
fn two_runs_do_not_interfere() {
    let (a, b) = (run_id("a"), run_id("b"));
    let bus_a = Bus::join(&a, "test").unwrap();
    let bus_b = Bus::join(&b, "test").unwrap();
    let rx_b = bus_b.receiver(topic::ECHO_IN).unwrap();
    let tx_a = bus_a.sender(topic::ECHO_IN).unwrap();
    assert_eq!(
        tx_a.send(&estimate(3)).unwrap(),
        0,
        "nobody listens in run a"
    );
    assert_eq!(rx_b.recv_timeout(Duration::from_millis(200)).unwrap(), None);
}

#[test]
fn bad_run_ids_are_refused() {
    assert!(matches!(
        Bus::join("a/b", "x"),
        Err(nrb_bus::BusError::RunId(_))
    ));
    assert!(matches!(
        Bus::join("", "x"),
        Err(nrb_bus::BusError::RunId(_))
    ));
}
