//! `nrb plot` through the real program: a plan from `nrb plan` becomes a PNG or an SVG; anything
//! else exits 2.

use nrb_tests::nrb;

#[test]
fn plan_to_png_and_svg() {
    let dir = std::env::temp_dir().join(format!("nrb-plot-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plan = dir.join("plan.json");
    let out = nrb(&[
        "plan",
        "tests/fixtures/plan_small.toml",
        "--iterations",
        "60",
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(
        matches!(out.status.code(), Some(0) | Some(1)),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let png = dir.join("plan.png");
    let out = nrb(&[
        "plot",
        plan.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let svg = dir.join("plan.svg");
    let out = nrb(&[
        "plot",
        plan.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0));
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("<svg") && text.contains("polyline"));
    let out = nrb(&[
        "plot",
        plan.to_str().unwrap(),
        "--out",
        dir.join("plan.bmp").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let out = nrb(&[
        "plot",
        "scenarios/unicycle.toml",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).ok();
}
