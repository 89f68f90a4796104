#!/usr/bin/env python3
"""Times one filterpy UKF predict+update on the unicycle (n = 5) and bicycle (n = 6) models, set up
as in perception/benches/filters.rs, for the ratio recorded in BENCHMARKS.md.

    python3 perception/reference/bench_filterpy.py
"""
import math
import timeit

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from filterpy_ukf import bicycle_f, full_state_h, range_bearing_h, unicycle_f, wrap


def make(n, p, f, h, angular, x0, p0, q, r):
    def residual_z(a, b):
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        for i in angular:
            d[i] = wrap(d[i])
        return d

    points = MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=3.0 - n)
    ukf = UnscentedKalmanFilter(dim_x=n, dim_z=p, dt=0.2, hx=h, fx=lambda z, dt, u: f(z, u),
                                points=points, residual_z=residual_z)
    ukf.Q, ukf.R = q, r
    y = h(np.array(x0))

    def step():
        ukf.x = np.array(x0, dtype=float)
        ukf.P = p0.copy()
        ukf.predict(u=(0.4, 0.2))
        ukf.update(y)
    return step


def main():
    cases = {
        "unicycle (n = 5)": make(5, 5, unicycle_f, full_state_h, [], [4.0, 4.0, 0.0, 1.75, 2.6],
                                 np.diag([0.1, 0.1, 0.1, 1e-4, 1e-4]), 4e-9 * np.eye(5), 1e-7 * np.eye(5)),
        "bicycle (n = 6)": make(6, 4, bicycle_f, range_bearing_h, [1],
                                [-75.0, -45.0, 3 * math.pi / 2, 0.0, -75.0, -65.0], 1e-3 * np.eye(6),
                                4e-5 * np.diag([1, 1, 1, 1, 0, 0]), 1e-3 * np.eye(4)),
    }
    for name, step in cases.items():
        number = 2000
        best = min(timeit.repeat(step, number=number, repeat=5)) / number
        print(f"filterpy ukf predict+update {name}: {best * 1e6:.1f} µs")


if __name__ == "__main__":
    main()
