"""Racing benchmark: per-step solve time and iterations over a lap, warm vs cold start.

Run: python bench/bench_racing.py [--track builtin|FILE] [--seed 0] [--laps 1]
     [--solver sqp-daqp] [--starts shift,cold]
For each warm-start rule, one closed-loop run of the laps: the median and p99
of the per-step solve time against the 20 ms control period, the median and
largest SQP and QP iterations, the solver statuses, the lap time(s) and the
wall time of the whole simulation against the simulated time (goal: p99 <
20 ms, and a lap simulated faster than it is driven). "cold" re-solves every
step from the car held at its state (no previous plan).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from exampc.logformat import SolveStatus
from exampc.scenarios import racing
from exampc.tracks import track_from_arg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--track", default="builtin")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--laps", type=float, default=1.0)
    parser.add_argument("--solver", default=racing.DEFAULT_SOLVER)
    parser.add_argument("--starts", default="shift,cold")
    args = parser.parse_args()

    track = track_from_arg(args.track, args.seed)
    period = racing.CONTROL_PERIOD * 1e3
    print(f"track {track.name}, {track.length:.0f} m; solver {args.solver}; budget {period:g} ms")
    for start in args.starts.split(","):
        tic = time.perf_counter()
        log = racing.race(
            track, laps=args.laps, seed=args.seed, solver=args.solver, warm_start=start
        )
        wall = time.perf_counter() - tic
        solve = log.kpis["solve_time"] * 1e3
        sqp, qp = log.kpis["sqp_iter"], log.kpis["qp_iter"]
        counts = np.bincount(log.kpis["status"].astype(int), minlength=len(SolveStatus))
        status = {s.name: int(counts[s]) for s in SolveStatus}
        p50, p99 = np.median(solve), np.percentile(solve, 99)
        driven = len(log) * racing.CONTROL_PERIOD
        print(
            f"{start:>5}: solve median {p50:.1f} ms, p99 {p99:.1f} ms, over budget"
            f" {np.mean(solve > period):.1%}; SQP iterations median"
            f" {np.median(sqp):g} max {sqp.max():g}; QP iterations median {np.median(qp):g} max"
            f" {qp.max():g}; statuses {status}"
        )
        laps = ", ".join(f"{t:.2f} s" for t in log.meta["lap_times"]) or "none completed"
        print(
            f"       {len(log)} steps, {driven:.1f} s driven in {wall:.1f} s wall"
            f" ({driven / wall:.2f}x real time); laps: {laps};"
            f" end: {log.meta['end_reasons'][str(args.seed)]}"
        )


if __name__ == "__main__":
    main()
