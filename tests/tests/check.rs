//! `nrb check` through the real program: the shipped scenarios pass and print their resolved JSON;
//! every invalid fixture exits 2 with a message naming the file and the key path.

use nrb_tests::{nrb, repo_root};

#[test]
fn shipped_scenarios_pass_and_print_resolved_json() {
    for (file, nz) in [
        ("scenarios/unicycle.toml", 5),
        ("scenarios/bicycle.toml", 6),
    ] {
        let out = nrb(&["check", file]);
        assert_eq!(
            out.status.code(),
            Some(0),
            "{file}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
        let mean = json["start"]["mean"].as_array().expect("start.mean");
        assert_eq!(mean.len(), nz, "{file}");
        let cov = json["start"]["covariance"]
            .as_array()
            .expect("covariance as rows");
        assert_eq!(cov.len(), nz);
        assert_eq!(cov[0].as_array().unwrap().len(), nz);
        assert!(json["risk"]["alpha_step"].as_f64().unwrap() > 0.0);
        assert!(
            json["obstacles"][0]["inflated"]["vertices"]
                .as_array()
                .unwrap()
                .len()
                >= 3
        );
    }
}

#[test]
fn invalid_fixtures_exit_2_naming_file_and_key() {
    let dir = repo_root().join("tests/fixtures/invalid");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let rel = path
            .strip_prefix(repo_root())
            .unwrap()
            .to_string_lossy()
            .to_string();
        let header = std::fs::read_to_string(&path).unwrap();
        let key = header
            .lines()
            .next()
            .unwrap()
            .split(' ')
            .nth(3)
            .unwrap()
            .to_string();
        let out = nrb(&["check", &rel]);
        assert_eq!(out.status.code(), Some(2), "{rel}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&format!("{rel}: {key}: ")), "{rel}: {err}");
        assert!(
            out.stdout.is_empty(),
            "{rel}: nothing on stdout for a bad file"
        );
        n += 1;
    }
    assert!(n >= 15);
}

#[test]
fn missing_file_and_bad_usage_exit_2() {
    let out = nrb(&["check", "scenarios/does_not_exist.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("does_not_exist.toml"));
    let out = nrb(&["frobnicate"]);
    assert_eq!(out.status.code(), Some(2));
}
