//! The binary starts and reports its version. (Its presence also makes `cargo test --workspace`
//! build `nrb`, which the end-to-end tests in `tests/` drive.)

#[test]
fn prints_version() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_nrb"))
        .arg("--version")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("nrb "));
}
