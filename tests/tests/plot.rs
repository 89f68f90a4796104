//! `nrb plot` through the real program: a plan from `nrb plan` becomes a PNG or an SVG, with axes
//! and a legend unless `--bare`; anything else exits 2.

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
    // Axes in metres and a legend of what is drawn; `--bare` draws neither.
    let found = std::fs::read_to_string(&plan)
        .unwrap()
        .contains("\"status\":\"found\"");
    let has = |label: &str| text.lines().any(|l| l.trim() == label);
    for label in ["x [m]", "y [m]", "tree", "goal", "start"] {
        assert!(has(label), "no {label:?} in the picture");
    }
    // A path and its ellipses are in the legend exactly when the plan has one.
    assert_eq!(has("reference"), found);
    assert_eq!(has("2σ ellipses"), found);
    let bare = dir.join("bare.svg");
    let out = nrb(&[
        "plot",
        plan.to_str().unwrap(),
        "--bare",
        "--out",
        bare.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0));
    let bare = std::fs::read_to_string(&bare).unwrap();
    assert!(
        bare.contains("polyline") && !bare.contains("<text"),
        "a bare picture has no text"
    );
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

/// Several plans of one world: the later ones' paths are drawn over the first (more lines than
/// the first alone); a plan of another world is refused (exit 2, naming the key that differs).
#[test]
fn plans_of_one_world_are_drawn_together_and_another_world_is_refused() {
    let dir = std::env::temp_dir().join(format!("nrb-plot-compare-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plan = |scenario: &str, check: &str, iterations: &str| {
        let path = dir.join(format!(
            "{}-{check}.json",
            scenario.replace(['/', '.'], "_")
        ));
        let out = nrb(&[
            "plan",
            scenario,
            "--check",
            check,
            "--iterations",
            iterations,
            "--out",
            path.to_str().unwrap(),
        ]);
        assert!(
            matches!(out.status.code(), Some(0 | 1)),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        path
    };
    let dr = plan("tests/fixtures/plan_small.toml", "dr", "60");
    let gaussian = plan("tests/fixtures/plan_small.toml", "gaussian", "60");
    let street = plan("scenarios/bicycle.toml", "dr", "1");
    let draw = |plans: &[&std::path::Path], name: &str| {
        let svg = dir.join(name);
        let mut args = vec!["plot"];
        args.extend(plans.iter().map(|p| p.to_str().unwrap()));
        args.extend(["--out", svg.to_str().unwrap()]);
        let out = nrb(&args);
        (out, svg)
    };
    let (out, alone) = draw(&[&dr], "alone.svg");
    assert_eq!(out.status.code(), Some(0));
    let (out, both) = draw(&[&dr, &gaussian], "both.svg");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("red: ") && stderr.contains("gaussian"),
        "{stderr}"
    );
    let lines = |p: &std::path::Path| {
        std::fs::read_to_string(p)
            .unwrap()
            .matches("<polyline")
            .count()
    };
    assert!(
        lines(&both) > lines(&alone),
        "{} vs {}",
        lines(&both),
        lines(&alone)
    );
    let (out, _) = draw(&[&dr, &street], "mixed.svg");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("another `world`"), "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}
