//! Recorder write throughput: one control input (the most frequent small message) converted to
//! JSON and written to MCAP (zstd chunks), the MCAP writer alone on the same bytes, and the
//! robot's scene update (the most frequent scene message, drawn at every step) to JSON.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::io::BufWriter;

use criterion::{Criterion, criterion_group, criterion_main};
use nrb_bus::json;
use nrb_bus::msg::ControlInput;
use nrb_nodes::recorder::Recording;

fn benches(c: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/unicycle.toml");
    let text = std::fs::read_to_string(path).unwrap();
    let s = nrb_core::Scenario::from_toml_str(&text, path).unwrap();
    let dir = std::env::temp_dir().join(format!("nrb-bench-recorder-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rec = Recording::create(
        &dir.join("bench.mcap"),
        &s,
        &text,
        1,
        "bench",
        &BTreeMap::new(),
    )
    .unwrap();
    let mut t = 0u64;
    c.bench_function("recorder write control input (JSON + MCAP)", |b| {
        b.iter(|| {
            t += 1;
            let m = ControlInput {
                t,
                u: [0.1 + t as f64 * 1e-6, -0.2],
                status: 0,
                iterations: 2,
                solve_ns: 12_000,
            };
            rec.write_bytes("/controller/input", black_box(&json::encode_bytes(&m)))
                .unwrap();
        })
    });
    let bytes = serde_json::to_vec(&json::encode(&ControlInput {
        t: 1,
        u: [0.1, -0.2],
        status: 0,
        iterations: 2,
        solve_ns: 12_000,
    }))
    .unwrap();
    let file = std::fs::File::create(dir.join("raw.mcap")).unwrap();
    let mut w = mcap::Writer::new(BufWriter::new(file)).unwrap();
    let schema = w
        .add_schema("nrb.ControlInput", "jsonschema", b"{}")
        .unwrap();
    let ch = w
        .add_channel(schema, "/controller/input", "json", &BTreeMap::new())
        .unwrap();
    let mut seq = 0u32;
    c.bench_function("mcap writer alone, same message", |b| {
        b.iter(|| {
            seq += 1;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: seq,
                    log_time: u64::from(seq),
                    publish_time: u64::from(seq),
                },
                black_box(&bytes),
            )
            .unwrap();
        })
    });
    w.finish().unwrap();
    let n = s.model.state_dim();
    let truth = vec![1.0; n];
    let mean = vec![1.01; n];
    let mut cov = vec![0.0; n * n];
    for i in 0..n {
        cov[i * n + i] = 1e-4;
    }
    let mut ns = 0u64;
    c.bench_function("scene: the robot's update to JSON", |b| {
        b.iter(|| {
            ns += 1;
            let u = nrb_nodes::scene::robot(&s, ns, black_box(&truth), Some((&mean, &cov)));
            black_box(serde_json::to_vec(&u).unwrap())
        })
    });
    drop(rec);
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(recorder, benches);
criterion_main!(recorder);
