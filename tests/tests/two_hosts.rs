//! A run spread over two "hosts" on this machine: `nrb run --listen … --remote ROLES` here, and
//! `nrb join` in a mount namespace with its own /dev/shm and /tmp/iceoryx2 (so the two cannot
//! see each other's shared memory and everything crosses through the zenoh gateways, on
//! loopback). For the planner, perception, the controller and the sim in turn on the other host, the
//! estimate, input and trajectory streams must be bit-identical to the run on one host; a host
//! with the wrong key is refused and never joins; and a remote process killed mid-run, or the
//! other host gone silent, stops the run with exit 3 naming the role and its host.
//!
//! Making the namespace needs the privilege to mount (root, as on CI); without it the test fails
//! and says so.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use nrb_nodes::playback;
use nrb_tests::{
    child_pid, first_difference, free_port, leftovers, loop_streams, nrb_binary, nrb_run, repo_root,
};

const FIXTURE: &str = "tests/fixtures/plan_small.toml";
const KEY: &str = "two-hosts-test-key-0123456789";

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nrb-hosts-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `nrb run` on host A, listening for `remote`.
fn host_a(out: &Path, endpoint: &str, remote: &str, extra: &[&str]) -> Child {
    let args = [&["--listen", endpoint, "--remote", remote], extra].concat();
    nrb_run(FIXTURE, &args, out)
        .env("NRB_KEY", KEY)
        .spawn()
        .unwrap()
}

/// `nrb join` on host B: a mount namespace with fresh tmpfs on /dev/shm and /tmp/iceoryx2.
fn host_b(out: &Path, endpoint: &str, roles: &str, key: &str) -> Child {
    std::fs::create_dir_all("/tmp/iceoryx2").unwrap();
    Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c"])
        .arg(
            "mount -t tmpfs tmpfs /dev/shm && mount -t tmpfs tmpfs /tmp/iceoryx2 \
             || { echo 'this test makes a mount namespace, which needs the privilege to mount (root)' >&2; exit 97; }; \
             exec \"$0\" \"$@\"",
        )
        .arg(nrb_binary())
        .args(["join", endpoint, "--roles", roles, "--out"])
        .arg(out)
        .env("NRB_KEY", key)
        .current_dir(repo_root())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn finish(child: Child, what: &str) -> (Option<i32>, String) {
    let out: Output = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_ne!(out.status.code(), Some(97), "{what}: {err}");
    (out.status.code(), err)
}

/// Waits until the planner on host B (logs in `b_out`) has sent its plan, and a little longer:
/// the loop is then under way, and the planner idles.
fn plan_made(b_out: &Path) {
    let plan_log = b_out.join("logs/planner.log");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&plan_log).is_ok_and(|l| l.contains("planner: found")) {
        assert!(Instant::now() < deadline, "no plan on the other host");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
}

/// Estimates, inputs (without the solve time) and trajectories of a recording.
fn streams(out: &Path) -> String {
    let rec = playback::read(&std::fs::read(out.join("run.mcap")).unwrap()).unwrap();
    assert!(rec.truncated.is_none(), "{:?}", rec.truncated);
    let mut s = loop_streams(&rec);
    for m in rec.on("/planner/trajectory") {
        s.push_str(&m.json.to_string());
        s.push('\n');
    }
    s
}

fn local_run() -> String {
    let out = dir("local");
    let status = Command::new(nrb_binary())
        .args(["run", FIXTURE, "--quiet", "--out"])
        .arg(&out)
        .current_dir(repo_root())
        .status()
        .unwrap();
    assert_eq!(status.code(), Some(0));
    let s = streams(&out);
    std::fs::remove_dir_all(&out).unwrap();
    s
}

#[test]
fn any_role_on_the_other_host_gives_the_same_streams() {
    let local = local_run();
    assert!(local.contains("/perception/estimate") && local.contains("\"points\""));
    for remote in ["planner", "perception", "controller", "sim"] {
        let (a_out, b_out) = (dir(&format!("a-{remote}")), dir(&format!("b-{remote}")));
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let a = host_a(&a_out, &endpoint, remote, &[]);
        let run_id = format!("run{}-", a.id());
        if remote == "sim" {
            // A person reaches the other host seconds after the first one started: the
            // processes here wait for a sim they have not yet seen until the barrier's timeout.
            std::thread::sleep(Duration::from_secs(3));
        }
        let b = host_b(&b_out, &endpoint, remote, KEY);
        let (b_code, b_err) = finish(b, "nrb join");
        let (a_code, a_err) = finish(a, "nrb run");
        assert_eq!(
            a_code,
            Some(0),
            "{remote} remote: nrb run: {a_err}\nnrb join: {b_err}"
        );
        assert_eq!(b_code, Some(0), "{remote} remote: nrb join: {b_err}");
        assert!(b_err.contains(&format!("{remote} exit code 0")), "{b_err}");
        assert!(
            a_err.contains("gateway exit code 0") && !a_err.contains(&format!("{remote} exit")),
            "{remote} ran on this host: {a_err}"
        );
        let remote_streams = streams(&a_out);
        if let Some(d) = first_difference(&local, &remote_streams) {
            panic!("{remote} on the other host changed the streams: {d}");
        }
        assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
        let gateway_log = std::fs::read_to_string(a_out.join("logs/gateway.log")).unwrap();
        assert!(
            !gateway_log.contains("refused"),
            "a host with the key was reported refused: {gateway_log}"
        );
        std::fs::remove_dir_all(&a_out).unwrap();
        std::fs::remove_dir_all(&b_out).unwrap();
    }
}

#[test]
fn a_host_without_the_key_is_refused_and_a_lost_remote_role_stops_the_run() {
    let (a_out, b_out) = (dir("a-key"), dir("b-key"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // Paced at dt: the loop lasts about half a minute, time to kill the planner in it.
    let a = host_a(&a_out, &endpoint, "planner", &["--realtime"]);
    std::thread::sleep(Duration::from_millis(500));
    let wrong = host_b(
        &dir("b-wrong"),
        &endpoint,
        "planner",
        "not-the-key-0123456789",
    );
    let (code, err) = finish(wrong, "nrb join with the wrong key");
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("no run accepted this host"), "{err}");

    let b = host_b(&b_out, &endpoint, "planner", KEY);
    // Once the plan is in, the planner idles on the other host: kill it there.
    plan_made(&b_out);
    // `nrb join` runs as the child of the namespace's `sh` (exec'd: the same pid).
    let join_pid = b.id();
    let planner = child_pid(join_pid, "planner").expect("the planner runs under nrb join");
    let killed = Instant::now();
    let _ = Command::new("kill")
        .args(["-9", &planner.to_string()])
        .status();
    let (a_code, a_err) = finish(a, "nrb run");
    let stopped = killed.elapsed();
    let (b_code, b_err) = finish(b, "nrb join");
    assert_eq!(a_code, Some(3), "{a_err}");
    assert!(
        a_err.contains("process gateway failed") && a_err.contains("lost planner on host"),
        "{a_err}"
    );
    assert_eq!(b_code, Some(3), "{b_err}");
    assert!(
        b_err.contains("process planner failed: killed by SIGKILL"),
        "{b_err}"
    );
    let gateway_log = std::fs::read_to_string(a_out.join("logs/gateway.log")).unwrap();
    assert!(
        gateway_log.contains("refused a peer without the run's key"),
        "{gateway_log}"
    );
    eprintln!(
        "the run stopped {:.2} s after the remote planner was killed",
        stopped.as_secs_f64()
    );
    std::fs::remove_dir_all(&a_out).unwrap();
    std::fs::remove_dir_all(&b_out).unwrap();
}

/// The other host becomes unreachable mid-run without closing anything: its gateway is stopped
/// (SIGSTOP), so no keep-alive reaches this host and the link's 0.5 s lease runs out. The run stops
/// with exit 3 naming the lost role and its host.
#[test]
fn an_unreachable_host_stops_the_run() {
    let (a_out, b_out) = (dir("a-lost"), dir("b-lost"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let a = host_a(&a_out, &endpoint, "planner", &["--realtime"]);
    let b = host_b(&b_out, &endpoint, "planner", KEY);
    plan_made(&b_out);
    let gateway = child_pid(b.id(), "gateway").expect("the gateway runs under nrb join");
    let stopped_at = Instant::now();
    let _ = Command::new("kill")
        .args(["-STOP", &gateway.to_string()])
        .status();
    let (a_code, a_err) = finish(a, "nrb run");
    let noticed = stopped_at.elapsed();
    let _ = Command::new("kill")
        .args(["-CONT", &gateway.to_string()])
        .status();
    let (b_code, b_err) = finish(b, "nrb join");
    assert_eq!(a_code, Some(3), "{a_err}");
    assert!(
        a_err.contains("process gateway failed") && a_err.contains("lost planner on host"),
        "{a_err}"
    );
    // The other host finds this one gone in turn, and its planner says so.
    assert_ne!(b_code, Some(0), "{b_err}");
    eprintln!(
        "the run stopped {:.2} s after the other host went silent",
        noticed.as_secs_f64()
    );
    std::fs::remove_dir_all(&a_out).unwrap();
    std::fs::remove_dir_all(&b_out).unwrap();
}
