#!/usr/bin/env python3
"""Reference solutions for the NMPC: CasADi + IPOPT (the paper's own stack) on seeded random
steering problems of both scenario models and on tracking problems, with the same multiple-shooting
formulation, bounds and initial guess as nrb_controller::Nmpc.

Writes tests/fixtures/casadi/<case>.json; controller/tests/casadi.rs solves the same problems and
compares objective, feasibility and KKT residual.

    pip install casadi numpy
    python3 controller/reference/casadi_nmpc.py            # regenerate the fixtures
    python3 controller/reference/casadi_nmpc.py --holdout  # regenerate the held-out set only
    python3 controller/reference/casadi_nmpc.py --holdout2 # the unicycle's second held-out set only
    python3 controller/reference/casadi_nmpc.py --holdout3 # the bicycle's second held-out set only
    python3 controller/reference/bench_ipopt.py             # IPOPT solve times only (BENCHMARKS.md)
"""
import json
import math
import os
import sys
import time

import casadi as ca
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "..", "tests", "fixtures", "casadi")
DT = 0.2
INF = float("inf")

MODELS = {
    "unicycle": dict(
        n=3, wheelbase=None, u_min=[-0.5, -math.pi], u_max=[0.5, math.pi],
        x_min=[-4.745, -4.745, -INF], x_max=[4.745, 4.745, INF],
        steer=dict(N=30, Q=[1.0, 1.0, 0.001], R=[1.0, 1.0], QT=[1.0, 1.0, 0.001]),
        track=dict(N=10, Q=[100.0, 100.0, 10.0], R=[1.0, 1.0], QT=[1000.0, 1000.0, 100.0]),
    ),
    "bicycle": dict(
        n=4, wheelbase=2.9, u_min=[-3.0, -1.2217304763960306], u_max=[3.0, 1.2217304763960306],
        x_min=[-82.0, -84.0, -INF, -INF], x_max=[-74.0, -43.5, INF, INF],
        steer=dict(N=50, Q=[200.0, 200.0, 100.0, 500.0], R=[0.01, 0.01], QT=[200.0, 200.0, 100.0, 500.0]),
        track=dict(N=10, Q=[200.0, 200.0, 100.0, 500.0], R=[0.01, 0.01], QT=[2000.0, 2000.0, 1000.0, 5000.0]),
    ),
}


def step(model, x, u):
    if model["wheelbase"] is None:
        return ca.vertcat(x[0] + DT * u[0] * ca.cos(x[2]), x[1] + DT * u[0] * ca.sin(x[2]), x[2] + DT * u[1])
    L = model["wheelbase"]
    return ca.vertcat(x[0] + DT * x[3] * ca.cos(x[2]), x[1] + DT * x[3] * ca.sin(x[2]),
                      x[2] + DT * x[3] * ca.tan(u[1]) / L, x[3] + DT * u[0])


def solve(model, weights, x0, refs, guess_x, guess_u):
    n, N = model["n"], weights["N"]
    Q, R, QT = (np.diag(weights[k]) for k in ("Q", "R", "QT"))
    opti = ca.Opti()
    X = opti.variable(n, N + 1)
    U = opti.variable(2, N)
    J = 0
    for k in range(N):
        e = X[:, k] - refs[k]
        J += ca.mtimes([e.T, Q, e]) + ca.mtimes([U[:, k].T, R, U[:, k]])
        opti.subject_to(X[:, k + 1] == step(model, X[:, k], U[:, k]))
        for i in range(2):
            opti.subject_to(opti.bounded(model["u_min"][i], U[i, k], model["u_max"][i]))
        for i in range(n):
            if math.isfinite(model["x_min"][i]):
                opti.subject_to(opti.bounded(model["x_min"][i], X[i, k + 1], model["x_max"][i]))
    e = X[:, N] - refs[N]
    J += ca.mtimes([e.T, QT, e])
    opti.subject_to(X[:, 0] == x0)
    opti.minimize(J)
    opti.set_initial(X, np.array(guess_x).T)
    opti.set_initial(U, np.array(guess_u).T)
    opti.solver("ipopt", {"print_time": False}, {"tol": 1e-10, "print_level": 0, "max_iter": 3000})
    t = time.perf_counter()
    try:
        sol = opti.solve()
        ok = True
    except RuntimeError:
        sol = opti.debug
        ok = False
    wall = time.perf_counter() - t
    stats = opti.stats()
    return {
        "ipopt_status": stats["return_status"], "ipopt_converged": ok,
        "objective": float(sol.value(J)), "iterations": int(stats["iter_count"]),
        "solve_seconds": wall,
        "states": np.array(sol.value(X)).T.tolist(), "inputs": np.array(sol.value(U)).reshape(2, N).T.tolist(),
    }


def steering_problem(model, w, x0, target):
    """Steering from x0 to target from the straight-line guess with zero inputs, solved."""
    N = w["N"]
    refs = [target] * (N + 1)
    guess_x = [(x0 + (target - x0) * k / N).tolist() for k in range(N + 1)]
    guess_u = [[float(np.clip(0.0, model["u_min"][i], model["u_max"][i])) for i in range(2)] for _ in range(N)]
    res = solve(model, w, x0, refs, guess_x, guess_u)
    return {"x0": x0.tolist(), "references": [r.tolist() for r in refs],
            "guess_states": guess_x, "guess_inputs": guess_u, **res}


def steering_problems(name, rng, count):
    model = MODELS[name]
    w = model["steer"]
    N = w["N"]
    problems = []
    for _ in range(count):
        if name == "unicycle":
            x0 = np.array([rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-math.pi, math.pi)])
            ang = rng.uniform(-math.pi, math.pi)
            dist = rng.uniform(0.3, 1.5)
            target = np.array([np.clip(x0[0] + dist * math.cos(ang), -4.7, 4.7),
                               np.clip(x0[1] + dist * math.sin(ang), -4.7, 4.7),
                               x0[2] + rng.uniform(-1.5, 1.5)])
        else:
            x0 = np.array([rng.uniform(-81, -75), rng.uniform(-75, -47), 1.5 * math.pi + rng.uniform(-0.4, 0.4),
                           rng.uniform(0.0, 2.0)])
            target = np.array([np.clip(x0[0] + rng.uniform(-3, 3), -81.5, -74.5),
                               np.clip(x0[1] - rng.uniform(2, 8), -83, -44), 1.5 * math.pi + rng.uniform(-0.5, 0.5), 0.0])
        problems.append(steering_problem(model, w, x0, target))
    return problems


def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def user_problems(name, rng, count):
    """Steering problems of the class a planner poses: start and target anywhere in the free
    world, any headings (the target's taken at its turn nearest the start's, as nrb steer does),
    the bicycle at rest at the start in half of them and arriving at rest, from the straight-line
    guess with zero inputs. A moving bicycle whose first step leaves the world whatever its inputs
    (its next position depends on its state alone) is drawn again: that problem has no solution."""
    model = MODELS[name]
    w = model["steer"]
    N = w["N"]
    lo, hi = model["x_min"], model["x_max"]
    problems = []
    while len(problems) < count:
        x0 = [rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), rng.uniform(-math.pi, math.pi)]
        target = [rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), 0.0]
        target[2] = x0[2] + wrap(rng.uniform(-math.pi, math.pi) - x0[2])
        if name == "bicycle":
            x0.append(0.0 if rng.uniform() < 0.5 else rng.uniform(0.0, 3.0))
            target.append(0.0)
            first = np.array(step(model, x0, [0.0, 0.0])).reshape(-1)
            if not all(lo[i] <= first[i] <= hi[i] for i in range(2)):
                continue
        x0, target = np.array(x0), np.array(target)
        problems.append(steering_problem(model, w, x0, target))
    return problems


def tracking_problems(name, rng, count):
    model = MODELS[name]
    w = model["track"]
    N = w["N"]
    problems = []
    for _ in range(count):
        # A reference that a robot can follow: a rollout of smooth random inputs.
        if name == "unicycle":
            x = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)])
            us = [(0.4, 0.5 * math.sin(0.3 * k + rng.uniform(0, 6))) for k in range(N)]
        else:
            x = np.array([-78.0, rng.uniform(-70, -50), 1.5 * math.pi + rng.uniform(-0.2, 0.2), rng.uniform(0.5, 2.0)])
            us = [(0.3 * math.sin(0.2 * k), 0.1 * math.sin(0.3 * k + rng.uniform(0, 6))) for k in range(N)]
        refs = [x.copy()]
        for u in us:
            x = np.array(step(model, refs[-1], u)).reshape(-1)
            refs.append(x)
        x0 = refs[0] + np.concatenate([rng.normal(0, 0.05, 2), rng.normal(0, 0.05, model["n"] - 2)])
        guess_x = [r.tolist() for r in refs]
        guess_u = [[0.0, 0.0] for _ in range(N)]
        res = solve(model, w, x0, refs, guess_x, guess_u)
        problems.append({"x0": x0.tolist(), "references": [r.tolist() for r in refs],
                         "guess_states": guess_x, "guess_inputs": guess_u, **res})
    return problems


def write(case, model_name, role, problems):
    model = MODELS[model_name]
    w = model[role]
    doc = {"case": case, "model": model_name, "dt": DT, "wheelbase": model["wheelbase"], "horizon": w["N"],
           "Q": w["Q"], "R": w["R"], "Q_terminal": w["QT"], "u_min": model["u_min"], "u_max": model["u_max"],
           "x_min": [v if math.isfinite(v) else None for v in model["x_min"]],
           "x_max": [v if math.isfinite(v) else None for v in model["x_max"]], "problems": problems}
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, f"{case}.json"), "w") as fh:
        json.dump(doc, fh)
    ok = sum(p["ipopt_converged"] for p in problems)
    t = sorted(p["solve_seconds"] for p in problems)
    print(f"{case}: {ok}/{len(problems)} IPOPT converged, median {1e3 * t[len(t) // 2]:.2f} ms")


def compact(problems):
    """What the comparison reads of a problem (start, target, IPOPT's status and objective),
    without the trajectories: the held-out set is large, and the script gives them again."""
    keep = ("x0", "ipopt_status", "ipopt_converged", "objective", "iterations", "solve_seconds")
    return [{"references": p["references"][:1], **{k: p[k] for k in keep}} for p in problems]


def holdout():
    """A second, larger draw of the planner's class of problems, held out: a change to the solver
    is judged on it as well as on steer_random_*, so that a gain on one set that does not carry over
    to the other shows. IPOPT's unconverged problems stay in it (the comparison skips them)."""
    rng = np.random.default_rng(2027)
    write("steer_holdout_unicycle", "unicycle", "steer", compact(user_problems("unicycle", rng, 100)))
    write("steer_holdout_bicycle", "bicycle", "steer", compact(user_problems("bicycle", rng, 100)))


def holdout2():
    """A third draw for the unicycle (200 problems, its own seed), made after the pursuit guess
    (controller/src/pursuit.rs) was designed on the two sets above, to judge it on problems it was
    not made with."""
    rng = np.random.default_rng(2028)
    write("steer_holdout2_unicycle", "unicycle", "steer", compact(user_problems("unicycle", rng, 200)))


def holdout3():
    """A second held-out draw for the bicycle (200 problems, its own seed), made after its
    interior point (controller/src/nmpc/barrier.rs) was built on the two bicycle sets above, to
    judge it on problems it was not made with."""
    rng = np.random.default_rng(2029)
    write("steer_holdout2_bicycle", "bicycle", "steer", compact(user_problems("bicycle", rng, 200)))


def main():
    if "--holdout3" in sys.argv:
        holdout3()
        return
    if "--holdout2" in sys.argv:
        holdout2()
        return
    if "--holdout" in sys.argv:
        holdout()
        return
    rng = np.random.default_rng(2024)
    write("steer_unicycle", "unicycle", "steer", steering_problems("unicycle", rng, 20))
    write("steer_bicycle", "bicycle", "steer", steering_problems("bicycle", rng, 20))
    write("track_unicycle", "unicycle", "track", tracking_problems("unicycle", rng, 10))
    write("track_bicycle", "bicycle", "track", tracking_problems("bicycle", rng, 10))
    # Their own generator, so that the sets above stay as they were.
    rng = np.random.default_rng(2026)
    write("steer_random_unicycle", "unicycle", "steer", user_problems("unicycle", rng, 60))
    write("steer_random_bicycle", "bicycle", "steer", user_problems("bicycle", rng, 60))
    holdout()
    holdout2()
    holdout3()


if __name__ == "__main__":
    main()
