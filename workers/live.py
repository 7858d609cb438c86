"""Job kind `live`: one scenario simulated at (or faster than) real time, its instances
reaching the store about every second while it runs, for clients to follow.

The closed loop hands over each step's row (`simulate(..., on_step=...)`); rows
are buffered, paced to the wall clock when `realtime`, and appended to the live
run in one guarded transaction per flush. A worker taking the job over
re-simulates (the closed loop is deterministic) and skips the steps already
stored, so no instance is stored twice and none is lost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from inspect import signature
from typing import Any

from exampc.store.models import Run
from exampc.store.repository import add_run, append_instances, create_dataset
from exampc.workers.campaign import scenario_module
from exampc.workers.jobs import JobContext, job_kind, job_params

from exampc.logformat import ClosedLoopLog


@dataclass(frozen=True)
class LiveParams:
    """scenario: module under exampc.scenarios; index, seed: which sampled scenario.
    tuning, duration (s): passed to simulate (None: its defaults). realtime: pace the
    simulation to the wall clock. flush_s: wall time (s) between writes. name: dataset.
    """

    scenario: str = "avp"
    index: int = 0
    seed: int = 0
    tuning: str | None = None
    duration: float | None = None
    realtime: bool = True
    flush_s: float = 1.0
    name: str | None = None

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> LiveParams:
        return job_params(cls, params, "live-run")


class LiveFeed:
    """Receives a closed loop's rows one step at a time and stores them in flushes."""

    def __init__(self, ctx: JobContext, params: LiveParams, scenario: dict) -> None:
        self.ctx, self.params, self.scenario = ctx, params, scenario
        self.stored = self._stored_steps()
        self.seen = 0
        self.buffer: list[ClosedLoopLog] = []
        self.last_flush = time.monotonic()
        self.clock_zero: float | None = None  # wall time at simulated t = 0

    def _stored_steps(self) -> int:
        run_id = self.ctx.result().get("run_id")
        if run_id is None:
            return 0
        with self.ctx.store.read() as session:
            return session.get(Run, run_id).n_instances

    def step(self, row: ClosedLoopLog) -> None:
        """on_step callback: one control step's row."""
        self.seen += 1
        if self.seen <= self.stored:
            return  # stored by the worker that held the job before
        t = float(row.t[0])
        if self.clock_zero is None:
            self.clock_zero = time.monotonic() - t
        if self.params.realtime:
            time.sleep(max(0.0, self.clock_zero + t - time.monotonic()))
        self.buffer.append(row)
        if time.monotonic() - self.last_flush >= self.params.flush_s:
            self.flush()

    def flush(self, end_reason: str | None = None) -> None:
        rows = ClosedLoopLog.concat(self.buffer) if self.buffer else None
        name = self.params.name or f"live {self.ctx.job_id}"

        def write(session, job_result):
            if rows is not None and "run_id" not in job_result:
                dataset = create_dataset(session, rows, name, f"job {self.ctx.job_id}")
                label = str(rows.runs[0])
                job_result["dataset_id"] = dataset.id
                job_result["run_id"] = add_run(
                    session, dataset.id, label, rows, scenario=self.scenario, live=True
                )
            elif rows is not None:
                append_instances(session, job_result["run_id"], rows)
            if end_reason is not None and "run_id" in job_result:
                run = session.get(Run, job_result["run_id"])
                run.live, run.end_reason = False, end_reason

        self.ctx.write(write, advance=0 if rows is None else len(rows))
        self.stored += 0 if rows is None else len(rows)
        self.buffer, self.last_flush = [], time.monotonic()


@job_kind("live")
def live_run(ctx: JobContext) -> dict:
    params = LiveParams.from_dict(ctx.params)
    module = scenario_module(params.scenario)
    scenario = module.sample_scenarios(params.index + 1, params.seed)[params.index]
    options = {"tuning": params.tuning, "duration": params.duration}
    options = {k: v for k, v in options.items() if v is not None}
    duration = options.get("duration", signature(module.simulate).parameters["duration"].default)
    ctx.set_total(round(duration / module.CONTROL_PERIOD))
    feed = LiveFeed(ctx, params, scenario.to_dict())
    log = module.simulate(scenario, on_step=feed.step, **options)
    feed.flush(end_reason=log.meta.get("end_reasons", {}).get(str(log.runs[0]), "duration"))
    result = ctx.result()
    return {"dataset_id": result["dataset_id"], "run_id": result["run_id"], "steps": len(log)}
