#!/usr/bin/env python3
"""Times CasADi + IPOPT on the problems of tests/fixtures/casadi (the NLP is built once per case,
so only solve time counts), for the ratio recorded in BENCHMARKS.md.

    python3 controller/reference/bench_ipopt.py
"""
import json
import os
import statistics
import time

import casadi as ca
import numpy as np

from casadi_nmpc import MODELS, OUT, step


def build(model, weights):
    n, N = model["n"], weights["N"]
    Q, R, QT = (np.diag(weights[k]) for k in ("Q", "R", "QT"))
    X = ca.SX.sym("X", n, N + 1)
    U = ca.SX.sym("U", 2, N)
    P = ca.SX.sym("P", n, N + 2)  # x0, then references 0..N
    J = 0
    g = [X[:, 0] - P[:, 0]]
    for k in range(N):
        e = X[:, k] - P[:, k + 1]
        J += ca.mtimes([e.T, Q, e]) + ca.mtimes([U[:, k].T, R, U[:, k]])
        g.append(X[:, k + 1] - step(model, X[:, k], U[:, k]))
    e = X[:, N] - P[:, N + 1]
    J += ca.mtimes([e.T, QT, e])
    w = ca.vertcat(ca.reshape(X, -1, 1), ca.reshape(U, -1, 1))
    nlp = {"x": w, "f": J, "g": ca.vertcat(*g), "p": ca.reshape(P, -1, 1)}
    solver = ca.nlpsol("s", "ipopt", nlp, {"print_time": False, "ipopt": {"tol": 1e-10, "print_level": 0}})
    inf = float("inf")
    lbx = np.concatenate([np.tile(model["x_min"], N + 1), np.tile(model["u_min"], N)])
    ubx = np.concatenate([np.tile(model["x_max"], N + 1), np.tile(model["u_max"], N)])
    lbx[:n], ubx[:n] = -inf, inf  # x0 is fixed by its equality
    return solver, lbx, ubx, n, N


def main():
    for case, model_name, role in [("steer_unicycle", "unicycle", "steer"), ("steer_bicycle", "bicycle", "steer"),
                                   ("track_unicycle", "unicycle", "track")]:
        with open(os.path.join(OUT, f"{case}.json")) as fh:
            doc = json.load(fh)
        solver, lbx, ubx, n, N = build(MODELS[model_name], MODELS[model_name][role])
        times = []
        for p in doc["problems"]:
            params = np.concatenate([p["x0"]] + p["references"])
            x_init = np.concatenate([np.array(p["guess_states"]).T.reshape(-1, order="F"),
                                     np.array(p["guess_inputs"]).T.reshape(-1, order="F")])
            P = np.array(params).reshape(N + 2, n).T.reshape(-1, order="F")
            for _ in range(3):
                t = time.perf_counter()
                solver(x0=x_init, p=P, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
                times.append(time.perf_counter() - t)
        print(f"ipopt {case}: median {1e3 * statistics.median(times):.2f} ms over {len(times)} solves")


if __name__ == "__main__":
    main()
