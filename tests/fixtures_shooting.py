"""A log as another NMPC toolbox writes it, of a system that is not a vehicle: a cart on a
rail (double integrator: position p in m, velocity v in m/s, force per mass a in m/s^2)
driven to a reference by a multiple-shooting NMPC (CasADi Opti, IPOPT), N = 10 intervals
of 0.1 s. The plant has viscous friction and a constant push that the NMPC's model lacks.

The states are logged at k = 0..N (N + 1 samples, t = 0 ... T_H), the control at
k = 0..N-1, held over each interval: the layout multiple shooting gives.
"""

from __future__ import annotations

import time

import numpy as np

N, STEP = 10, 0.1  # intervals, s
A_MAX, V_MAX = 1.0, 1.5  # m/s^2, m/s
FRICTION, PUSH = 0.3, 0.15  # 1/s and m/s^2, the plant's, unknown to the NMPC


def _ocp():
    """The NMPC's OCP: p, v over N intervals of STEP s, a held on each; parameters x0, p_ref."""
    import casadi as ca

    opti = ca.Opti()
    x = opti.variable(2, N + 1)
    a = opti.variable(1, N)
    x0, ref = opti.parameter(2), opti.parameter()
    cost = 0
    for k in range(N):
        # exact discretization of the double integrator over one held interval
        nxt = ca.vertcat(x[0, k] + STEP * x[1, k] + 0.5 * STEP**2 * a[k], x[1, k] + STEP * a[k])
        opti.subject_to(x[:, k + 1] == nxt)
        cost += (x[0, k] - ref) ** 2 + 0.1 * x[1, k] ** 2 + 0.05 * a[k] ** 2
    cost += 10 * (x[0, N] - ref) ** 2 + x[1, N] ** 2
    opti.subject_to(x[:, 0] == x0)
    opti.subject_to(opti.bounded(-A_MAX, a, A_MAX))
    opti.subject_to(opti.bounded(-V_MAX, x[1, :], V_MAX))
    opti.minimize(cost)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
    return opti, x, a, x0, ref, cost


def simulate_runs(runs: int = 6, steps: int = 30, seed: int = 0):
    """Closed-loop runs as an upload frame (pandas): one row per control step."""
    import pandas as pd

    opti, x, a, x0, ref, cost = _ocp()
    rng = np.random.default_rng(seed)
    rows = []
    for run in range(runs):
        state = np.array([rng.uniform(-1.0, 1.0), 0.0])
        target = rng.uniform(-1.5, 1.5)
        for k in range(steps):
            opti.set_value(x0, state)
            opti.set_value(ref, target)
            start = time.perf_counter()
            solution = opti.solve()
            solve_time = time.perf_counter() - start
            xs, us = solution.value(x), np.atleast_1d(solution.value(a))
            rows.append(
                {
                    "run": run,
                    "t": k * STEP,
                    "input_p_error": state[0] - target,
                    "input_v": state[1],
                    "input_ref": target,
                    "kpi_cost": float(solution.value(cost)),
                    "kpi_solve_time": solve_time,
                    "kpi_iter": float(solution.stats()["iter_count"]),
                    **{f"ol_p_{j}": xs[0, j] for j in range(N + 1)},
                    **{f"ol_v_{j}": xs[1, j] for j in range(N + 1)},
                    **{f"ol_a_{j}": us[j] for j in range(N)},
                }
            )
            opti.set_initial(x, xs)  # warm start from the last plan
            state = _plant(state, us[0])
    return pd.DataFrame(rows)


def _plant(state: np.ndarray, force: float, substeps: int = 20) -> np.ndarray:
    """One control period of the plant (friction and push), Euler in small substeps."""
    p, v = state
    h = STEP / substeps
    for _ in range(substeps):
        p, v = p + h * v, v + h * (force - FRICTION * v + PUSH)
    return np.array([p, v])
