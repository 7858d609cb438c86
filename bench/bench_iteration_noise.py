"""How much of a racing solve's SQP iteration count is noise: recorded steps solved again
with the measured state perturbed.

Run: OMP_NUM_THREADS=1 python bench/bench_iteration_noise.py [--seed 3] [--duration 40]
     [--eps 0,1e-8,1e-6,1e-4] [--repeats 6] [--every 2]

A converged racing closed loop (`racing.race`, the default NMPC) drives --duration s of
built-in circuit --seed and records every warm-started solve (the shifted start, its
multipliers, the parameters, the bounds: `bench_racing_solver.record`). Every --every-th
of them is solved again --repeats times, its initial state x0 perturbed by eps times its
size (at least 0.01) times a standard normal draw. Per eps: the share of steps whose
iteration count changed, and the ceiling a perfect monitor of the unperturbed inputs
could reach on log iterations, 1 - E[Var(log iterations | step)] / Var(log iterations).
eps 0 checks that a solve repeated from the same start takes the same path. A ceiling
near 1 says the count is a deterministic function of the start, the multipliers and the
problem: what a monitor misses is in that function, not in noise.
"""

from __future__ import annotations

import argparse

import numpy as np
from bench_racing_solver import configure, record

from exampc.scenarios import racing
from exampc.tracks import builtin_track


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3, help="built-in circuit")
    parser.add_argument("--duration", type=float, default=40.0, help="s driven to record")
    parser.add_argument("--eps", default="0,1e-8,1e-6,1e-4", help="relative perturbations")
    parser.add_argument("--repeats", type=int, default=6)
    parser.add_argument("--every", type=int, default=2, help="solve every n-th recorded step")
    args = parser.parse_args()
    track = builtin_track(args.seed)
    steps = record(track, args.seed, args.duration)[50 :: args.every]  # past the start-up
    solver = configure(track, "sqp")
    nx = len(racing.racing_nmpc(track).ocp.states)
    rng = np.random.default_rng(0)
    print(f"{len(steps)} recorded steps of built-in circuit {args.seed}, {args.repeats} each")
    print(f"{'eps':>8} {'changed':>8} {'Var within':>11} {'Var':>8} {'ceiling':>8}")
    for eps in (float(e) for e in args.eps.split(",")):
        counts = np.empty((len(steps), args.repeats))
        for i, (z, lam, par, lbg, ubg) in enumerate(steps):
            for k in range(args.repeats):
                p = par.copy()
                p[:nx] += eps * rng.standard_normal(nx) * np.maximum(np.abs(p[:nx]), 1e-2)
                counts[i, k] = solver.solve(z.copy(), lam.copy(), p, lbg, ubg).sqp_iter
        logs = np.log(counts)
        within, total = logs.var(axis=1).mean(), logs.var()
        changed = (np.ptp(counts, axis=1) > 0).mean()
        print(f"{eps:>8g} {changed:>8.3f} {within:>11.4f} {total:>8.4f} {1 - within / total:>8.3f}")


if __name__ == "__main__":
    main()
