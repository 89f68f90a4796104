//! Damaged recordings: a real `run.mcap` with seeded bit flips, truncations and garbage. The
//! reader never panics or aborts (an abort would end this test binary) and a damaged file reads
//! as truncated, never as complete; `nrb inspect`, `nrb plot` and `nrb replay` answer every case
//! with exit 0, 1 or 2 and a message; a file that is not MCAP at all, or empty, is exit 2.

use nrb_core::Rng;
use nrb_tests::nrb;

/// One seeded damage of `src`: 1–4 bit flips, a cut at a random length, or random bytes.
fn damaged(src: &[u8], rng: &mut Rng) -> (&'static str, Vec<u8>) {
    let pick = |rng: &mut Rng, n: usize| rng.below(n.max(1) as u64) as usize;
    match pick(rng, 3) {
        0 => {
            let mut b = src.to_vec();
            for _ in 0..1 + pick(rng, 4) {
                let bit = pick(rng, b.len() * 8);
                b[bit / 8] ^= 1 << (bit % 8);
            }
            ("flip", b)
        }
        1 => ("cut", src[..pick(rng, src.len())].to_vec()),
        _ => {
            let n = pick(rng, 4096);
            ("garbage", (0..n).map(|_| pick(rng, 256) as u8).collect())
        }
    }
}

#[test]
fn damaged_recordings_are_reported_never_a_crash() {
    let dir = std::env::temp_dir().join(format!("nrb-damaged-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = nrb(&[
        "run",
        "tests/fixtures/plan_small.toml",
        "--out",
        dir.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let src = std::fs::read(dir.join("run.mcap")).unwrap();
    let whole = nrb_nodes::playback::read(&src).unwrap();
    assert!(whole.truncated.is_none(), "{:?}", whole.truncated);

    // The library on 2000 cases: a result, never a panic; a changed file never reads as
    // complete, wherever the change is (a chunk, a message index, the summary: the file's
    // checksums cover every byte).
    let mut rng = Rng::seed_from_u64(7);
    let (mut refused, mut truncated) = (0, 0);
    for case in 0..2000 {
        let (kind, bytes) = damaged(&src, &mut rng);
        match std::panic::catch_unwind(|| nrb_nodes::playback::read(&bytes)) {
            Err(_) => panic!("case {case} ({kind}): the reader panicked"),
            Ok(Err(_)) => refused += 1,
            Ok(Ok(r)) if r.truncated.is_some() => truncated += 1,
            Ok(Ok(r)) => assert!(
                bytes == src,
                "case {case} ({kind}): a damaged file read as complete ({} messages)",
                r.messages.len()
            ),
        }
    }
    eprintln!("2000 damaged files: {refused} refused, {truncated} read as truncated");
    assert!(refused > 0 && truncated > 0);

    // The programs on a few of them: an exit code of their own and a message, never a signal.
    // `nrb replay` starts processes for each, so it gets the first 12: 0 identical, 1 a
    // divergence (a flipped bit in a recorded number is one), 2 what the recording lacks.
    let file = dir.join("damaged.mcap");
    let png = dir.join("damaged.png");
    let logs = dir.join("replay-logs");
    for case in 0..40 {
        let (kind, bytes) = damaged(&src, &mut rng);
        std::fs::write(&file, &bytes).unwrap();
        let mut programs = vec![
            vec!["inspect", file.to_str().unwrap()],
            vec![
                "plot",
                file.to_str().unwrap(),
                "--out",
                png.to_str().unwrap(),
            ],
        ];
        if case < 12 {
            programs.push(vec![
                "replay",
                file.to_str().unwrap(),
                "--logs",
                logs.to_str().unwrap(),
            ]);
        }
        for args in programs {
            let out = nrb(&args);
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert!(
                matches!(out.status.code(), Some(0..=2)) && !stderr.contains("panicked"),
                "case {case} ({kind}), nrb {}: {:?}\n{stderr}",
                args[0],
                out.status
            );
        }
    }
    for bytes in [Vec::new(), b"not a recording at all".to_vec()] {
        std::fs::write(&file, &bytes).unwrap();
        let out = nrb(&["inspect", file.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains("not an MCAP file"), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
