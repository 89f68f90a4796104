#!/usr/bin/env python3
"""Reference data for the UKF: filterpy's UnscentedKalmanFilter with MerweScaledSigmaPoints on both
scenario models, with and without cross-correlated noise (the paper's decorrelation done in fx).

The models are written here again, independently of the Rust code. Writes
tests/fixtures/filterpy/<case>.json; perception/tests/filterpy.rs replays the same inputs and
measurements through nrb_perception::Ukf and compares every posterior mean and covariance.

    pip install filterpy numpy scipy
    python3 perception/reference/filterpy_ukf.py
"""
import json
import math
import os

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "..", "tests", "fixtures", "filterpy")
DT = 0.2
STEPS = 300


def wrap(a):
    r = math.fmod(a, 2 * math.pi)
    if r <= -math.pi:
        r += 2 * math.pi
    elif r > math.pi:
        r -= 2 * math.pi
    return r


def unicycle_f(z, u):
    z = np.array(z, dtype=float)
    out = z.copy()
    out[0] = z[0] + DT * u[0] * math.cos(z[2])
    out[1] = z[1] + DT * u[0] * math.sin(z[2])
    out[2] = z[2] + DT * u[1]
    return out


def bicycle_f(z, u, wheelbase=2.9):
    z = np.array(z, dtype=float)
    out = z.copy()
    out[0] = z[0] + DT * z[3] * math.cos(z[2])
    out[1] = z[1] + DT * z[3] * math.sin(z[2])
    out[2] = z[2] + DT * z[3] * math.tan(u[1]) / wheelbase
    out[3] = z[3] + DT * u[0]
    return out


def full_state_h(z):
    return np.array(z, dtype=float)


LANDMARK = (-75.0, -75.0)
DISTORTION = 0.01


def range_bearing_h(z):
    dx = z[0] - LANDMARK[0]
    dy = z[1] - LANDMARK[1]
    return np.array([
        math.hypot(dx, dy),
        wrap(math.atan2(dy, dx) - z[2]),
        math.cos(DISTORTION) * z[4],
        math.sin(DISTORTION) * z[5],
    ])


def run_case(name, model, f, h, angular, x0, p0, q, r, m, inputs, kappa, seed):
    n, p = len(x0), r.shape[0]
    gain = m @ np.linalg.inv(r)
    q_star = q - m @ np.linalg.inv(r) @ m.T

    def residual_z(a, b):
        d = np.array(a, dtype=float) - np.array(b, dtype=float)
        for i in angular:
            d[i] = wrap(d[i])
        return d

    def z_mean(sigmas, wm):
        ref = sigmas[0]
        acc = np.zeros(p)
        for k in range(sigmas.shape[0]):
            acc += wm[k] * residual_z(sigmas[k], ref)
        out = ref + acc
        for i in angular:
            out[i] = wrap(out[i])
        return out

    def fx(z, dt, u, y_prev):
        # f* = f − H S(Z) + H y_{t−1}
        return f(z, u) + gain @ residual_z(y_prev, h(z))

    # Truth: Z_{t+1} = f(Z_t, u_t) + w_t and y_t = S(Z_t) + v_t, with (w_t, v_t) one joint draw.
    rng = np.random.default_rng(seed)
    joint = np.block([[q, m], [m.T, r]])
    evals, evecs = np.linalg.eigh(joint)
    factor = evecs @ np.diag(np.sqrt(np.clip(evals, 0, None)))
    z = np.array(x0) + np.linalg.cholesky(p0) @ rng.standard_normal(n)
    ys = []
    for t in range(STEPS + 1):
        wv = factor @ rng.standard_normal(n + p)
        w, v = wv[:n], wv[n:]
        y = h(z) + v
        for i in angular:
            y[i] = wrap(y[i])
        ys.append(y)
        if t < STEPS:
            z = f(z, inputs[t]) + w
            if model == "bicycle":
                assert math.hypot(z[0] - LANDMARK[0], z[1] - LANDMARK[1]) > 1.0

    points = MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=kappa)
    ukf = UnscentedKalmanFilter(dim_x=n, dim_z=p, dt=DT, hx=h, fx=fx, points=points,
                                residual_z=residual_z, z_mean_fn=z_mean)
    ukf.x = np.array(x0, dtype=float)
    ukf.P = p0.copy()
    ukf.Q = q_star
    ukf.R = r
    means, covs = [], []
    # t = 0: update straight from the initial distribution's sigma points.
    ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)
    ukf.update(ys[0])
    means.append(ukf.x.tolist())
    covs.append(ukf.P.tolist())
    for t in range(1, STEPS + 1):
        ukf.predict(u=inputs[t - 1], y_prev=ys[t - 1])
        ukf.update(ys[t])
        means.append(ukf.x.tolist())
        covs.append(ukf.P.tolist())

    doc = {
        "name": name, "model": model, "dt": DT, "alpha": 1.0, "beta": 2.0, "kappa": kappa,
        "x0": list(map(float, x0)), "p0": p0.tolist(), "q": q.tolist(), "r": r.tolist(),
        "m": m.tolist(), "inputs": [list(map(float, u)) for u in inputs],
        "measurements": [y.tolist() for y in ys], "means": means, "covariances": covs,
    }
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, f"{name}.json"), "w") as fh:
        json.dump(doc, fh)
    print(f"{name}: {STEPS} steps, final trace {np.trace(ukf.P):.3e}")


def main():
    uni_inputs = [(0.4, 0.6 * math.sin(0.05 * t)) for t in range(STEPS)]
    x0 = [4.0, 4.0, 0.0, 1.75, 2.6]
    for name, mscale in [("unicycle", 0.0), ("unicycle_correlated", 0.5e-3)]:
        run_case(name, "unicycle", unicycle_f, full_state_h, [], x0, 0.1 * np.eye(5),
                 1e-3 * np.eye(5), 1e-3 * np.eye(5), mscale * np.eye(5), uni_inputs,
                 kappa=3.0 - 5, seed=7)
    bi_inputs = [(1.0 if t < 10 else (-0.5 if 150 <= t < 160 else 0.0), 0.15 * math.sin(0.03 * t))
                 for t in range(STEPS)]
    bx0 = [-75.0, -45.0, 3 * math.pi / 2, 0.0, -75.0, -65.0]
    q = np.diag([1e-3, 1e-3, 1e-3, 1e-3, 0.0, 0.0])
    for name, mscale in [("bicycle", 0.0), ("bicycle_correlated", 0.3e-3)]:
        m = np.zeros((6, 4))
        for i in range(4):
            m[i, i] = mscale
        run_case(name, "bicycle", bicycle_f, range_bearing_h, [1], bx0, 1e-3 * np.eye(6), q,
                 1e-3 * np.eye(4), m, bi_inputs, kappa=3.0 - 6, seed=11)


if __name__ == "__main__":
    main()
