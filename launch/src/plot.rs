//! `nrb plot FILE.json|FILE.mcap`: draws a plan — world, inflated obstacles (at t = 0), goal
//! region, tree, reference path and the 2σ position ellipses along it — as PNG or SVG (by the
//! output's extension). For a recording it adds the true path (black) and the estimated path with
//! its 2σ ellipses (green). Further plans of the same world are drawn over the first, each its
//! reference path and 2σ ellipses in its own colour (the paper's comparison of checks and
//! estimators). Axes in metres with ticks and a legend of what is drawn, unless `--bare`. Reads
//! only the files, so it also draws plans and runs made elsewhere.

use nrb_core::math;
use std::path::Path;

use anyhow::{Context, bail};
use nrb_bus::topic;
use nrb_nodes::recorder::{SCENARIO_TOPIC, ScenarioRecord};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use serde_json::{Value, json};

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn point(v: &Value) -> (f64, f64) {
    (f(&v[0]), f(&v[1]))
}

/// The font of the axes and the legend, carried in the binary so that a picture reads the same
/// on a machine without fonts (DejaVu Sans, its licence beside it in `launch/assets/`).
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    anyhow::ensure!(ok, "the plot's font cannot be read");
    Ok(())
}

/// What a picture shows besides the drawing itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// Axes in metres with ticks, and a legend of what is drawn.
    Labelled,
    /// The drawing alone (the picture `nrb plot` drew before it had axes).
    Bare,
}

/// A legend entry's sample: a short line in `colour`.
fn line_sample(colour: RGBAColor, width: u32) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(width))
}

/// A legend entry's sample: a small filled square.
fn box_sample(colour: RGBAColor) -> impl Fn((i32, i32)) -> Rectangle<(i32, i32)> {
    move |(x, y)| Rectangle::new([(x, y - 5), (x + 18, y + 5)], colour.filled())
}

/// The 2σ ellipse of a 2×2 covariance around `c`, as a closed polygon.
fn ellipse(c: (f64, f64), cov: [[f64; 2]; 2]) -> Vec<(f64, f64)> {
    let (a, b, d) = (cov[0][0], cov[0][1], cov[1][1]);
    let tr = 0.5 * (a + d);
    let disc = (0.25 * (a - d).powi(2) + b * b).sqrt();
    let (l1, l2) = ((tr + disc).max(0.0), (tr - disc).max(0.0));
    let angle = 0.5 * math::atan2(2.0 * b, a - d);
    let (s, co) = math::sin_cos(angle);
    (0..=48)
        .map(|k| {
            let t = k as f64 / 48.0 * std::f64::consts::TAU;
            let (x, y) = (
                2.0 * l1.sqrt() * math::cos(t),
                2.0 * l2.sqrt() * math::sin(t),
            );
            (c.0 + co * x - s * y, c.1 + s * x + co * y)
        })
        .collect()
}

/// The colour of each plan drawn together, in order, with the name `nrb plot` prints for it;
/// plans past the table are grey.
const PLAN_COLOURS: [(&str, RGBColor); 4] = [
    ("blue", BLUE),
    ("red", RGBColor(210, 30, 30)),
    ("green", RGBColor(20, 150, 60)),
    ("purple", RGBColor(130, 50, 170)),
];

/// The colour of the `k`-th plan drawn, and its name.
pub fn plan_colour(k: usize) -> (&'static str, RGBColor) {
    PLAN_COLOURS
        .get(k)
        .copied()
        .unwrap_or(("grey", RGBColor(120, 120, 120)))
}

/// The image kind of `output` by its extension; bad input naming `flag` otherwise (checked
/// before any work, and again when drawing).
pub fn image_kind(output: &Path, flag: &str) -> anyhow::Result<&'static str> {
    match output.extension().and_then(|e| e.to_str()) {
        Some("png") => Ok("png"),
        Some("svg") => Ok("svg"),
        _ => bail!("{flag} must end in .png or .svg: {}", output.display()),
    }
}

/// A reference path and its 2σ ellipses (every 5th step and the last).
/// `names`: the legend's names of the path and of its ellipses (`None`: not in the legend).
fn draw_reference<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    plan: &Value,
    path_colour: RGBColor,
    ellipse_colour: RGBColor,
    names: Option<(String, String)>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e| anyhow::anyhow!("{e:?}");
    let traj = plan["trajectory"].as_array().cloned().unwrap_or_default();
    let path: Vec<(f64, f64)> = traj.iter().map(|t| point(&t["mean"])).collect();
    let drawn = chart
        .draw_series(std::iter::once(PathElement::new(
            path,
            path_colour.stroke_width(3),
        )))
        .map_err(err)?;
    // A plan without a path (`not_found`) has nothing of its own in the legend.
    let (path_name, ellipse_name) = names.filter(|_| traj.len() > 1).unzip();
    if let Some(name) = path_name {
        drawn
            .label(name)
            .legend(line_sample(path_colour.to_rgba(), 3));
    }
    let mut ellipse_name = ellipse_name;
    for (k, t) in traj.iter().enumerate() {
        if (k % 5 != 0 && k + 1 != traj.len()) || t["covariance"].is_null() {
            continue;
        }
        let c = &t["covariance"];
        let cov = [[f(&c[0][0]), f(&c[0][1])], [f(&c[1][0]), f(&c[1][1])]];
        let e = ellipse(point(&t["mean"]), cov);
        let drawn = chart
            .draw_series(std::iter::once(PathElement::new(e, ellipse_colour)))
            .map_err(err)?;
        if let Some(name) = ellipse_name.take() {
            drawn
                .label(name)
                .legend(line_sample(ellipse_colour.to_rgba(), 1));
        }
    }
    Ok(())
}

/// `names`: the legend's name of each plan (`nrb plot`'s file names), the first plan's first.
fn draw<DB: DrawingBackend>(
    area: DrawingArea<DB, Shift>,
    plan: &Value,
    others: &[Value],
    names: &[String],
    frame: Frame,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let labelled = frame == Frame::Labelled;
    let world = &plan["world"];
    let (x0, x1, y0, y1) = (
        f(&world["x"][0]),
        f(&world["x"][1]),
        f(&world["y"][0]),
        f(&world["y"][1]),
    );
    area.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut builder = ChartBuilder::on(&area);
    builder.margin(10);
    if labelled {
        builder.x_label_area_size(40).y_label_area_size(52);
    }
    let mut chart = builder
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let err = |e| anyhow::anyhow!("{e:?}");
    if labelled {
        // Grid lines at the labelled ticks only, faint: the picture is the plan, not the grid.
        // About one tick label per 80 px across and 60 px up, so that they never overlap on a
        // narrow world (the bicycle's street).
        let (w, h) = area.dim_in_pixel();
        let metres = |v: &f64| {
            let t = format!("{v:.3}");
            t.trim_end_matches('0').trim_end_matches('.').to_string()
        };
        chart
            .configure_mesh()
            .x_labels((w as usize / 80).max(2))
            .y_labels((h as usize / 60).max(2))
            .x_label_formatter(&metres)
            .y_label_formatter(&metres)
            .x_desc("x [m]")
            .y_desc("y [m]")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .draw()
            .map_err(err)?;
    }
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)],
            BLACK.stroke_width(2),
        )))
        .map_err(err)?;
    let obstacle_colour = RGBColor(90, 90, 90).mix(0.8);
    for (k, o) in plan["obstacles"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
    {
        let pts: Vec<(f64, f64)> = o["vertices"]
            .as_array()
            .into_iter()
            .flatten()
            .map(point)
            .collect();
        let drawn = chart
            .draw_series(std::iter::once(Polygon::new(pts, obstacle_colour.filled())))
            .map_err(err)?;
        if labelled && k == 0 {
            drawn
                .label("obstacles (inflated)")
                .legend(box_sample(obstacle_colour));
        }
    }
    let goal = &plan["goal"];
    let (gx0, gx1, gy0, gy1) = (
        f(&goal["x"][0]),
        f(&goal["x"][1]),
        f(&goal["y"][0]),
        f(&goal["y"][1]),
    );
    let drawn = chart
        .draw_series(std::iter::once(Polygon::new(
            vec![(gx0, gy0), (gx1, gy0), (gx1, gy1), (gx0, gy1)],
            GREEN.mix(0.25).filled(),
        )))
        .map_err(err)?;
    if labelled {
        drawn.label("goal").legend(box_sample(GREEN.mix(0.25)));
    }
    // The tree: each edge from its parent's terminal position.
    let tree = plan["tree"].as_array().cloned().unwrap_or_default();
    let orange = RGBColor(240, 150, 40).mix(0.7);
    let mut tree_named = !labelled;
    for node in &tree {
        let Some(parent) = node["parent"].as_u64() else {
            continue;
        };
        let Some(p) = tree.get(parent as usize).map(|n| &n["mean"]) else {
            continue;
        };
        let mut line = vec![(f(&p[0]), f(&p[1]))];
        match node["edge"].as_array() {
            Some(edge) if !edge.is_empty() => line.extend(edge.iter().map(point)),
            // A recorded tree carries node states only: straight segments.
            _ => line.push(point(&node["mean"])),
        }
        let drawn = chart
            .draw_series(std::iter::once(PathElement::new(line, orange)))
            .map_err(err)?;
        if !std::mem::replace(&mut tree_named, true) {
            drawn.label("tree").legend(line_sample(orange, 1));
        }
    }
    // Alone, a plan's ellipses are red against its blue path; among several, each plan's
    // ellipses take its path's colour so that they can be told apart.
    let first = plan_colour(0).1;
    let first_ellipses = if others.is_empty() { RED } else { first };
    let legend = |k: usize| -> Option<(String, String)> {
        if !labelled {
            return None;
        }
        Some(if others.is_empty() {
            ("reference".into(), "2σ ellipses".into())
        } else {
            let name = names
                .get(k)
                .cloned()
                .unwrap_or_else(|| format!("plan {}", k + 1));
            (format!("{name}: reference"), format!("{name}: 2σ ellipses"))
        })
    };
    draw_reference(&mut chart, plan, first, first_ellipses, legend(0))?;
    for (k, other) in others.iter().enumerate() {
        let c = plan_colour(k + 1).1;
        draw_reference(&mut chart, other, c, c, legend(k + 1))?;
    }
    // Monte Carlo trials: true paths, red where the trial collided or left the world.
    let (mut safe_named, mut violated_named) = (!labelled, !labelled);
    for run in plan["runs"].as_array().into_iter().flatten() {
        let path: Vec<(f64, f64)> = run["path"]
            .as_array()
            .into_iter()
            .flatten()
            .map(point)
            .collect();
        let violated = run["violated"] == true;
        let color = if violated {
            RGBColor(220, 30, 30).mix(0.5)
        } else {
            RGBColor(20, 150, 60).mix(0.35)
        };
        let drawn = chart
            .draw_series(std::iter::once(PathElement::new(path, color)))
            .map_err(err)?;
        let (named, name) = if violated {
            (
                &mut violated_named,
                "trials that collided or left the world",
            )
        } else {
            (&mut safe_named, "trials")
        };
        if !std::mem::replace(named, true) {
            drawn.label(name).legend(line_sample(color, 1));
        }
    }
    // A recorded run: what happened (truth) and what the robot believed (estimate, 2σ).
    let truth: Vec<(f64, f64)> = plan["truth"]
        .as_array()
        .into_iter()
        .flatten()
        .map(point)
        .collect();
    if truth.len() > 1 {
        let drawn = chart
            .draw_series(std::iter::once(PathElement::new(
                truth,
                BLACK.stroke_width(2),
            )))
            .map_err(err)?;
        if labelled {
            drawn
                .label("true path")
                .legend(line_sample(BLACK.to_rgba(), 2));
        }
    }
    let estimates = plan["estimates"].as_array().cloned().unwrap_or_default();
    let green = RGBColor(20, 150, 60);
    let est_path: Vec<(f64, f64)> = estimates.iter().map(|e| point(&e["mean"])).collect();
    if est_path.len() > 1 {
        let drawn = chart
            .draw_series(std::iter::once(PathElement::new(
                est_path,
                green.stroke_width(1),
            )))
            .map_err(err)?;
        if labelled {
            drawn
                .label("estimated path, 2σ")
                .legend(line_sample(green.to_rgba(), 1));
        }
    }
    let every = (estimates.len() / 40).max(1);
    for e in estimates.iter().step_by(every) {
        let c = &e["covariance"];
        let cov = [[f(&c[0][0]), f(&c[0][1])], [f(&c[1][0]), f(&c[1][1])]];
        chart
            .draw_series(std::iter::once(PathElement::new(
                ellipse(point(&e["mean"]), cov),
                green,
            )))
            .map_err(err)?;
    }
    if let Some(root) = tree.first() {
        let p = point(&root["mean"]);
        let drawn = chart
            .draw_series(std::iter::once(Circle::new(p, 6, BLACK.filled())))
            .map_err(err)?;
        if labelled {
            drawn
                .label("start")
                .legend(|(x, y)| Circle::new((x + 9, y), 5, BLACK.filled()));
        }
    }
    if labelled {
        // The legend goes in the corner farthest from the start and the goal, what a reader
        // looks for first.
        let start = tree.first().map(|r| point(&r["mean"]));
        let goal_centre = (0.5 * (gx0 + gx1), 0.5 * (gy0 + gy1));
        let clearance = |c: (f64, f64)| {
            start
                .into_iter()
                .chain([goal_centre])
                .map(|p| math::hypot(p.0 - c.0, p.1 - c.1))
                .fold(f64::INFINITY, f64::min)
        };
        let corners = [
            ((x1, y1), SeriesLabelPosition::UpperRight),
            ((x0, y1), SeriesLabelPosition::UpperLeft),
            ((x1, y0), SeriesLabelPosition::LowerRight),
            ((x0, y0), SeriesLabelPosition::LowerLeft),
        ];
        let position = corners
            .into_iter()
            .max_by(|a, b| clearance(a.0).total_cmp(&clearance(b.0)))
            .map_or(SeriesLabelPosition::UpperRight, |(_, p)| p);
        chart
            .configure_series_labels()
            .position(position)
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()
            .map_err(err)?;
    }
    area.present().map_err(err)?;
    Ok(())
}

/// A recording as a plan-shaped document (world, goal, inflated obstacles, tree, trajectory)
/// plus the run's `truth` positions and `estimates`. Every message is decoded through its
/// topic's type: a damaged one is an error naming the topic, the log time and the field.
fn from_recording(input: &Path) -> anyhow::Result<Value> {
    let bytes = std::fs::read(input).with_context(|| format!("cannot read {}", input.display()))?;
    let rec = nrb_nodes::playback::read(&bytes)?;
    let scenario = rec
        .on(SCENARIO_TOPIC)
        .next()
        .with_context(|| format!("{}: no {SCENARIO_TOPIC} message", input.display()))?;
    let record: ScenarioRecord = serde_path_to_error::deserialize(&scenario.json)
        .with_context(|| format!("{}: a damaged {SCENARIO_TOPIC} message", input.display()))?;
    let damaged = || format!("{}: a damaged message", input.display());
    let mut doc = scenario_doc(&record.scenario);
    let tree: Vec<Value> = rec
        .decoded(topic::TREE)
        .with_context(damaged)?
        .last()
        .map(|t| {
            t.nodes[..t.len as usize]
                .iter()
                .map(|n| json!({"parent": (n.parent >= 0).then_some(n.parent), "mean": n.x}))
                .collect()
        })
        .unwrap_or_default();
    let trajectory: Vec<Value> = rec
        .decoded(topic::TRAJECTORY)
        .with_context(damaged)?
        .last()
        .map(|t| {
            t.points[..t.len as usize]
                .iter()
                .map(|p| {
                    let c = p.p_xy;
                    json!({"mean": p.x, "covariance": [[c[0], c[1]], [c[2], c[3]]]})
                })
                .collect()
        })
        .unwrap_or_default();
    let truth: Vec<Value> = rec
        .decoded(topic::TRUTH)
        .with_context(damaged)?
        .iter()
        .filter(|m| m.len >= 2)
        .map(|m| json!([m.z[0], m.z[1]]))
        .collect();
    let estimates: Vec<Value> = rec
        .decoded(topic::ESTIMATE)
        .with_context(damaged)?
        .iter()
        .filter(|m| m.len >= 2)
        .map(|m| nrb_bus::json::encode(&**m))
        .collect();
    doc["tree"] = tree.into();
    doc["trajectory"] = trajectory.into();
    doc["truth"] = truth.into();
    doc["estimates"] = estimates.into();
    Ok(doc)
}

/// World, goal and inflated obstacles of a serialized scenario, as a plan-shaped document.
pub fn scenario_doc(s: &Value) -> Value {
    let obstacles: Vec<Value> = s["obstacles"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|o| serde_json::json!({"vertices": o["inflated"]["vertices"]}))
        .collect();
    serde_json::json!({"world": s["world"], "goal": s["goal"], "obstacles": obstacles})
}

/// Draws Monte Carlo trials over the reference.
pub fn plot_runs(
    scenario: &nrb_core::Scenario,
    reference: &[Vec<f64>],
    runs: &[(Vec<[f64; 2]>, bool)],
    output: &Path,
) -> anyhow::Result<()> {
    let mut doc = scenario_doc(&serde_json::to_value(scenario)?);
    doc["trajectory"] = reference
        .iter()
        .map(|x| serde_json::json!({"mean": [x[0], x[1]], "covariance": null}))
        .collect();
    doc["runs"] = runs
        .iter()
        .map(|(p, c)| serde_json::json!({"path": p, "violated": c}))
        .collect();
    render(&doc, &[], &[], output, Frame::Labelled)
}

/// A plan JSON or a recording, as a plan-shaped document.
fn load(input: &Path) -> anyhow::Result<Value> {
    let plan: Value = if input.extension().and_then(|e| e.to_str()) == Some("mcap") {
        from_recording(input)?
    } else {
        let text = std::fs::read_to_string(input)
            .with_context(|| format!("cannot read {}", input.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", input.display()))?
    };
    if plan.get("tree").is_none() || plan.get("world").is_none() {
        bail!(
            "{} is not a plan from `nrb plan` (no `tree` or `world`)",
            input.display()
        );
    }
    Ok(plan)
}

/// Draws `inputs[0]` whole and the reference paths of the rest over it; they must share its
/// world and obstacles (a path drawn in another world would mislead).
pub fn plot(inputs: &[std::path::PathBuf], output: &Path, frame: Frame) -> anyhow::Result<()> {
    let Some((first, rest)) = inputs.split_first() else {
        bail!("no plan to draw");
    };
    let plan = load(first)?;
    let mut others = Vec::with_capacity(rest.len());
    for input in rest {
        let other = load(input)?;
        for key in ["world", "obstacles"] {
            if other[key] != plan[key] {
                bail!(
                    "{} has another `{key}` than {}: plans are compared only in one world",
                    input.display(),
                    first.display()
                );
            }
        }
        others.push(other);
    }
    let names: Vec<String> = inputs
        .iter()
        .map(|p| {
            p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            )
        })
        .collect();
    render(&plan, &others, &names, output, frame)
        .with_context(|| format!("drawing {}", first.display()))
}

fn render(
    plan: &Value,
    others: &[Value],
    names: &[String],
    output: &Path,
    frame: Frame,
) -> anyhow::Result<()> {
    if frame == Frame::Labelled {
        register_font()?;
    }
    let world = &plan["world"];
    let (w, h) = (
        f(&world["x"][1]) - f(&world["x"][0]),
        f(&world["y"][1]) - f(&world["y"][0]),
    );
    if !(w > 0.0 && h > 0.0) {
        bail!("`world` must have x and y ranges of positive width");
    }
    // 900 px tall at the world's aspect; a narrow world (the bicycle's street is 10 m × 42.5 m)
    // is drawn at least 400 px wide, taller, so that paths a few decimetres apart stay apart.
    let (mut width, mut height) = (900.0 * w / h, 900.0);
    if width < 400.0 {
        (width, height) = (400.0, (400.0 * h / w).min(2400.0));
    }
    let (width, height) = (width.min(2400.0) as u32, height as u32);
    if image_kind(output, "--out")? == "png" {
        draw(
            BitMapBackend::new(output, (width, height)).into_drawing_area(),
            plan,
            others,
            names,
            frame,
        )
    } else {
        draw(
            SVGBackend::new(output, (width, height)).into_drawing_area(),
            plan,
            others,
            names,
            frame,
        )
    }
}
