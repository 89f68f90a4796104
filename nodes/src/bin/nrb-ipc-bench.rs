//! `nrb-ipc-bench [--scale F]`: one-way latency (half the round trip; p50, p99) and throughput
//! between two processes for the estimate (896 B) and reference trajectory (360 KB) messages,
//! over iceoryx2 (our bus, with its event-driven waits), zenoh on loopback TCP, and a Unix
//! socket, all measured in the same run, then what the zenoh gateway's JSON form costs for a full
//! trajectory and the time to move one through the gateway's code. The second process is this
//! program with `--echo`.

use nrb_core::math;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use nrb_bus::msg::{
    Heartbeat, MAX_REFERENCE, MAX_STATE, ReferencePoint, StateEstimate, Trajectory,
};
use nrb_bus::{Bus, Topic, topic};
use zenoh::Wait;

const TIMEOUT: Duration = Duration::from_secs(20);

fn size_of(message: &str) -> usize {
    match message {
        "estimate" => std::mem::size_of::<StateEstimate>(),
        _ => std::mem::size_of::<Trajectory>(),
    }
}

fn estimate(t: u64) -> StateEstimate {
    StateEstimate {
        t,
        len: 5,
        status: 0,
        mean: [0.5; MAX_STATE],
        covariance: [1e-3; MAX_STATE * MAX_STATE],
    }
}

fn trajectory(t: u64) -> Box<Trajectory> {
    Box::new(Trajectory {
        len: t as u32,
        found: 1,
        cost: 1.0,
        points: [ReferencePoint {
            step: t,
            x: [0.1; 4],
            u: [0.2; 2],
            p_xy: [0.0; 4],
        }; MAX_REFERENCE],
    })
}

#[derive(Debug)]
struct Figures {
    p50_us: f64,
    p99_us: f64,
    msgs_per_s: f64,
}

fn percentiles(mut rtt: Vec<f64>) -> (f64, f64) {
    rtt.sort_by(f64::total_cmp);
    let at = |q: f64| rtt[((rtt.len() - 1) as f64 * q) as usize] / 2.0 * 1e6;
    (at(0.5), at(0.99))
}

fn spawn(args: &[String]) -> anyhow::Result<Child> {
    Ok(Command::new(std::env::current_exe()?)
        .arg("--echo")
        .args(args)
        .spawn()?)
}

/// The iceoryx2 side of both processes for one message type (the bus is typed).
macro_rules! iceoryx2_bench {
    ($name:ident, $echo:ident, $ty:ty, $make:expr) => {
        fn $name(rounds: usize, count: usize, spin: bool) -> anyhow::Result<Figures> {
            let make = $make;
            let mut figures = Figures {
                p50_us: 0.0,
                p99_us: 0.0,
                msgs_per_s: 0.0,
            };
            let modes: &[&str] = if spin {
                &["spin"]
            } else {
                &["latency", "throughput"]
            };
            for &mode in modes {
                let run = format!("ipcbench{}-{}", std::process::id(), mode);
                let bus = Bus::join(&run, "bench")?;
                let tx = bus.sender(Topic::<$ty>::new(topic::BENCH_PING, "/ping"))?;
                let rx = bus.receiver(Topic::<$ty>::new(topic::BENCH_PONG, "/pong"))?;
                let ready = bus.receiver(topic::READY)?;
                let n = if mode == "throughput" { count } else { rounds };
                let mut child = spawn(&[
                    "iceoryx2".into(),
                    stringify!($ty).into(),
                    run.clone(),
                    mode.into(),
                    n.to_string(),
                ])?;
                ready
                    .recv_timeout(TIMEOUT)?
                    .context("the echo process did not come up")?;
                if mode != "throughput" {
                    let mut rtt = Vec::with_capacity(n);
                    for k in 0..n {
                        let m = make(k as u64);
                        let t0 = Instant::now();
                        tx.send(&m)?;
                        if spin {
                            while rx.try_recv()?.is_none() {}
                        } else {
                            rx.recv_timeout(TIMEOUT)?.context("no echo")?;
                        }
                        rtt.push(t0.elapsed().as_secs_f64());
                    }
                    let warm = rtt.split_off(n / 10);
                    (figures.p50_us, figures.p99_us) = percentiles(warm);
                } else {
                    let m = make(0);
                    let t0 = Instant::now();
                    for _ in 0..n {
                        tx.send(&m)?;
                    }
                    rx.recv_timeout(TIMEOUT)?.context("no acknowledgement")?;
                    figures.msgs_per_s = n as f64 / t0.elapsed().as_secs_f64();
                }
                child.wait()?;
            }
            Ok(figures)
        }

        fn $echo(run: &str, mode: &str, n: usize) -> anyhow::Result<()> {
            let make = $make;
            let bus = Bus::join(run, "echo")?;
            let rx = bus.receiver(Topic::<$ty>::new(topic::BENCH_PING, "/ping"))?;
            let tx = bus.sender(Topic::<$ty>::new(topic::BENCH_PONG, "/pong"))?;
            // Kept alive: a publisher dropped before the subscriber connected loses its samples.
            let ready = bus.sender(topic::READY)?;
            ready.send(&Heartbeat {
                process: 0,
                _reserved: 0,
                seq: 0,
            })?;
            for _ in 0..n {
                let m = if mode == "spin" {
                    loop {
                        if let Some(m) = rx.try_recv()? {
                            break m;
                        }
                    }
                } else {
                    rx.recv_timeout(TIMEOUT)?.context("no ping")?
                };
                if mode != "throughput" {
                    tx.send(&m)?;
                }
            }
            if mode == "throughput" {
                tx.send(&make(1))?;
            }
            Ok(())
        }
    };
}

iceoryx2_bench!(iox_estimate, iox_estimate_echo, StateEstimate, estimate);
iceoryx2_bench!(iox_trajectory, iox_trajectory_echo, Trajectory, |t| {
    *trajectory(t)
});

fn unix_bench(message: &str, rounds: usize, count: usize) -> anyhow::Result<Figures> {
    let size = size_of(message);
    let mut figures = Figures {
        p50_us: 0.0,
        p99_us: 0.0,
        msgs_per_s: 0.0,
    };
    for mode in ["latency", "throughput"] {
        let path = std::env::temp_dir().join(format!("nrb-ipc-{}-{mode}.sock", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let listener = UnixListener::bind(&path)?;
        let n = if mode == "latency" { rounds } else { count };
        let mut child = spawn(&[
            "unix".into(),
            message.into(),
            path.display().to_string(),
            mode.into(),
            n.to_string(),
        ])?;
        let (mut s, _) = listener.accept()?;
        let mut buf = vec![7u8; size];
        if mode == "latency" {
            let mut rtt = Vec::with_capacity(n);
            for _ in 0..n {
                let t0 = Instant::now();
                s.write_all(&buf)?;
                s.read_exact(&mut buf)?;
                rtt.push(t0.elapsed().as_secs_f64());
            }
            let warm = rtt.split_off(n / 10);
            (figures.p50_us, figures.p99_us) = percentiles(warm);
        } else {
            let t0 = Instant::now();
            for _ in 0..n {
                s.write_all(&buf)?;
            }
            let mut ack = [0u8; 1];
            s.read_exact(&mut ack)?;
            figures.msgs_per_s = n as f64 / t0.elapsed().as_secs_f64();
        }
        child.wait()?;
        let _ = std::fs::remove_file(&path);
    }
    Ok(figures)
}

fn unix_echo(message: &str, path: &str, mode: &str, n: usize) -> anyhow::Result<()> {
    let mut s = UnixStream::connect(path)?;
    let mut buf = vec![0u8; size_of(message)];
    for _ in 0..n {
        s.read_exact(&mut buf)?;
        if mode == "latency" {
            s.write_all(&buf)?;
        }
    }
    if mode == "throughput" {
        s.write_all(&[1])?;
    }
    Ok(())
}

fn zenoh_session(listen: Option<&str>, connect: Option<&str>) -> anyhow::Result<zenoh::Session> {
    zenoh::open(nrb_nodes::bridge::config(listen, connect)?)
        .wait()
        .map_err(|e| anyhow!("zenoh: {e}"))
}

type ZenohSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A publisher on `out` (blocking congestion control, express, as the bridge's) and a
/// subscriber on `back`: the two ends of one side of the ping-pong.
fn zenoh_ends<'a>(
    session: &'a zenoh::Session,
    out: &'static str,
    back: &'static str,
) -> anyhow::Result<(zenoh::pubsub::Publisher<'a>, ZenohSubscriber)> {
    let publisher = session
        .declare_publisher(out)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let subscriber = session
        .declare_subscriber(back)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    Ok((publisher, subscriber))
}

fn zenoh_bench(message: &str, rounds: usize, count: usize) -> anyhow::Result<Figures> {
    let size = size_of(message);
    let mut figures = Figures {
        p50_us: 0.0,
        p99_us: 0.0,
        msgs_per_s: 0.0,
    };
    for mode in ["latency", "throughput"] {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let session = zenoh_session(Some(&endpoint), None)?;
        let (ping, pong) = zenoh_ends(&session, "nrbbench/ping", "nrbbench/pong")?;
        let n = if mode == "latency" { rounds } else { count };
        let mut child = spawn(&[
            "zenoh".into(),
            message.into(),
            endpoint,
            mode.into(),
            n.to_string(),
        ])?;
        // The child says hello (1 byte) until its subscriber sees our first message.
        let hello = pong.recv_timeout(TIMEOUT).map_err(|e| anyhow!("{e}"))?;
        if hello.is_none() {
            bail!("the zenoh echo process did not come up");
        }
        let buf = vec![7u8; size];
        let wait_reply = |want: usize| -> anyhow::Result<()> {
            loop {
                let s = pong
                    .recv_timeout(TIMEOUT)
                    .map_err(|e| anyhow!("{e}"))?
                    .context("no zenoh reply")?;
                if s.payload().len() == want {
                    return Ok(());
                }
            }
        };
        if mode == "latency" {
            let mut rtt = Vec::with_capacity(n);
            for _ in 0..n {
                let t0 = Instant::now();
                ping.put(buf.clone()).wait().map_err(|e| anyhow!("{e}"))?;
                wait_reply(size)?;
                rtt.push(t0.elapsed().as_secs_f64());
            }
            let warm = rtt.split_off(n / 10);
            (figures.p50_us, figures.p99_us) = percentiles(warm);
        } else {
            let t0 = Instant::now();
            for _ in 0..n {
                ping.put(buf.clone()).wait().map_err(|e| anyhow!("{e}"))?;
            }
            wait_reply(2)?;
            figures.msgs_per_s = n as f64 / t0.elapsed().as_secs_f64();
        }
        child.wait()?;
        drop(ping);
        session.close().wait().map_err(|e| anyhow!("{e}"))?;
    }
    Ok(figures)
}

fn zenoh_echo(endpoint: &str, mode: &str, n: usize) -> anyhow::Result<()> {
    let session = zenoh_session(None, Some(endpoint))?;
    let (pong, ping) = zenoh_ends(&session, "nrbbench/pong", "nrbbench/ping")?;
    let first = loop {
        pong.put(vec![0u8]).wait().map_err(|e| anyhow!("{e}"))?;
        if let Some(s) = ping
            .recv_timeout(Duration::from_millis(50))
            .map_err(|e| anyhow!("{e}"))?
        {
            break s;
        }
    };
    let handle = |s: zenoh::sample::Sample| -> anyhow::Result<()> {
        if mode == "latency" {
            pong.put(s.payload().to_bytes().to_vec())
                .wait()
                .map_err(|e| anyhow!("{e}"))?;
        }
        Ok(())
    };
    handle(first)?;
    for _ in 1..n {
        let s = ping
            .recv_timeout(TIMEOUT)
            .map_err(|e| anyhow!("{e}"))?
            .context("no ping")?;
        handle(s)?;
    }
    if mode == "throughput" {
        pong.put(vec![0u8; 2]).wait().map_err(|e| anyhow!("{e}"))?;
    }
    Ok(())
}

/// The zenoh gateway carries each message as its JSON form: what encoding and decoding that
/// costs for a full trajectory (every point distinct, as a real reference has), checked to come
/// back bit for bit.
fn gateway_form() -> anyhow::Result<()> {
    let mut m = trajectory(MAX_REFERENCE as u64);
    for (k, p) in m.points.iter_mut().enumerate() {
        let f = k as f64 * 1e-3;
        p.step = k as u64;
        p.x = [f, 2.0 * f + 0.1, math::sin(f), 0.0];
        p.u = [0.3 + f, -0.2 * f];
        p.p_xy = [1e-4 * (1.0 + f), 1e-6, 1e-6, 2e-4 * (1.0 + f)];
    }
    let (mut encode, mut decode, mut via_value, mut bytes) =
        (Vec::new(), Vec::new(), Vec::new(), 0);
    for _ in 0..21 {
        let t0 = Instant::now();
        let text = nrb_bus::json::encode_bytes(&*m);
        encode.push(t0.elapsed().as_secs_f64());
        bytes = text.len();
        let t1 = Instant::now();
        let back = nrb_bus::json::decode_bytes::<Trajectory>(&text)?;
        decode.push(t1.elapsed().as_secs_f64());
        anyhow::ensure!(back == m, "the trajectory did not come back bit for bit");
        // What the gateway did before: parse into a `Value`, then read the message from it.
        let t2 = Instant::now();
        let v: serde_json::Value = serde_json::from_slice(&text)?;
        let back = nrb_bus::json::decode::<Trajectory>(&v)?;
        via_value.push(t2.elapsed().as_secs_f64());
        anyhow::ensure!(back == m, "the trajectory did not come back bit for bit");
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2] * 1e3
    };
    println!(
        "\nThe gateway's JSON form of a trajectory of {MAX_REFERENCE} points ({bytes} bytes): encode {:.2} ms, decode {:.2} ms (through a serde_json::Value: {:.2} ms; medians of 21)",
        median(encode),
        median(decode),
        median(via_value)
    );
    let mut hops: Vec<f64> = nrb_nodes::gateway::hop_times(topic::TRAJECTORY, &*m, 41)?
        .iter()
        .map(Duration::as_secs_f64)
        .collect();
    hops.sort_by(f64::total_cmp);
    println!(
        "Moving it from one bus to another through the gateway's code and zenoh on loopback: p50 {:.2} ms, max {:.2} ms (41 trips)",
        hops[hops.len() / 2] * 1e3,
        hops[hops.len() - 1] * 1e3
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--echo") {
        let (transport, message, address, mode) = (&args[1], &args[2], &args[3], &args[4]);
        let n: usize = args[5].parse()?;
        return match (transport.as_str(), message.as_str()) {
            ("iceoryx2", "StateEstimate") => iox_estimate_echo(address, mode, n),
            ("iceoryx2", _) => iox_trajectory_echo(address, mode, n),
            ("unix", m) => unix_echo(m, address, mode, n),
            (_, _) => zenoh_echo(address, mode, n),
        };
    }
    let scale: f64 = match args.iter().position(|a| a == "--scale") {
        Some(i) => args.get(i + 1).context("--scale F")?.parse()?,
        None => 1.0,
    };
    let n = |base: usize| ((base as f64 * scale) as usize).max(20);
    println!("| transport | message | one-way p50 | one-way p99 | throughput |");
    println!("|---|---|---|---|---|");
    for (message, rounds, count) in [
        ("estimate", n(20_000), n(100_000)),
        ("trajectory", n(1_000), n(2_000)),
    ] {
        let bytes = size_of(message);
        for transport in ["iceoryx2", "iceoryx2 (busy poll)", "zenoh", "unix socket"] {
            let spin = transport.contains("poll");
            let f = match (transport, message) {
                (t, "estimate") if t.starts_with("iceoryx2") => iox_estimate(rounds, count, spin)?,
                (t, _) if t.starts_with("iceoryx2") => iox_trajectory(rounds, count, spin)?,
                ("zenoh", m) => zenoh_bench(m, rounds, count)?,
                (_, m) => unix_bench(m, rounds, count)?,
            };
            let throughput = if spin {
                "—".to_string()
            } else {
                format!(
                    "{:.0} msg/s ({:.0} MB/s)",
                    f.msgs_per_s,
                    f.msgs_per_s * bytes as f64 / 1e6
                )
            };
            println!(
                "| {transport} | {message} ({bytes} B) | {:.2} µs | {:.2} µs | {throughput} |",
                f.p50_us, f.p99_us
            );
        }
    }
    gateway_form()
}
