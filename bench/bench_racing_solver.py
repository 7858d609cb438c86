"""Racing solver benchmark: SQP settings and IPOPT interleaved on recorded instances.

Run: OMP_NUM_THREADS=1 python bench/bench_racing_solver.py [--track circuit|circuit-short]
     [--seed 0] [--duration 30] [--steps 600]
     [--configs "sqp" "sqp:tol_cost=None;max_iter=15" "sqp:qp.hot_start=False" "ipopt"]

1. A converged racing closed loop (`racing.race`, the default NMPC) drives --duration s
   of the circuit and records every warm-started solve handed to its solver: the shifted
   start, its multipliers, the parameters and the constraint bounds.
2. Every configuration solves the first --steps of those instances from the same start,
   instance by instance in turn (machine load hits them alike), without rescue or
   fallback: what is measured is the solver alone. The configurations take each instance
   in an order drawn anew (seeded).
Configurations: "sqp" is the racing NMPC's SQP as `racing_nmpc` sets it
(`racing.SQP_OPTIONS`); "sqp:key=value;..." changes its fields (`Sqp`, or its QP's as
"qp.key"); "ipopt" is warm-started IPOPT. Per configuration: solve time median / p90 /
p99 (ms), mean SQP iterations, QP iterations per SQP iteration, the share of accepted
solves (SOLVED, or ITERATION_LIMIT within the feasibility tolerance) and the statuses;
then each median's ratio to IPOPT's.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from exampc.logformat import SolveStatus
from exampc.nmpc import ACCEPTED
from exampc.scenarios import racing
from exampc.tracks import circuit_track


def record(track, seed: int, duration: float) -> list[tuple]:
    """The warm-started solves of a converged closed loop, as (z, lam, par, lbg, ubg)."""
    instances = []
    original = racing.racing_nmpc

    def recording_nmpc(*args, **kwargs):
        nmpc = original(*args, **kwargs)
        solve = nmpc.solver.solve

        def recorded(z, lam, par, lbg, ubg):
            instances.append(tuple(np.array(a, dtype=float) for a in (z, lam, par, lbg, ubg)))
            return solve(z, lam, par, lbg, ubg)

        nmpc.solver.solve = recorded  # the bootstrap and rescue are IPOPT's, not recorded
        return nmpc

    racing.racing_nmpc = recording_nmpc
    try:
        racing.race(track, seed=seed, duration=duration)
    finally:
        racing.racing_nmpc = original
    return instances


def configure(track, spec: str):
    """The solver of configuration `spec` (see the module docstring), prepared."""
    name, _, settings = spec.partition(":")
    if name not in ("sqp", "ipopt"):
        raise SystemExit(f"unknown configuration {spec!r}: sqp[:key=value;...] or ipopt")
    nmpc = racing.racing_nmpc(track, solver=racing.DEFAULT_SOLVER if name == "sqp" else "ipopt")
    solver = nmpc.solver
    for item in filter(None, settings.split(";")):
        key, _, value = item.partition("=")
        target = solver.qp if key.startswith("qp.") else solver
        field = key.removeprefix("qp.")
        if field not in target.__dataclass_fields__:
            raise SystemExit(f"{type(target).__name__} has no setting {field!r}")
        setattr(target, field, eval(value, {}))  # a number, True/False or None
    return solver


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--track", default="circuit", choices=["circuit", "circuit-short"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=30.0, help="s driven to record")
    parser.add_argument("--steps", type=int, default=600, help="instances replayed")
    parser.add_argument("--configs", nargs="+", default=["sqp", "ipopt"])
    args = parser.parse_args()
    track = circuit_track(args.seed, short=args.track == "circuit-short")
    tic = time.perf_counter()
    instances = record(track, args.seed, args.duration)[: args.steps]
    print(f"{track.name}: {len(instances)} instances recorded in {time.perf_counter() - tic:.0f} s")
    solvers = [configure(track, spec) for spec in args.configs]
    results = [[] for _ in solvers]
    order = np.random.default_rng(0)
    for z, lam, par, lbg, ubg in instances:
        # In an order drawn anew for each instance, so that no configuration always runs
        # just after another's (after IPOPT's, an SQP's median read 6.8 against 5.8 ms).
        for j in order.permutation(len(solvers)):
            start = time.perf_counter()
            res = solvers[j].solve(z, lam, par, lbg, ubg)
            out = (time.perf_counter() - start, res.sqp_iter, res.qp_iter, int(res.status))
            results[j].append(out)
    medians = {}
    for spec, out in zip(args.configs, results, strict=True):
        a = np.array(out)
        ms, status = a[:, 0] * 1e3, a[:, 3].astype(int)
        counts = {s.name: int(np.sum(status == s)) for s in SolveStatus if np.any(status == s)}
        medians[spec] = np.median(ms)
        print(
            f"{spec}: solve median {np.median(ms):.1f} p90 {np.percentile(ms, 90):.1f}"
            f" p99 {np.percentile(ms, 99):.1f} ms; iterations mean {a[:, 1].mean():.1f},"
            f" QP per iteration {a[:, 2].sum() / max(a[:, 1].sum(), 1):.1f};"
            f" accepted {np.isin(status, [int(s) for s in ACCEPTED]).mean():.1%}; {counts}"
        )
    if "ipopt" in medians:
        for spec, median in medians.items():
            print(f"{spec}: median {median / medians['ipopt']:.2f}x warm-started IPOPT's")


if __name__ == "__main__":
    main()
