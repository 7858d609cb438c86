"""The approximate NMPC as the NMPC's initial guess: SQP iterations and solve time per start.

Each case is solved three times from zero multipliers: cold (states held at
the estimate, controls zero), shifted (the previous plan moved on by one
control period, when the case has one) and approximate (the approximator's
predicted plan). Multipliers are not warm-started in any of them, so the
comparison isolates the primal guess.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class WarmStartCase:
    """One solve to start in different ways.

    label: what kind of step it is ("first step", "after disturbance", "steady").
    x0: state estimate; params: OCP parameters; features: (F,) what the
    approximator sees; previous: the plan solved one control period earlier, or None.
    """

    label: str
    x0: np.ndarray
    params: np.ndarray
    features: np.ndarray
    previous: np.ndarray | None = None


class RecordingTask:
    """A closed-loop task (see `exampc.closedloop.Task`) that keeps every observation it makes."""

    def __init__(self, task):
        self.task = task
        self.feature_names = task.feature_names
        self.observations: list = []

    def observe(self, t, measured, command):
        obs = self.task.observe(t, measured, command)
        self.observations.append(obs)
        return obs

    def finished(self, t, obs):
        return self.task.finished(t, obs)


def cases_from_run(observations, coefs: np.ndarray, disturbance: list[int]) -> list[WarmStartCase]:
    """Cases of one recorded run: observations and the plans (n, V, S, M + 1) solved there.

    Step 0 is "first step"; a step where any feature in `disturbance` (column
    indices, e.g. an obstacle's on flag) changed since the step before is
    "after disturbance"; the rest are "steady".
    """
    cases = []
    for k, obs in enumerate(observations[: len(coefs)]):
        if k == 0:
            label, previous = "first step", None
        else:
            before = observations[k - 1].features[disturbance]
            changed = not np.array_equal(before, obs.features[disturbance])
            label, previous = ("after disturbance" if changed else "steady"), coefs[k - 1]
        cases.append(WarmStartCase(label, obs.x0, obs.params, obs.features, previous))
    return cases


def recorded_cases(loop, task, initial, duration: float, disturbance: tuple[str, ...]):
    """Run a closed loop (`exampc.closedloop.ClosedLoop`) once and turn its steps into cases.

    disturbance: feature names whose change marks a step "after disturbance".
    """
    recorder = RecordingTask(task)
    log = loop.run(recorder, initial, duration)
    # the features as logged: the task's, then the start's (`ClosedLoop.run` adds them)
    rows = zip(recorder.observations, log.features, strict=True)
    observations = [replace(o, features=f) for o, f in rows]
    columns = [task.feature_names.index(f) for f in disturbance]
    return cases_from_run(observations, log.coefs, columns)


@dataclass(frozen=True)
class WarmStartRow:
    label: str
    start: str  # cold, shifted, approximate
    sqp_iter: int
    solve_time: float  # s
    cost: float
    status: int


def compare_warm_starts(nmpc, approximator, cases: list[WarmStartCase]) -> list[WarmStartRow]:
    """Solve every case cold, shifted (if it has a previous plan) and from the approximation.

    nmpc: an `exampc.nmpc.Nmpc`; approximator: a fitted estimator whose outputs
    are the flattened plan (variables, sections, order + 1) of that NMPC.
    """
    layout = nmpc.layout
    shape = (len(nmpc.variables), layout.n_sections, layout.order + 1)
    guesses = approximator.predict(np.array([c.features for c in cases])).reshape(-1, *shape)
    rows = []
    for case, approx in zip(cases, guesses, strict=True):
        starts = {"cold": None, "approximate": approx}
        if case.previous is not None:
            starts["shifted"] = nmpc.shifted(case.previous)
        for start, guess in starts.items():
            nmpc.reset()
            plan = nmpc.solve(case.x0, case.params, guess=guess)
            rows.append(
                WarmStartRow(
                    case.label, start, plan.sqp_iter, plan.solve_time, plan.cost, int(plan.status)
                )
            )
    return rows


def summarize(rows: list[WarmStartRow]) -> dict[tuple[str, str], dict[str, float]]:
    """Per (label, start): case count, share converged (SOLVED), median SQP iterations and
    solve time (s)."""
    out = {}
    for key in sorted({(r.label, r.start) for r in rows}):
        sel = [r for r in rows if (r.label, r.start) == key]
        out[key] = {
            "cases": len(sel),
            "converged": float(np.mean([r.status == 0 for r in sel])),
            "sqp_iter": float(np.median([r.sqp_iter for r in sel])),
            "solve_time": float(np.median([r.solve_time for r in sel])),
        }
    return out
