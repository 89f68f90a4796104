//! `nrb run` when the disk fills: the recording goes to a tmpfs smaller than the run's
//! recording, made by the test. The run must stop with exit 3 naming the recorder and the
//! reason (the log file is on the same full disk, so the reason has to reach the summary some
//! other way), every other process must end by itself with exit 0, the chunks written before the
//! disk filled must read back, and nothing may be left in shared memory.
//!
//! Mounting needs the privilege to mount (root, as on CI); without it the test fails and says so.

use std::path::{Path, PathBuf};
use std::process::Command;

use nrb_nodes::playback;
use nrb_tests::{leftovers, nrb, nrb_ok};
use serde_json::Value;

/// A tmpfs of a given size at a fresh directory, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(tag: &str, bytes: u64) -> Self {
        let dir = std::env::temp_dir().join(format!("nrb-full-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
            .arg(&dir)
            .output()
            .expect("mount starts");
        assert!(
            out.status.success(),
            "this test mounts a small tmpfs, which needs the privilege to mount (root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Self(dir)
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

fn run_into(out: &Path) -> (Option<i32>, String) {
    let o = nrb(&[
        "run",
        "tests/fixtures/plan_small.toml",
        "--out",
        out.to_str().unwrap(),
    ]);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The summary's `processes:` line says every process but the recorder exited 0.
fn others_exit_0(stderr: &str) {
    let processes = stderr
        .lines()
        .find_map(|l| l.strip_prefix("processes:"))
        .unwrap_or_else(|| panic!("no processes line: {stderr}"));
    for role in ["sim", "perception", "controller", "planner"] {
        assert!(
            processes.contains(&format!("{role} exit code 0")),
            "{role}: {processes}\n(the summary names why a process failed)\n{stderr}"
        );
    }
}

#[test]
fn a_full_disk_stops_the_run_naming_the_recorder_and_keeps_what_was_written() {
    // The complete recording of this run is about 270 kB: the disk fills part way.
    let fs = Tmpfs::mount("rec", 160 * 1024);
    let out = fs.0.join("out");
    let (code, stderr) = run_into(&out);
    eprintln!("{stderr}");
    assert_eq!(code, Some(3), "{stderr}");
    assert!(
        stderr.contains("error: process recorder failed: exit code 1"),
        "{stderr}"
    );
    assert!(stderr.contains("No space left on device"), "{stderr}");
    // The others were stopped and left on their own, none by SIGKILL.
    others_exit_0(&stderr);

    // What was written before the disk filled reads back, every message through its type.
    let file = out.join("run.mcap");
    let inspect = nrb_ok(&["inspect", file.to_str().unwrap(), "--json"]);
    let doc: Value = serde_json::from_slice(&inspect.stdout).unwrap();
    assert_eq!(doc["truncated"], true, "{doc}");
    assert_eq!(doc["damaged"], Value::Array(vec![]), "{doc}");
    let rec = playback::read(&std::fs::read(&file).unwrap()).unwrap();
    let estimates = rec.on("/perception/estimate").count();
    assert!(estimates > 10, "only {estimates} estimates survived");
    let run_id = rec.metadata["run"]["run_id"].clone();
    assert!(!run_id.is_empty());
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
}

#[test]
fn an_output_directory_on_a_full_disk_is_refused_naming_the_file() {
    // So full that not even the header of the recording fits.
    let fs = Tmpfs::mount("empty", 4096);
    std::fs::write(fs.0.join("filler"), vec![0u8; 4096]).ok();
    let out = fs.0.join("out");
    let (code, stderr) = run_into(&out);
    assert_eq!(code, Some(3), "{stderr}");
    assert!(
        stderr.contains("error: process recorder failed")
            && stderr.contains("No space left on device")
            && stderr.contains("run.mcap"),
        "{stderr}"
    );
    // Stopped while they waited at the start barrier, not left to its timeout.
    others_exit_0(&stderr);
}
