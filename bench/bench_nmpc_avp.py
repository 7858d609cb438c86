"""NMPC solver benchmark on a seeded AVP campaign: every solver on the same instances.

Run: OMP_NUM_THREADS=1 python bench/bench_nmpc_avp.py [--scenarios 3] [--duration 20]
     [--seed 0] [--solvers sqp-osqp sqp-osqp-rti sqp-qpoases sqp-daqp ipopt]

1. A reference closed loop (the AVP default solver with IPOPT rescue) records, at
   every control step, the NMPC's state estimate and parameters.
2. Every solver configuration then replays that sequence of instances, each as its
   own NMPC, with a shifted warm start (its own previous plan moved on by one
   control period, the closed-loop setting; the first step of a run, which has no
   previous plan, is bootstrapped by IPOPT and left out of the figures) and with a
   cold start (states held at the estimate, controls zero, multipliers zero) at
   every step. No rescue (what is measured is the solver alone), except in the
   "+rescue" configurations, where IPOPT re-solves the steps the SQP fails, as the
   AVP simulations do. The configurations are interleaved instance by instance, so
   machine load hits them alike.
Per configuration: solve time median / p99 / max (ms), mean SQP and QP iterations,
the share of steps with an accepted plan (SOLVED or ITERATION_LIMIT within the
feasibility tolerance) and of steps rescued by IPOPT. The control period is 50 ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from exampc.nmpc import ACCEPTED, SOLVERS, Nmpc
from exampc.scenarios import avp

CONFIGS = ("sqp-osqp", "sqp-osqp-rti", "sqp-qpoases", "sqp-daqp", "ipopt", "sqp-daqp+rescue")
RESCUE = "+rescue"  # suffix: failed solves re-solved by IPOPT (the AVP default setting)


class Recorder:
    """An AVP task that keeps what the NMPC saw at every step."""

    def __init__(self, task):
        self.task, self.feature_names, self.instances = task, task.feature_names, []

    def observe(self, t, measured, command):
        obs = self.task.observe(t, measured, command)
        self.instances.append((obs.x0, obs.params))
        return obs

    def finished(self, t, obs):
        return self.task.finished(t, obs)


def record(n: int, duration: float, seed: int) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Instances of every run of the reference closed loop."""
    from exampc.closedloop import ClosedLoop
    from exampc.vehicle import AVP_PROTOTYPE, Plant

    runs = []
    for scenario in avp.sample_scenarios(n, seed):
        loop = ClosedLoop(Plant(AVP_PROTOTYPE), avp._controller(avp.DEFAULT_SOLVER))
        rec = Recorder(avp.AvpTask(scenario, avp.TUNINGS["baseline"]))
        loop.run(rec, avp.start_state(scenario), duration, scenario.id)
        runs.append(rec.instances)
    return runs


def replay(runs, configs) -> dict[tuple[str, str], dict[str, list]]:
    ocp = avp.avp_ocp()
    nmpcs = {}
    for c in configs:
        solver, rescue = c.removesuffix(RESCUE), c.endswith(RESCUE)
        for w in ("shift",) if rescue else ("shift", "cold"):
            nmpcs[c, w] = Nmpc(
                ocp, solver, avp.CONTROL_PERIOD, warm_start=w, bootstrap=w == "shift", rescue=rescue
            )
    out = {k: {"time": [], "sqp": [], "qp": [], "ok": [], "rescued": []} for k in nmpcs}
    for instances in runs:
        for nmpc in nmpcs.values():
            nmpc.reset()
        for k, (x0, params) in enumerate(instances):
            for key, nmpc in nmpcs.items():
                plan = nmpc.solve(x0, params)
                if k == 0 and key[1] == "shift":
                    continue  # the bootstrap
                rec = out[key]
                rec["time"].append(plan.solve_time)
                rec["sqp"].append(plan.sqp_iter)
                rec["qp"].append(plan.qp_iter)
                rec["ok"].append(plan.status in ACCEPTED)
                rec["rescued"].append(plan.rescued)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    choices = sorted(SOLVERS) + [s + RESCUE for s in sorted(SOLVERS)]
    ap.add_argument("--solvers", nargs="+", default=list(CONFIGS), choices=choices)
    args = ap.parse_args()
    tic = time.perf_counter()
    runs = record(args.scenarios, args.duration, args.seed)
    n = sum(len(r) for r in runs)
    print(f"recorded {n} instances from {args.scenarios} AVP runs of <= {args.duration:g} s "
          f"(seed {args.seed}) in {time.perf_counter() - tic:.0f} s")  # fmt: skip
    results = replay(runs, args.solvers)
    head = f"{'solver':<17}{'start':<7}{'median ms':>10}{'p99 ms':>9}{'max ms':>9}"
    print(head + f"{'SQP it':>8}{'QP it':>9}{'accepted':>10}{'rescued':>9}")
    for (config, warm), rec in results.items():
        t = 1000 * np.array(rec["time"])
        print(
            f"{config:<17}{warm:<7}{np.median(t):>10.1f}{np.percentile(t, 99):>9.1f}{t.max():>9.1f}"
            f"{np.mean(rec['sqp']):>8.2f}{np.mean(rec['qp']):>9.1f}"
            f"{100 * np.mean(rec['ok']):>9.1f}%{100 * np.mean(rec['rescued']):>8.1f}%"
        )
    print(f"control period {1000 * avp.CONTROL_PERIOD:g} ms; IPOPT's QP it = its iterations")


if __name__ == "__main__":
    main()
