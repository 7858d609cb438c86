"""The closed-loop runner: a plant, an NMPC and a task, stepped at the control period.

A task (valet parking, racing, ...) turns the plant state into what the NMPC
sees (state estimate x0, parameters p, features) and says when a run is over.
The runner applies the plan's steering angle and throttle trajectories to the
plant over one control period, sampled at the plant's step and led by the
actuators' lags (`ClosedLoop.lead`), and emits one log
row per control step in the upload format (`exampc.logformat.ClosedLoopLog`). Its
features are the task's, then how far the solve's default start is from the step's
problem (`exampc.nmpc.controller.START_FEATURES`), known before the solve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from exampc.logformat import ClosedLoopLog
from exampc.nmpc import ACCEPTED, Nmpc
from exampc.nmpc.controller import START_FEATURES
from exampc.nmpc.transcription import RegionBounds
from exampc.spline import basis_matrix
from exampc.vehicle.plant import Plant, PlantState

MAX_FALLBACKS = 2.0  # s of consecutive failed solves after which a run ends


@dataclass(frozen=True)
class Observation:
    """What the NMPC sees at one step, plus what the log keeps beside it.

    x0: state estimate in the OCP's state order. params: the OCP's parameter
    vector. features: values of the task's feature_names. extra: further
    per-step numbers for the log (plant_* columns, ...). bounds: region-by-region
    bounds for this solve (`exampc.nmpc.Transcription.constraint_bounds`), or None.
    """

    x0: np.ndarray
    params: np.ndarray
    features: np.ndarray
    extra: dict[str, float] = field(default_factory=dict)
    bounds: RegionBounds | None = None


class Task(Protocol):
    """The scenario side of a closed loop."""

    feature_names: tuple[str, ...]

    def observe(self, t: float, measured: PlantState, command: np.ndarray) -> Observation:
        """x0, p and features at time t (s) from the measured plant state and the
        controller's current actuator command (steering angle rad, throttle -)."""
        ...

    def finished(self, t: float, obs: Observation) -> str | None:
        """A reason to end the run now (e.g. "parked"), or None."""
        ...


@dataclass
class ClosedLoop:
    """One plant and one NMPC; `run` simulates a task from an initial plant state.

    predictor: optional features -> coefficients (variables, sections, order+1),
    e.g. an approximate NMPC, used as the solver's starting guess at every step.
    lead: command the plan's steering angle and throttle ahead of the plant's actuator
    lags (`VehicleParams.steer_lag`, `drive_lag`), so that the actuators follow the
    plan; else the plan itself is commanded and the actuators lag it. The plans take the
    angle and throttle as what the actuators do (the OCP has no lag): on racing, the
    0.04 s steering lag made the plant weave under braking at 60-70 m/s (yaw rate
    +-0.2 rad/s on a straight) and slide into the chicane after it; four laps of the
    tests' noisy public-format file left 0.52-0.63 m of room at the edge with the lead,
    -0.05-0.10 m without, at the same lap times (1.035-1.043x their QSS lap).
    """

    plant: Plant
    nmpc: Nmpc
    predictor: Callable[[np.ndarray], np.ndarray] | None = None
    lead: bool = True

    def __post_init__(self) -> None:
        period, step = self.nmpc.control_period, self.plant.step
        self.substeps = round(period / step)
        if abs(self.substeps * step - period) > 1e-9:
            raise ValueError(
                f"control period {period} s is not a multiple of the plant step {step} s"
            )
        names = self.nmpc.variables
        self._steer, self._throttle = names.index("delta"), names.index("t_r")
        times = np.arange(self.substeps) * step
        # plan -> commands per plant step: with the lead, x + lag dx/dt of the planned
        # steering angle and throttle, so the plant's first-order actuators follow the plan
        apply = basis_matrix(self.nmpc.layout, times)
        rate = basis_matrix(self.nmpc.layout, times, derivative=1) if self.lead else 0.0
        self._apply_steer = apply + self.plant.params.steer_lag * rate
        self._apply_throttle = apply + self.plant.params.drive_lag * rate
        self._next = basis_matrix(self.nmpc.layout, np.array([period]))[0]

    def run(
        self, task: Task, initial: PlantState, duration: float, run_id: int = 0,
        meta: dict[str, Any] | None = None,
        on_step: Callable[[ClosedLoopLog], None] | None = None,
    ) -> ClosedLoopLog:  # fmt: skip
        """Simulate for duration s (or until the task ends); one log row per control step.

        on_step: called with each step's row (a one-row log) as soon as it is logged,
        so that a live run can be followed while it runs.
        """
        nmpc, period = self.nmpc, self.nmpc.control_period
        nmpc.reset()
        state, command = initial, np.array([initial.delta, initial.t_r])
        rows: dict[str, list] = {"t": [], "features": [], "coefs": [], "kpis": [], "extra": []}
        reason, failures = "duration", 0
        for k in range(round(duration / period)):
            t = k * period
            obs = task.observe(t, self.plant.measure(state), command)
            start = nmpc.start_residuals(obs.x0, obs.params, obs.bounds)
            obs = replace(obs, features=np.concatenate([obs.features, start]))
            guess = None if self.predictor is None else self.predictor(obs.features)
            plan = nmpc.solve(obs.x0, obs.params, guess=guess, bounds=obs.bounds)
            extra = {f"plant_{f}": v for f, v in zip(PLANT_FIELDS, state.as_array(), strict=True)}
            extra["solver_rescued"] = float(plan.rescued)
            rows["t"].append(t)
            rows["features"].append(obs.features)
            rows["coefs"].append(plan.coefs)
            rows["kpis"].append(plan.kpis())
            rows["extra"].append(extra | obs.extra)
            if on_step is not None:
                latest = {name: values[-1:] for name, values in rows.items()}
                on_step(self._log(latest, task, run_id, "running", meta or {}))
            failures = 0 if plan.status in ACCEPTED else failures + 1
            if failures * period >= MAX_FALLBACKS:
                reason = f"nmpc failed for {MAX_FALLBACKS:g} s ({plan.status.name})"
                break
            stop = task.finished(t, obs)
            if stop is not None:
                reason = stop
                break
            steer = self._apply_steer @ plan.coefs[self._steer].ravel()
            throttle = self._apply_throttle @ plan.coefs[self._throttle].ravel()
            command = np.array(
                [self._next @ plan.coefs[self._steer].ravel(),
                 self._next @ plan.coefs[self._throttle].ravel()]
            )  # fmt: skip
            try:
                state = self.plant.advance(state, steer, throttle)
            except FloatingPointError as exc:
                reason = f"plant diverged: {exc}"
                break
        return self._log(rows, task, run_id, reason, meta or {})

    def _log(self, rows, task: Task, run_id: int, reason: str, meta: dict) -> ClosedLoopLog:
        nmpc, n = self.nmpc, len(rows["t"])
        kpis = {k: np.array([r[k] for r in rows["kpis"]], dtype=float) for k in rows["kpis"][0]}
        kpis["status"] = kpis["status"].astype(int)
        extra_names = rows["extra"][0].keys()
        return ClosedLoopLog(
            run=np.full(n, run_id),
            t=np.array(rows["t"]),
            features=np.array(rows["features"], dtype=float).reshape(n, -1),
            feature_names=(*task.feature_names, *START_FEATURES),
            kpis=kpis,
            layout=nmpc.layout,
            variables=nmpc.variables,
            coefs=np.array(rows["coefs"]),
            bounds={k: (float(lo), float(hi)) for k, (lo, hi) in nmpc.ocp.bounds.items()},
            extra={k: np.array([r[k] for r in rows["extra"]], dtype=float) for k in extra_names},
            meta={
                "control_period": nmpc.control_period,
                "solver": nmpc.solver_name,
                "plant_step": self.plant.step,
                "vehicle": self.plant.params.name,
                "end_reasons": {str(run_id): reason},
                **meta,
            },
        )


PLANT_FIELDS = ("x", "y", "psi", "vx", "vy", "r", "delta", "t_r")
