//! Stage two of the configuration: TOML text → `RawScenario` → checked `Scenario`, with an error that
//! names the key path for every class of problem.

use nalgebra::{DMatrix, DVector};

use super::raw::*;
use super::*;
use crate::linalg::{Definiteness, asymmetry, definiteness};
use crate::noise::Distribution;

type Result<T> = std::result::Result<T, ScenarioError>;

/// Builds errors for one origin.
struct Ctx<'a> {
    origin: &'a str,
}

impl Ctx<'_> {
    fn err(
        &self,
        path: impl Into<String>,
        kind: ErrorKind,
        message: impl Into<String>,
    ) -> ScenarioError {
        ScenarioError {
            origin: self.origin.to_string(),
            path: path.into(),
            kind,
            message: message.into(),
        }
    }
}

pub(super) fn parse(text: &str, origin: &str) -> Result<Scenario> {
    let cx = Ctx { origin };
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        cx.err(
            "<root>",
            ErrorKind::Syntax,
            format!("not valid TOML: {}", e.to_string().trim()),
        )
    })?;
    let value = toml::Value::Table(table);
    reject_non_finite(&cx, &value, String::new())?;
    let raw: RawScenario = serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        classify_serde_error(&cx, path, first_line(&e.into_inner().to_string()))
    })?;
    build(&cx, raw)
}

/// TOML accepts `nan` and `inf`; no setting of ours does.
fn reject_non_finite(cx: &Ctx, v: &toml::Value, path: String) -> Result<()> {
    match v {
        toml::Value::Float(f) if !f.is_finite() => Err(cx.err(
            path,
            ErrorKind::NonFinite,
            format!("expected a finite number, found {f}"),
        )),
        toml::Value::Array(items) => items
            .iter()
            .enumerate()
            .try_for_each(|(i, it)| reject_non_finite(cx, it, format!("{path}[{i}]"))),
        toml::Value::Table(t) => t.iter().try_for_each(|(k, it)| {
            let p = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            reject_non_finite(cx, it, p)
        }),
        _ => Ok(()),
    }
}

fn classify_serde_error(cx: &Ctx, path: String, msg: String) -> ScenarioError {
    let path = if path == "." || path.is_empty() {
        String::new()
    } else {
        path
    };
    let join = |field: &str| {
        if path.is_empty() {
            field.to_string()
        } else {
            format!("{path}.{field}")
        }
    };
    let quoted = |m: &str| m.split('`').nth(1).map(str::to_string);
    if msg.starts_with("missing field") {
        let field = quoted(&msg).unwrap_or_default();
        cx.err(
            join(&field),
            ErrorKind::MissingKey,
            format!("missing key `{field}`"),
        )
    } else if msg.starts_with("unknown field") {
        // serde_path_to_error already points at the offending key.
        let field = quoted(&msg).unwrap_or_default();
        let p = if path == field || path.ends_with(&format!(".{field}")) {
            path.clone()
        } else {
            join(&field)
        };
        let expected = msg
            .split_once(", expected")
            .map(|(_, e)| e.trim())
            .unwrap_or("");
        cx.err(
            p,
            ErrorKind::UnknownKey,
            format!("unknown key `{field}`; expected {expected}"),
        )
    } else if msg.starts_with("invalid length") {
        cx.err(or_root(path), ErrorKind::WrongLength, msg)
    } else if msg.starts_with("invalid type") {
        cx.err(or_root(path), ErrorKind::WrongType, msg)
    } else {
        cx.err(or_root(path), ErrorKind::InvalidValue, msg)
    }
}

/// toml appends a multi-line "in `table`" context that repeats the path we already give.
fn first_line(msg: &str) -> String {
    msg.lines().next().unwrap_or("").trim().to_string()
}

fn or_root(path: String) -> String {
    if path.is_empty() {
        "<root>".into()
    } else {
        path
    }
}

/// A matrix in one of three shapes: a number `s` (s·I, or the zero matrix when not square), an
/// array (a diagonal), or an array of rows.
fn matrix(cx: &Ctx, path: &str, v: &toml::Value, rows: usize, cols: usize) -> Result<DMatrix<f64>> {
    let num = |x: &toml::Value, p: &str| -> Result<f64> {
        match x {
            toml::Value::Float(f) => Ok(*f),
            toml::Value::Integer(i) => Ok(*i as f64),
            other => Err(cx.err(
                p,
                ErrorKind::WrongType,
                format!("expected a number, found {}", other.type_str()),
            )),
        }
    };
    match v {
        toml::Value::Float(_) | toml::Value::Integer(_) => {
            let s = num(v, path)?;
            if rows == cols {
                Ok(DMatrix::identity(rows, cols) * s)
            } else if s == 0.0 {
                Ok(DMatrix::zeros(rows, cols))
            } else {
                Err(cx.err(path, ErrorKind::WrongLength, format!(
                    "a number stands for s·I, which needs a square matrix; this one is {rows}×{cols}: give 0 or an array of {rows} rows of {cols}"
                )))
            }
        }
        toml::Value::Array(items) if items.iter().all(|x| !x.is_array()) => {
            if rows != cols {
                return Err(cx.err(path, ErrorKind::WrongLength, format!(
                    "a flat array is a diagonal, which needs a square matrix; this one is {rows}×{cols}"
                )));
            }
            if items.len() != rows {
                return Err(cx.err(
                    path,
                    ErrorKind::WrongLength,
                    format!(
                        "expected a diagonal of {rows} entries, found {}",
                        items.len()
                    ),
                ));
            }
            let d: Vec<f64> = items
                .iter()
                .enumerate()
                .map(|(i, x)| num(x, &format!("{path}[{i}]")))
                .collect::<Result<_>>()?;
            Ok(DMatrix::from_diagonal(&DVector::from_vec(d)))
        }
        toml::Value::Array(items) => {
            if items.len() != rows {
                return Err(cx.err(
                    path,
                    ErrorKind::WrongLength,
                    format!("expected {rows} rows of {cols}, found {} rows", items.len()),
                ));
            }
            let mut m = DMatrix::zeros(rows, cols);
            for (i, row) in items.iter().enumerate() {
                let rp = format!("{path}[{i}]");
                let row = row.as_array().ok_or_else(|| {
                    cx.err(
                        &rp,
                        ErrorKind::WrongType,
                        "expected a row (array of numbers)",
                    )
                })?;
                if row.len() != cols {
                    return Err(cx.err(
                        &rp,
                        ErrorKind::WrongLength,
                        format!("expected {cols} entries in row {i}, found {}", row.len()),
                    ));
                }
                for (j, x) in row.iter().enumerate() {
                    m[(i, j)] = num(x, &format!("{rp}[{j}]"))?;
                }
            }
            Ok(m)
        }
        other => Err(cx.err(
            path,
            ErrorKind::WrongType,
            format!(
                "expected a number (s·I), an array (diagonal) or an array of rows, found {}",
                other.type_str()
            ),
        )),
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Need {
    PositiveDefinite,
    SemiDefinite,
}

/// A symmetric covariance-like matrix of the given size and definiteness.
fn covariance(cx: &Ctx, path: &str, v: &toml::Value, n: usize, need: Need) -> Result<DMatrix<f64>> {
    let m = matrix(cx, path, v, n, n)?;
    check_covariance(cx, path, &m, need)?;
    // Within tolerance is not exactly symmetric; downstream factorizations want exact symmetry.
    Ok((&m + m.transpose()) * 0.5)
}

fn check_covariance(cx: &Ctx, path: &str, m: &DMatrix<f64>, need: Need) -> Result<()> {
    let (worst, ok) = asymmetry(m);
    if !ok {
        return Err(cx.err(
            path,
            ErrorKind::NotSymmetric,
            format!("expected a symmetric matrix; largest |A_ij − A_ji| is {worst:e}"),
        ));
    }
    match (definiteness(m), need) {
        (Definiteness::Positive, _) | (Definiteness::SemiPositive, Need::SemiDefinite) => Ok(()),
        (Definiteness::SemiPositive, Need::PositiveDefinite) => Err(cx.err(
            path,
            ErrorKind::NotPositiveDefinite,
            "expected a positive definite matrix; it is singular (an eigenvalue is 0)",
        )),
        (Definiteness::Indefinite(l), Need::PositiveDefinite) => Err(cx.err(
            path,
            ErrorKind::NotPositiveDefinite,
            format!("expected a positive definite matrix; its smallest eigenvalue is {l:.3e}"),
        )),
        (Definiteness::Indefinite(l), Need::SemiDefinite) => Err(cx.err(
            path,
            ErrorKind::NotPositiveSemiDefinite,
            format!("expected a positive semi-definite matrix; its smallest eigenvalue is {l:.3e}"),
        )),
    }
}

fn positive(cx: &Ctx, path: &str, v: f64) -> Result<f64> {
    if v > 0.0 {
        Ok(v)
    } else {
        Err(cx.err(
            path,
            ErrorKind::InvalidValue,
            format!("expected a positive number, found {v}"),
        ))
    }
}

fn interval(cx: &Ctx, path: &str, v: [f64; 2]) -> Result<[f64; 2]> {
    if v[0] < v[1] {
        Ok(v)
    } else {
        Err(cx.err(
            path,
            ErrorKind::InvalidValue,
            format!(
                "expected [min, max] with min < max, found [{}, {}]",
                v[0], v[1]
            ),
        ))
    }
}

fn rect(cx: &Ctx, path: &str, r: &RawRect) -> Result<Rect> {
    Ok(Rect {
        x: interval(cx, &format!("{path}.x"), r.x)?,
        y: interval(cx, &format!("{path}.y"), r.y)?,
    })
}

fn risk_level(cx: &Ctx, path: &str, v: f64, name: &str) -> Result<f64> {
    if v > 0.0 && v <= 0.5 {
        Ok(v)
    } else {
        Err(cx.err(
            path,
            ErrorKind::RiskOutOfRange,
            format!("{name} must be in (0, 0.5], found {v}"),
        ))
    }
}

fn contained(outer: &Rect, inner: &Rect) -> bool {
    inner.x[0] >= outer.x[0]
        && inner.x[1] <= outer.x[1]
        && inner.y[0] >= outer.y[0]
        && inner.y[1] <= outer.y[1]
}

/// The checks, one scenario section at a time in the order of the file, so that the first
/// problem in the file is the one reported.
fn build(cx: &Ctx, raw: RawScenario) -> Result<Scenario> {
    let dt_s = positive(cx, "dt_s", raw.dt_s)?;
    let world = validate_world(cx, &raw.world)?;
    let (radius, robot) = validate_robot(cx, &raw.robot, raw.model, &world)?;
    let (obstacles, velocities) = validate_obstacles(cx, &raw.obstacles, radius)?;
    let model = JointModel {
        robot,
        dt_s,
        obstacle_velocities_mps: velocities,
    };
    let start = validate_start(cx, &raw.start, &model, &world, radius, &obstacles)?;
    let goal = validate_goal(cx, &raw.goal, &world, radius, &obstacles)?;
    let sensor = validate_sensor(raw.sensor);
    let p = sensor.output_dim(model.state_dim(), robot.state_dim());
    let noise = validate_noise(cx, raw.noise, &model, p)?;
    let ukf = validate_ukf(cx, &raw.ukf, model.state_dim())?;
    let inputs = validate_inputs(cx, raw.inputs, robot)?;
    let steering = validate_nmpc(cx, "steering", &raw.steering, robot)?;
    let tracking = validate_nmpc(cx, "tracking", &raw.tracking, robot)?;
    let steering_guess = raw
        .steering
        .guess
        .unwrap_or(SteeringGuess::default_for(robot));
    let steering_solver = raw
        .steering
        .solver
        .unwrap_or(SteeringSolver::default_for(robot));
    if raw.tracking.solver.is_some() {
        return Err(cx.err(
            "tracking.solver",
            ErrorKind::InvalidValue,
            "the tracking NMPC is solved by the SQP, warm from its last solution; `solver` is a [steering] key",
        ));
    }
    if raw.tracking.guess.is_some() {
        return Err(cx.err(
            "tracking.guess",
            ErrorKind::InvalidValue,
            "the tracking NMPC starts from its reference and its last solution; `guess` is a [steering] key",
        ));
    }
    let planner = validate_planner(cx, &raw.planner, &world, robot)?;
    limits::iterations(planner.iterations, steering.horizon)
        .map_err(|why| cx.err("planner.iterations", ErrorKind::TooLarge, why))?;
    if let Some(why) = planner.covariance.refusal(&noise) {
        return Err(cx.err("planner.covariance", ErrorKind::InvalidValue, why));
    }
    let risk = validate_risk(cx, &raw.risk, &obstacles)?;
    let sim = validate_sim(cx, &raw.sim)?;

    Ok(Scenario {
        name: raw.name,
        description: raw.description,
        model,
        world,
        robot_radius_m: radius,
        obstacles,
        start,
        goal,
        sensor,
        output_dim: p,
        noise,
        ukf,
        inputs,
        steering,
        steering_guess,
        steering_solver,
        tracking,
        planner,
        risk,
        sim,
    })
}

/// `world`: the rectangle the robot moves in.
fn validate_world(cx: &Ctx, world: &RawRect) -> Result<Rect> {
    rect(cx, "world", world)
}

/// `robot` and `model`: the robot radius (which must fit in the world) and the kinematic model
/// with its wheelbase.
fn validate_robot(
    cx: &Ctx,
    raw: &RawRobot,
    kind: RawModelKind,
    world: &Rect,
) -> Result<(f64, RobotModel)> {
    let radius = raw.radius_m;
    if radius < 0.0 {
        return Err(cx.err(
            "robot.radius_m",
            ErrorKind::InvalidValue,
            format!("expected a radius ≥ 0, found {radius}"),
        ));
    }
    if world.x[1] - world.x[0] <= 2.0 * radius || world.y[1] - world.y[0] <= 2.0 * radius {
        return Err(cx.err(
            "robot.radius_m",
            ErrorKind::InvalidValue,
            "the robot does not fit in the world",
        ));
    }
    let robot = match (kind, raw.wheelbase_m) {
        (RawModelKind::Unicycle, None) => RobotModel::Unicycle,
        (RawModelKind::Unicycle, Some(_)) => {
            return Err(cx.err(
                "robot.wheelbase_m",
                ErrorKind::InvalidValue,
                "a wheelbase only applies to model = \"bicycle\"",
            ));
        }
        (RawModelKind::Bicycle, Some(l)) => RobotModel::Bicycle {
            wheelbase_m: positive(cx, "robot.wheelbase_m", l)?,
        },
        (RawModelKind::Bicycle, None) => {
            return Err(cx.err(
                "robot.wheelbase_m",
                ErrorKind::MissingKey,
                "missing key `wheelbase_m` (required by model = \"bicycle\")",
            ));
        }
    };
    Ok((radius, robot))
}

/// `obstacles`: each one's polygon (inflated by the robot radius), covariance and velocity, and
/// the velocities of the tracked ones in joint-state order.
fn validate_obstacles(
    cx: &Ctx,
    raw: &[RawObstacle],
    radius: f64,
) -> Result<(Vec<Obstacle>, Vec<[f64; 2]>)> {
    let mut obstacles = Vec::with_capacity(raw.len());
    let mut velocities = Vec::new();
    for (i, o) in raw.iter().enumerate() {
        let p = format!("obstacles[{i}]");
        let polygon = match (&o.rect, &o.vertices) {
            (Some(r), None) => {
                positive(cx, &format!("{p}.rect[2]"), r[2])?;
                positive(cx, &format!("{p}.rect[3]"), r[3])?;
                ConvexPolygon::rect(r[0], r[1], r[2], r[3]).map_err(|e| {
                    cx.err(format!("{p}.rect"), ErrorKind::BadPolygon, e.to_string())
                })?
            }
            (None, Some(v)) => ConvexPolygon::new(v.clone()).map_err(|e| {
                cx.err(
                    format!("{p}.vertices"),
                    ErrorKind::BadPolygon,
                    e.to_string(),
                )
            })?,
            _ => {
                return Err(cx.err(&p, ErrorKind::InvalidValue,
                    "give exactly one of `rect = [x_min, y_min, width, height]` or `vertices = [[x, y], …]`"));
            }
        };
        let cov = match (&o.covariance, o.tracked) {
            (Some(_), true) => {
                return Err(cx.err(format!("{p}.covariance"), ErrorKind::InvalidValue,
                    "a tracked obstacle's covariance comes from start.covariance and the filter; remove this key"));
            }
            (Some(v), false) => {
                let c = covariance(cx, &format!("{p}.covariance"), v, 2, Need::SemiDefinite)?;
                [c[(0, 0)], c[(0, 1)], c[(1, 1)]]
            }
            (None, _) => [0.0; 3],
        };
        let velocity = o.velocity_mps.unwrap_or([0.0, 0.0]);
        let tracked = if o.tracked {
            if velocities.len() == MAX_TRACKED_OBSTACLES {
                return Err(cx.err(
                    format!("{p}.tracked"),
                    ErrorKind::InvalidValue,
                    format!("at most {MAX_TRACKED_OBSTACLES} obstacles can be tracked in the joint state"),
                ));
            }
            velocities.push(velocity);
            Some(velocities.len() - 1)
        } else {
            None
        };
        obstacles.push(Obstacle {
            name: o.name.clone().unwrap_or_else(|| format!("obstacle {i}")),
            inflated: polygon.inflated(radius),
            polygon,
            covariance: cov,
            velocity_mps: velocity,
            tracked,
        });
    }
    Ok((obstacles, velocities))
}

/// `start`: the robot's initial state (the tracked obstacles' means are their centroids) and the
/// joint covariance; the start position must be free.
fn validate_start(
    cx: &Ctx,
    raw: &RawStart,
    model: &JointModel,
    world: &Rect,
    radius: f64,
    obstacles: &[Obstacle],
) -> Result<StateDistribution> {
    let robot = model.robot;
    let n = robot.state_dim();
    let nz = model.state_dim();
    if raw.state.len() != n {
        return Err(cx.err(
            "start.state",
            ErrorKind::WrongLength,
            format!(
                "expected {n} values ({}) for model \"{}\", found {}",
                robot.state_names().join(", "),
                robot.name(),
                raw.state.len()
            ),
        ));
    }
    let mut mean = DVector::zeros(nz);
    mean.rows_mut(0, n).copy_from_slice(&raw.state);
    for o in obstacles {
        if let Some(k) = o.tracked {
            let c = o.polygon.centroid();
            mean[n + 2 * k] = c[0];
            mean[n + 2 * k + 1] = c[1];
        }
    }
    let start_cov = covariance(
        cx,
        "start.covariance",
        &raw.covariance,
        nz,
        Need::PositiveDefinite,
    )
    .map_err(|e| with_size_hint(e, nz, model))?;
    let start_p = [mean[0], mean[1]];
    let free = world.shrunk(radius);
    if !free.contains(start_p) {
        return Err(cx.err("start.state", ErrorKind::OutsideWorld, format!(
            "the start position ({}, {}) is not inside the world x ∈ [{}, {}], y ∈ [{}, {}] shrunk by the robot radius {radius}",
            start_p[0], start_p[1], world.x[0], world.x[1], world.y[0], world.y[1]
        )));
    }
    for (i, o) in obstacles.iter().enumerate() {
        let d = o.polygon.distance(start_p);
        if d < radius || o.polygon.contains(start_p) {
            return Err(cx.err("start.state", ErrorKind::StartInObstacle, format!(
                "the start position ({}, {}) is inside obstacle {i} (\"{}\"): it is {d} m from it, less than the robot radius {radius}",
                start_p[0], start_p[1], o.name
            )));
        }
    }
    Ok(StateDistribution {
        mean,
        covariance: start_cov,
    })
}

/// `goal`: a region inside the world shrunk by the robot radius, its centre free.
fn validate_goal(
    cx: &Ctx,
    raw: &RawRect,
    world: &Rect,
    radius: f64,
    obstacles: &[Obstacle],
) -> Result<Rect> {
    let free = world.shrunk(radius);
    let goal = rect(cx, "goal", raw)?;
    if !contained(&free, &goal) {
        return Err(cx.err(
            "goal",
            ErrorKind::OutsideWorld,
            "the goal region is not inside the world shrunk by the robot radius",
        ));
    }
    if obstacles.iter().any(|o| o.inflated.contains(goal.center())) {
        return Err(cx.err(
            "goal",
            ErrorKind::GoalInObstacle,
            "the centre of the goal region is inside an (inflated) obstacle",
        ));
    }
    Ok(goal)
}

/// `sensor`: the measurement model (nothing in it can be out of range).
fn validate_sensor(raw: RawSensor) -> SensorModel {
    match raw {
        RawSensor::FullState {} => SensorModel::FullState,
        RawSensor::RangeBearing {
            landmark,
            distortion_rad,
        } => SensorModel::range_bearing(landmark, distortion_rad),
    }
}

/// `noise`: the process, measurement and cross covariances (`p` measurement outputs), which
/// must make a joint covariance of (w, v), and the process gain.
fn validate_noise(cx: &Ctx, raw: RawNoise, model: &JointModel, p: usize) -> Result<NoiseSpec> {
    let nz = model.state_dim();
    let dt_s = model.dt_s;
    let process = covariance(cx, "noise.process", &raw.process, nz, Need::SemiDefinite)
        .map_err(|e| with_size_hint(e, nz, model))?;
    let measurement = covariance(
        cx,
        "noise.measurement",
        &raw.measurement,
        p,
        Need::PositiveDefinite,
    )?;
    let cross = matrix(cx, "noise.cross", &raw.cross, nz, p)?;
    let sv_inv = measurement
        .clone()
        .cholesky()
        .ok_or_else(|| {
            cx.err(
                "noise.measurement",
                ErrorKind::NotPositiveDefinite,
                "expected a positive definite matrix; its Cholesky factorization fails (condition number too large)",
            )
        })?
        .inverse();
    let decorrelated = &process - &cross * &sv_inv * cross.transpose();
    let decorrelated = (&decorrelated + decorrelated.transpose()) * 0.5;
    if let Definiteness::Indefinite(l) = definiteness(&decorrelated) {
        return Err(cx.err("noise.cross", ErrorKind::DecorrelatedNotPositive, format!(
            "Σw − M Σv⁻¹ Mᵀ must be positive semi-definite (the joint covariance of (w, v) must be a covariance); its smallest eigenvalue is {l:.3e}"
        )));
    }
    let (process_gain, g) = match raw.process_gain {
        RawProcessGain::Dt => (ProcessGain::Dt, dt_s),
        RawProcessGain::Unit => (ProcessGain::Unit, 1.0),
    };
    let distribution = Family::new(raw.distribution, raw.nu, raw.outer_mass).map_err(|why| {
        let key = if raw.nu.is_some() || raw.distribution == Distribution::StudentT {
            "noise.nu"
        } else {
            "noise.outer_mass"
        };
        cx.err(key, ErrorKind::InvalidValue, why)
    })?;
    Ok(NoiseSpec {
        distribution,
        process_gain,
        effective_process: &process * (g * g),
        effective_cross: &cross * g,
        process,
        measurement,
        cross,
    })
}

/// `ukf`: the sigma-point parameters for a joint state of `nz` components.
fn validate_ukf(cx: &Ctx, raw: &RawUkf, nz: usize) -> Result<UkfParams> {
    let ukf = UkfParams {
        alpha: raw.alpha,
        beta: raw.beta,
        kappa: raw.kappa,
    };
    positive(cx, "ukf.alpha", ukf.alpha)?;
    if nz as f64 + ukf.kappa <= 0.0 {
        return Err(cx.err(
            "ukf.kappa",
            ErrorKind::InvalidValue,
            format!(
                "n + κ must be positive for the sigma points to exist (n = {nz}), found κ = {}",
                ukf.kappa
            ),
        ));
    }
    Ok(ukf)
}

/// `inputs`: the input box, one interval per input of the robot model.
fn validate_inputs(cx: &Ctx, raw: RawInputs, robot: RobotModel) -> Result<InputBounds> {
    let m = robot.input_dim();
    for (key, v) in [("inputs.min", &raw.min), ("inputs.max", &raw.max)] {
        if v.len() != m {
            return Err(cx.err(
                key,
                ErrorKind::WrongLength,
                format!(
                    "expected {m} values ({}), found {}",
                    robot.input_names().join(", "),
                    v.len()
                ),
            ));
        }
    }
    for j in 0..m {
        if raw.min[j] >= raw.max[j] {
            return Err(cx.err(
                format!("inputs.min[{j}]"),
                ErrorKind::InvalidValue,
                format!(
                    "the lower bound of {} must be below the upper bound",
                    robot.input_names()[j]
                ),
            ));
        }
    }
    if let RobotModel::Bicycle { .. } = robot {
        let limit = std::f64::consts::FRAC_PI_2;
        for (key, v) in [("inputs.min[1]", raw.min[1]), ("inputs.max[1]", raw.max[1])] {
            if v.abs() >= limit {
                return Err(cx.err(key, ErrorKind::InvalidValue, format!(
                    "the steering angle bound must lie in (−π/2, π/2), where tan δ is finite; found {v}"
                )));
            }
        }
    }
    Ok(InputBounds {
        min: raw.min,
        max: raw.max,
    })
}

/// `steering` and `tracking` (the section named `key`): an NMPC's horizon and weights.
fn validate_nmpc(cx: &Ctx, key: &str, r: &RawNmpc, robot: RobotModel) -> Result<NmpcWeights> {
    let n = robot.state_dim();
    let m = robot.input_dim();
    if r.horizon == 0 {
        return Err(cx.err(
            format!("{key}.horizon"),
            ErrorKind::InvalidValue,
            "expected a horizon ≥ 1",
        ));
    }
    if r.horizon > limits::HORIZON {
        return Err(cx.err(
            format!("{key}.horizon"),
            ErrorKind::TooLarge,
            format!("{} stages; at most {}", r.horizon, limits::HORIZON),
        ));
    }
    let max_iterations = r
        .max_iterations
        .unwrap_or(NmpcWeights::DEFAULT_MAX_ITERATIONS);
    if max_iterations == 0 {
        return Err(cx.err(
            format!("{key}.max_iterations"),
            ErrorKind::InvalidValue,
            "expected an iteration cap ≥ 1",
        ));
    }
    if max_iterations > limits::SQP_ITERATIONS {
        return Err(cx.err(
            format!("{key}.max_iterations"),
            ErrorKind::TooLarge,
            format!(
                "{max_iterations} iterations; at most {}",
                limits::SQP_ITERATIONS
            ),
        ));
    }
    Ok(NmpcWeights {
        horizon: r.horizon,
        max_iterations,
        q: covariance(cx, &format!("{key}.q"), &r.q, n, Need::SemiDefinite)?,
        r: covariance(cx, &format!("{key}.r"), &r.r, m, Need::PositiveDefinite)?,
        q_terminal: covariance(
            cx,
            &format!("{key}.q_terminal"),
            &r.q_terminal,
            n,
            Need::SemiDefinite,
        )?,
    })
}

/// `planner`: the NRB-RRT* settings; the sample region must lie in the world.
fn validate_planner(
    cx: &Ctx,
    rp: &RawPlanner,
    world: &Rect,
    robot: RobotModel,
) -> Result<PlannerSettings> {
    if rp.iterations == 0 {
        return Err(cx.err(
            "planner.iterations",
            ErrorKind::InvalidValue,
            "expected at least 1 iteration",
        ));
    }
    positive(cx, "planner.gamma", rp.gamma)?;
    positive(cx, "planner.mu_max", rp.mu_max)?;
    positive(cx, "planner.saturation_m", rp.saturation_m)?;
    if !(0.0..=1.0).contains(&rp.goal_bias) {
        return Err(cx.err(
            "planner.goal_bias",
            ErrorKind::InvalidValue,
            format!("expected a probability in [0, 1], found {}", rp.goal_bias),
        ));
    }
    let distance = match rp.distance {
        RawDistance::Euclidean {} => DistanceMetric::Euclidean,
        RawDistance::Nonholonomic { k_phi, k_delta } => DistanceMetric::Nonholonomic {
            k_phi: positive(cx, "planner.distance.k_phi", k_phi)?,
            k_delta: positive(cx, "planner.distance.k_delta", k_delta)?,
        },
    };
    let sample_region = Rect {
        x: interval(cx, "planner.sample.x", rp.sample.x)?,
        y: interval(cx, "planner.sample.y", rp.sample.y)?,
    };
    if !contained(world, &sample_region) {
        return Err(cx.err(
            "planner.sample",
            ErrorKind::OutsideWorld,
            "the sample region is not inside the world",
        ));
    }
    if rp.sample.heading_rad[0] > rp.sample.heading_rad[1] {
        return Err(cx.err(
            "planner.sample.heading_rad",
            ErrorKind::InvalidValue,
            "expected [min, max] with min ≤ max",
        ));
    }
    if let Some(0) = rp.goal_nodes {
        return Err(cx.err(
            "planner.goal_nodes",
            ErrorKind::InvalidValue,
            "expected at least 1 goal node",
        ));
    }
    if let Some(t) = rp.time_budget_s {
        positive(cx, "planner.time_budget_s", t)?;
    }
    let resteer = rp.resteer.unwrap_or(Resteer::default_for(robot));
    if let Some(why) = rp.rollout_reach_m.and_then(|r| resteer.reach_refusal(r)) {
        return Err(cx.err("planner.rollout_reach_m", ErrorKind::InvalidValue, why));
    }
    Ok(PlannerSettings {
        iterations: rp.iterations,
        gamma: rp.gamma,
        mu_max: rp.mu_max,
        distance,
        check: rp.check,
        seed: rp.seed,
        goal_bias: rp.goal_bias,
        saturation_m: rp.saturation_m,
        sample: SampleRegion {
            region: sample_region,
            heading_rad: rp.sample.heading_rad,
        },
        goal_nodes: rp.goal_nodes,
        time_budget_s: rp.time_budget_s,
        covariance: rp.covariance.unwrap_or(CovarianceModel::Estimate),
        estimator: rp.estimator.unwrap_or(PropagationEstimator::Ukf),
        neighbors: rp.neighbors.unwrap_or(Neighbors::Radius),
        resteer,
        rollout_reach_m: rp.rollout_reach_m,
        sampling: rp.sampling.unwrap_or(Sampling::Uniform),
        edge_solver: rp.edge_solver.unwrap_or(SteeringSolver::Sqp),
    })
}

/// `risk`: how the plan risk is allocated (`allocation`, default `uniform`): with `uniform`, a
/// risk per step `alpha`, or a plan risk `beta` spread over `steps`; with `path` or `iterative`,
/// the plan risk `beta` alone (the steps are the path's). Then over the obstacles' faces.
fn validate_risk(cx: &Ctx, rr: &RawRisk, obstacles: &[Obstacle]) -> Result<RiskAllocation> {
    let allocation = rr.allocation.unwrap_or(Allocation::Uniform);
    let (alpha_step, beta, steps) = match (allocation, rr.alpha, rr.beta, rr.steps) {
        (Allocation::Uniform, Some(a), None, None) => (
            risk_level(cx, "risk.alpha", a, "the step risk α")?,
            None,
            None,
        ),
        (Allocation::Uniform, None, Some(b), Some(t)) => {
            let b = risk_level(cx, "risk.beta", b, "the plan risk β")?;
            if t == 0 {
                return Err(cx.err(
                    "risk.steps",
                    ErrorKind::InvalidValue,
                    "expected at least 1 step",
                ));
            }
            (b / (t as f64 + 1.0), Some(b), Some(t))
        }
        (Allocation::Uniform, ..) => {
            return Err(cx.err("risk", ErrorKind::InvalidValue,
                "give either `alpha` (risk per step) or both `beta` (plan risk) and `steps` (the horizon T it is spread over)"));
        }
        (other, alpha, beta, steps) => {
            let name = other.name();
            if alpha.is_some() {
                return Err(cx.err("risk.alpha", ErrorKind::InvalidValue, format!(
                    "the `{name}` allocation spreads the plan risk `beta` itself; a fixed step risk `alpha` belongs to `allocation = \"uniform\"`")));
            }
            if steps.is_some() {
                return Err(cx.err("risk.steps", ErrorKind::InvalidValue, format!(
                    "the `{name}` allocation spreads `beta` over the path's own steps; a fixed horizon `steps` belongs to `allocation = \"uniform\"`")));
            }
            let Some(b) = beta else {
                return Err(cx.err(
                    "risk.beta",
                    ErrorKind::MissingKey,
                    format!("the `{name}` allocation needs the plan risk `beta`"),
                ));
            };
            let b = risk_level(cx, "risk.beta", b, "the plan risk β")?;
            (b, Some(b), None)
        }
    };
    let faces: Vec<usize> = obstacles.iter().map(|o| o.polygon.face_count()).collect();
    Ok(RiskAllocation::new(
        allocation,
        alpha_step,
        beta,
        steps,
        &faces,
        rr.world_probabilistic,
    ))
}

/// `sim`: the simulation's seed and step cap.
fn validate_sim(cx: &Ctx, raw: &RawSim) -> Result<SimSettings> {
    if raw.max_steps == 0 {
        return Err(cx.err(
            "sim.max_steps",
            ErrorKind::InvalidValue,
            "expected at least 1 step",
        ));
    }
    if raw.max_steps > limits::MAX_STEPS {
        return Err(cx.err(
            "sim.max_steps",
            ErrorKind::TooLarge,
            format!("{} steps; at most {}", raw.max_steps, limits::MAX_STEPS),
        ));
    }
    Ok(SimSettings {
        seed: raw.seed,
        max_steps: raw.max_steps,
    })
}

/// Size errors on joint-state matrices are easier to fix when the message says what the joint
/// state is made of.
fn with_size_hint(mut e: ScenarioError, nz: usize, model: &JointModel) -> ScenarioError {
    if e.kind == ErrorKind::WrongLength {
        e.message = format!(
            "{} (the joint state has {nz} components: the {} robot state {} plus x, y of each of the {} tracked obstacles)",
            e.message,
            model.robot.name(),
            model.robot.state_names().join(", "),
            model.tracked_obstacles()
        );
    }
    e
}
