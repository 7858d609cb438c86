"""Racing benchmark: per-step solve time and iterations over a lap, warm vs cold start.

Run: python bench/bench_racing.py [--track circuit|circuit-short|builtin|FILE]
     [--seed 0[,1,...]] [--noise 0.2] [--laps 1]
     [--corners 10 --length 3500,5000] (the built-in track; 5 and 2000,3000: the tests')
     [--solvers sqp-daqp] [--modes budget15,shift,rti1,rti2,cold] [--cold-duration 10]
"circuit" is `exampc.tracks.circuit_track` of each seed (chicanes, a hairpin, narrow
stretches; --noise m of digitizing noise), "circuit-short" its short kind.
At the end, one table row per run (markdown): lap, the QSS centerline lap
(`exampc.tracks.qss_lap`), flying and from the run's rolling start (its speed at s = 0),
and the lap's ratios to them (goal <= 1.05), the least room from the
car's centre to an edge (m, < 0: off track), solve time median and p99 (ms), the
share of steps over the 20 ms period (goal <= 0.5 %), failed solves (fallback plans),
the longest stretch at the minimum speed (s, goal <= 1) and wall against driven time.
For each seed (of the built-in track and of the start), solver and mode, one
closed-loop run: the median and p99 of the
per-step solve time against the 20 ms control period, the median and largest
SQP and QP iterations, the solver statuses and IPOPT rescues, the cost spikes (steps
whose cost is over 10 above both neighbours': a plan far off its soft constraints for
one step, which a converged SQP gave before `Nmpc` checked slack jumps), the lap time(s),
the top speed, the closest approach of the car's side to a track edge at the
logged steps (< 0: off track), and the wall time against the simulated time
(goal: p99 < 20 ms, and a lap simulated faster than it is driven).
Modes: "shift" converges the SQP from the shifted previous plan; "budgetN"
gives each warm-started solve N ms, as on the car (`Nmpc(budget=...)`: the SQP
starts no iteration it cannot finish in time); "rtiN" takes N SQP iterations
from it (real-time iteration); "cold" solves every step from
the car held at its state (no previous plan; IPOPT, as full-step SQP from there
diverges), for the first --cold-duration s of driving only, as it takes long.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from exampc.logformat import SolveStatus
from exampc.nmpc import ACCEPTED
from exampc.scenarios import racing
from exampc.tracks import builtin_track, circuit_track, load_track
from exampc.vehicle import RACE_CAR


def edge_clearance(track, log) -> float:
    """Smallest distance (m) from the car's side to a track edge over the run (< 0: off track)."""
    s, w, _ = track.centerline.to_frenet(log.extra["plant_x"], log.extra["plant_y"])
    half = 0.5 * RACE_CAR.width
    return float(np.min(np.minimum(track.left(s) - half - w, w + track.right(s) - half)))


def centre_room(track, log) -> float:
    """Least distance (m) from the car's centre to a track edge over the run (< 0: off track)."""
    s, w, _ = track.centerline.to_frenet(log.extra["plant_x"], log.extra["plant_y"])
    return float(np.min(np.minimum(track.left(s) - w, w + track.right(s))))


def cost_spikes(log, jump: float = 10.0) -> int:
    """Steps whose cost is over `jump` above both neighbours' (the run is one lap)."""
    cost = log.kpis["cost"]
    return int(np.sum((cost[1:-1] - np.maximum(cost[:-2], cost[2:])) > jump))


def longest_crawl(log, slack: float = 0.5) -> float:
    """Longest stretch (s) the car spends within `slack` m/s of the planned minimum speed."""
    crawl = log.extra["plant_vx"] <= racing.RacingTuning().min_speed + slack
    longest = run = 0
    for slow in crawl:
        run = run + 1 if slow else 0
        longest = max(longest, run)
    return longest * racing.CONTROL_PERIOD


TABLE_HEADER = (
    "| circuit | mode | lap (s) | QSS flying / from the start (s) | ratios | least room (m)"
    " | solve median / p99 (ms)"
    " | over 20 ms | failed solves | longest crawl (s) | wall / driven (s) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--track", default="circuit")
    parser.add_argument("--noise", type=float, default=0.0, help="m, of a generated circuit")
    parser.add_argument("--seed", default="0", help="one or several, comma-separated")
    parser.add_argument("--corners", type=int, default=10, help="of the built-in track")
    parser.add_argument("--length", default="3500,5000", help="m, range of the built-in track")
    parser.add_argument("--laps", type=float, default=1.0)
    parser.add_argument("--solvers", default=racing.DEFAULT_SOLVER)
    parser.add_argument("--modes", default="budget15,shift,cold")
    parser.add_argument("--cold-duration", type=float, default=10.0)
    args = parser.parse_args()

    rows = [row for seed in (int(v) for v in args.seed.split(",")) for row in run(args, seed)]
    print(TABLE_HEADER)
    print("\n".join(rows))


def run(args: argparse.Namespace, seed: int) -> list[str]:
    """The runs of one seed, every solver in every mode: their table rows."""
    if args.track == "builtin":
        low, high = (float(v) for v in args.length.split(","))
        track = builtin_track(seed, corners=args.corners, length=(low, high))
    elif args.track in ("circuit", "circuit-short"):
        track = circuit_track(seed, short=args.track == "circuit-short", noise=args.noise)
    else:
        track = load_track(args.track)
    rows = []
    period = racing.CONTROL_PERIOD * 1e3
    print(f"track {track.name}, {track.length:.0f} m; budget {period:g} ms per step")
    for solver in args.solvers.split(","):
        for mode in args.modes.split(","):
            tic = time.perf_counter()
            log = racing.race(
                track, laps=args.laps, seed=seed, solver=solver,
                warm_start="cold" if mode == "cold" else "shift",
                real_time=int(mode[3:] or 1) if mode.startswith("rti") else 0,
                budget=float(mode[6:]) * 1e-3 if mode.startswith("budget") else None,
                duration=args.cold_duration if mode == "cold" else None,
            )  # fmt: skip
            wall = time.perf_counter() - tic
            solve = log.kpis["solve_time"] * 1e3
            sqp, qp = log.kpis["sqp_iter"], log.kpis["qp_iter"]
            counts = np.bincount(log.kpis["status"].astype(int), minlength=len(SolveStatus))
            status = {s.name: int(counts[s]) for s in SolveStatus}
            p50, p99 = np.median(solve), np.percentile(solve, 99)
            driven = len(log) * racing.CONTROL_PERIOD
            print(
                f"{solver} {mode}: solve median {p50:.1f} ms, p99 {p99:.1f} ms, over budget"
                f" {np.mean(solve > period):.1%}; SQP iterations median {np.median(sqp):g}"
                f" max {sqp.max():g}; QP iterations median {np.median(qp):g} max {qp.max():g};"
                f" statuses {status}, rescued {int(log.extra['solver_rescued'].sum())},"
                f" cost spikes {cost_spikes(log)}"
            )
            laps = ", ".join(f"{t:.2f} s" for t in log.meta["lap_times"]) or "none completed"
            print(
                f"    {len(log)} steps, {driven:.1f} s driven in {wall:.1f} s wall"
                f" ({driven / wall:.2f}x real time); laps: {laps};"
                f" top speed {log.extra['plant_vx'].max() * 3.6:.0f} km/h;"
                f" edge clearance {edge_clearance(track, log):.2f} m;"
                f" end: {log.meta['end_reasons'][str(seed)]}"
            )
            lap = log.meta["lap_times"][0] if log.meta["lap_times"] else np.nan
            qss, started = log.meta["qss_lap_time"], log.meta["qss_start_lap_time"]
            failed = int(np.sum(~np.isin(log.kpis["status"], [int(s) for s in ACCEPTED])))
            rows.append(
                f"| {track.name} | {mode} | {lap:.1f} | {qss:.1f} / {started:.1f}"
                f" | {lap / qss:.2f} / {lap / started:.2f}"
                f" | {centre_room(track, log):.2f} | {p50:.1f} / {p99:.1f}"
                f" | {np.mean(solve > 20.0):.1%} | {failed} | {longest_crawl(log):.2f}"
                f" | {wall:.0f} / {driven:.0f} |"
            )
            print(rows[-1], flush=True)
    return rows


if __name__ == "__main__":
    main()
