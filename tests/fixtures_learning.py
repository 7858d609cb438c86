"""SYNTHETIC closed-loop logs for the learning tests: a known 'controller', not an NMPC.

Its OL plans are exact polynomials in time (so the spline embedding is exact)
and convex combinations of values inside the bounds (so the true plans never
violate them), while saturated targets put many plans right on a bound: the
case where an imprecise approximation leaves the bounds.
"""

from __future__ import annotations

import numpy as np

from exampc.logformat import ClosedLoopLog
from exampc.spline import SplineLayout, fit

LAYOUT = SplineLayout(horizon=4.0, sections=2, order=3, regions=2)
VARIABLES = ("vx", "delta")
BOUNDS = {"vx": (0.0, 6.0), "delta": (-0.5, 0.5)}
FEATURES = ("input_vx", "input_refv_error", "input_steer", "input_w", "input_theta")


def synthetic_plans(features: np.ndarray) -> np.ndarray:
    """OL plans (n, 2, sections, order+1) of the synthetic controller for features (n, 5)."""
    vx, refv_error, steer, w, theta = features.T
    t = np.linspace(0.0, LAYOUT.horizon, 81)
    ramp = t / LAYOUT.horizon  # in [0, 1]
    bend = 1.0 - (1.0 - ramp) ** 2  # in [0, 1]
    vref = np.clip(vx + refv_error, 0.0, 6.0)
    target = np.clip(-2.0 * w - theta, -0.5, 0.5)
    v_plan = vx[:, None] + (vref - vx)[:, None] * ramp[None, :]
    d_plan = steer[:, None] + (target - steer)[:, None] * bend[None, :]
    samples = np.stack([v_plan, d_plan], axis=1)
    return fit(LAYOUT, t, samples, continuity=None).coefs


def synthetic_kpis(features: np.ndarray) -> dict[str, np.ndarray]:
    """Known KPI functions of the features (cost, solve_time in s, sqp_iter)."""
    _, refv_error, steer, w, theta = features.T
    return {
        "cost": 3.0 * refv_error**2 + 10.0 * w**2 + theta**2,
        "solve_time": 0.01 + 0.004 * np.abs(refv_error) + 0.002 * np.abs(steer),
        "sqp_iter": np.round(2 + 3 * np.abs(refv_error)),
    }


def synthetic_log(n_runs: int = 30, steps: int = 60, seed: int = 0) -> ClosedLoopLog:
    """Runs whose features drift as random walks (consecutive instances are near copies)."""
    rng = np.random.default_rng(seed)
    lo = np.array([0.5, -3.0, -0.5, -0.6, -0.4])
    hi = np.array([5.5, 3.0, 0.5, 0.6, 0.4])
    rows = []
    for _ in range(n_runs):
        x = rng.uniform(lo, hi)
        walk = [x]
        for _ in range(steps - 1):
            x = np.clip(x + rng.normal(0, 0.04, 5) * (hi - lo), lo, hi)
            walk.append(x)
        rows.append(np.array(walk))
    features = np.concatenate(rows)
    run = np.repeat(np.arange(n_runs), steps)
    t = np.tile(np.arange(steps) * 0.1, n_runs)
    return ClosedLoopLog(
        run=run,
        t=t,
        features=features,
        feature_names=FEATURES,
        kpis=synthetic_kpis(features),
        layout=LAYOUT,
        variables=VARIABLES,
        coefs=synthetic_plans(features),
        bounds=BOUNDS,
        meta={"kind": "synthetic"},
    )
