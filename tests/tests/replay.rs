//! `nrb replay` through the real binary: a recorded run replayed into fresh perception and
//! controller processes is identical bit for bit (both together and each alone); a copy of the
//! recording with one number changed is reported at exactly that topic, step and field; a
//! damaged one is bad input naming what it lacks. Only a replay that diverged (or failed) keeps
//! its logs' temporary directory, and names it.

use std::borrow::Cow;
use std::io::BufWriter;
use std::path::Path;
use std::process::{Command, Stdio};

use nrb_tests::{nrb_binary, recorded_run, repo_root};
use serde_json::Value;

/// A copy of `src` where `field[index]` of the `topic` message at step `t` is increased by
/// `delta`.
fn modified_copy(
    src: &Path,
    dst: &Path,
    topic: &str,
    t: u64,
    field: &str,
    index: usize,
    delta: f64,
) {
    let bytes = std::fs::read(src).unwrap();
    let mut w = mcap::Writer::new(BufWriter::new(std::fs::File::create(dst).unwrap())).unwrap();
    for record in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Metadata(m) = record.unwrap() {
            w.write_metadata(&m).unwrap();
        }
    }
    let mut changed = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == topic {
            let mut v: Value = serde_json::from_slice(&m.data).unwrap();
            if v["t"] == t {
                let x = v[field][index].as_f64().unwrap();
                v[field][index] = serde_json::json!(x + delta);
                m.data = Cow::Owned(serde_json::to_vec(&v).unwrap());
                changed += 1;
            }
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    assert_eq!(changed, 1);
}

/// Runs `nrb replay` and says, besides its exit code and output, whether the temporary
/// directory of its logs (`nrb-replay-PID`) is still there.
fn replay_leaving(file: &Path, nodes: &str) -> (Option<i32>, String, bool) {
    let child = Command::new(nrb_binary())
        .args(["replay", file.to_str().unwrap(), "--nodes", nodes])
        .current_dir(repo_root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let logs = std::env::temp_dir().join(format!("nrb-replay-{}", child.id()));
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let left = logs.exists();
    if left {
        assert!(
            text.contains(&format!("logs are in {}", logs.display())),
            "{} left unnamed: {text}",
            logs.display()
        );
        assert!(logs.join("scenario.toml").exists(), "{text}");
        std::fs::remove_dir_all(&logs).unwrap();
    }
    (out.status.code(), text, left)
}

fn replay(file: &Path, nodes: &str) -> (Option<i32>, String) {
    let (code, text, _) = replay_leaving(file, nodes);
    (code, text)
}

#[test]
fn a_replayed_run_is_identical_and_a_changed_number_is_found() {
    let dir = recorded_run("replay-a", &[]);
    let file = dir.join("run.mcap");
    for nodes in ["perception,controller", "perception", "controller"] {
        let (code, text, left) = replay_leaving(&file, nodes);
        assert_eq!(code, Some(0), "{nodes}: {text}");
        assert!(text.contains("all identical"), "{nodes}: {text}");
        assert!(!left, "{nodes}: an identical replay left its logs: {text}");
    }
    let changed = dir.join("changed.mcap");
    modified_copy(&file, &changed, "/perception/estimate", 10, "mean", 0, 1e-6);
    let (code, text, left) = replay_leaving(&changed, "perception,controller");
    assert_eq!(code, Some(1), "{text}");
    assert!(left, "a divergent replay removed its logs: {text}");
    assert!(
        text.contains("divergence on /perception/estimate at step 10, field mean[0]"),
        "{text}"
    );
    // The controller alone is fed the changed estimate: its input at that step differs.
    let (code, text) = replay(&changed, "controller");
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("divergence on /controller/input at step 10"),
        "{text}"
    );
    // A copy with one bit flipped mid-file, inside a chunk: it is read only up to that chunk, and
    // replay either says what the recording then lacks (exit 2) or compares the part it holds and
    // says so (exit 0), never a divergence.
    let bytes = std::fs::read(&file).unwrap();
    let mut damaged = bytes.clone();
    let middle = damaged.len() / 2;
    damaged[middle] ^= 0x10;
    let cut = dir.join("damaged.mcap");
    std::fs::write(&cut, &damaged).unwrap();
    let (code, text) = replay(&cut, "perception,controller");
    assert!(matches!(code, Some(0 | 2)), "{text}");
    assert!(!text.contains("divergence"), "{text}");
    // Where the flipped bit lands depends on the run (its log times and solve times are
    // recorded): before the plan, before the first control input, or in the loop.
    assert!(
        text.contains("no /planner/trajectory")
            || text.contains("nothing to replay (it is cut")
            || text.contains("it was cut")
            || text.contains("of the part the recording holds: it is cut"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn replay_refuses_bad_input() {
    let (code, text) = replay(Path::new("Cargo.toml"), "perception");
    assert_eq!(code, Some(2), "{text}");
    let (code, text) = replay(Path::new("no/such/file.mcap"), "perception");
    assert_eq!(code, Some(2), "{text}");
    let (code, text) = replay(Path::new("no/such/file.mcap"), "planner");
    assert_eq!(code, Some(2), "{text}");
}
