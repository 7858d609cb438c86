"""NMPC solver benchmark on a seeded AVP campaign: every solver on the same instances.

Run: OMP_NUM_THREADS=1 python bench/bench_nmpc_avp.py [--scenarios 3] [--duration 20]
     [--seed 0] [--solvers sqp-osqp sqp-daqp sqp-daqp+codegen ipopt ...]
     [--starts shift cold] [--campaign]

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
   machine load hits them alike, in an order drawn anew for each instance (seeded): a
   solve right after another SQP's finds its code in the caches (in a fixed order, the
   second of two SQP configurations ran 5-12 % faster than when it ran first).
   "+codegen": the SQP's functions as compiled C (`exampc.nmpc.codegen`, built once
   and cached), else interpreted by CasADi. "+fresh": every SQP iteration evaluated and
   factored anew (`Sqp.frozen` off), to compare with the default's frozen iterations.
Per configuration: step time (the whole control step, `Plan.solve_time`) median /
p99 / max (ms), its CPU time median (ms), mean SQP and QP iterations, the share of
steps with an accepted plan (SOLVED or ITERATION_LIMIT within the feasibility
tolerance) and of steps rescued by IPOPT, how far its plans are from IPOPT's (the median,
over the steps both accepted, of the largest coefficient difference in scaled units: the
solvers' tolerances, 1e-3 for the SQP, 1e-6 for IPOPT); then the medians' ratios to warm-started
IPOPT and of each "+codegen" configuration to its interpreted twin. The control
period is 50 ms.

--campaign: instead, the AVP closed loop as `exampc simulate avp` runs it (soft
constraints, time budget, IPOPT bootstrap and rescue) on --scenarios seeded
scenarios: the solver statuses, FAILED + INFEASIBLE share, warm-step wall and CPU
time (the first, cold step of a run left out), steps over the control period, the
share of steps whose plan has an active slack, the wall time of the campaign.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from exampc.logformat import SolveStatus
from exampc.nmpc import ACCEPTED, SOLVERS, Nmpc
from exampc.nmpc.controller import SLACK_ACTIVE
from exampc.scenarios import avp

CONFIGS = ("sqp-osqp", "sqp-qpoases", "sqp-daqp", "sqp-daqp+codegen", "ipopt", "sqp-daqp+rescue")
RESCUE = "+rescue"  # suffix: failed solves re-solved by IPOPT (the AVP default setting)
CODEGEN = "+codegen"  # suffix: the SQP's functions as compiled C
FRESH = "+fresh"  # suffix: every SQP iteration fresh (`Sqp.frozen` off)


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


def replay(runs, configs, starts=("shift", "cold")) -> dict[tuple[str, str], dict[str, list]]:
    ocp = avp.avp_ocp()
    nmpcs = {}
    for c in configs:
        rescue, codegen, fresh = RESCUE in c, CODEGEN in c, FRESH in c
        solver = c.replace(RESCUE, "").replace(CODEGEN, "").replace(FRESH, "")
        for w in [w for w in starts if w == "shift" or not rescue]:
            nmpcs[c, w] = Nmpc(
                ocp, solver, avp.CONTROL_PERIOD, warm_start=w, bootstrap=w == "shift",
                rescue=rescue, codegen=codegen,
                solver_options={"frozen": False} if fresh else None,
            )  # fmt: skip
    scale = next(iter(nmpcs.values())).transcription.scale[:, None, None]
    fields = ("time", "cpu", "sqp", "qp", "ok", "rescued", "coefs")
    out = {k: {f: [] for f in fields} for k in nmpcs}
    keys, order = list(nmpcs), np.random.default_rng(0)
    for instances in runs:
        for nmpc in nmpcs.values():
            nmpc.reset()
        for k, (x0, params) in enumerate(instances):
            for j in order.permutation(len(keys)):  # the one after another runs warmer
                key, nmpc = keys[j], nmpcs[keys[j]]
                plan = nmpc.solve(x0, params)
                if k == 0 and key[1] == "shift":
                    continue  # the bootstrap
                rec = out[key]
                rec["time"].append(plan.solve_time)
                rec["cpu"].append(plan.solve_cpu)
                rec["sqp"].append(plan.sqp_iter)
                rec["qp"].append(plan.qp_iter)
                rec["ok"].append(plan.status in ACCEPTED)
                rec["rescued"].append(plan.rescued)
                rec["coefs"].append(plan.coefs / scale)
    return out


def campaign(n: int, duration: float, seed: int) -> None:
    """The production AVP closed loop on n seeded scenarios: how often it fails, how long."""
    tic = time.perf_counter()
    log = avp.run_campaign(n, duration, seed)
    wall = time.perf_counter() - tic
    status = log.kpis["status"]
    names = {int(s): s.name for s in SolveStatus}
    codes, n_steps = np.unique(status, return_counts=True)
    counts = {names[int(k)]: int(c) for k, c in zip(codes, n_steps, strict=True)}
    bad = np.isin(status, [int(SolveStatus.FAILED), int(SolveStatus.INFEASIBLE)])
    warm = np.r_[False, np.diff(log.run) == 0]  # the first step of every run is cold
    t, cpu = 1e3 * log.kpis["solve_time"][warm], 1e3 * log.kpis["solve_cpu"][warm]
    period = 1e3 * avp.CONTROL_PERIOD
    slack = log.kpis["slack"]
    print(f"{n} AVP runs of <= {duration:g} s (seed {seed}): {len(log)} steps in {wall:.0f} s")
    print(f"statuses {counts}; FAILED + INFEASIBLE {100 * bad.mean():.2f} % of steps; "
          f"rescued by IPOPT {100 * log.extra['solver_rescued'].mean():.2f} %")  # fmt: skip
    print(f"warm step wall ms: median {np.median(t):.1f}, p99 {np.percentile(t, 99):.1f}, "
          f"max {t.max():.1f}; over the {period:g} ms period: {int(np.sum(t > period))}; "
          f"CPU ms: median {np.median(cpu):.1f}, p99 {np.percentile(cpu, 99):.1f}, "
          f"max {cpu.max():.1f}")  # fmt: skip
    print(f"slack active (> {SLACK_ACTIVE:g}) on {100 * np.mean(slack > SLACK_ACTIVE):.2f} % "
          f"of steps, largest {np.nanmax(slack):.3g}; end reasons "
          f"{sorted(set(log.meta['end_reasons'].values()))}")  # fmt: skip


def _apart(rec, ipopt) -> str:
    """Median over the steps both accepted of the largest scaled coefficient difference."""
    if ipopt is None or rec is ipopt:
        return "-"
    both = np.array(rec["ok"]) & np.array(ipopt["ok"])
    pairs = zip(rec["coefs"], ipopt["coefs"], both, strict=True)
    gaps = [np.max(np.abs(a - b)) for a, b, k in pairs if k]
    return f"{np.median(gaps):.1e}" if gaps else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    sqps = [s for s in sorted(SOLVERS) if s.startswith("sqp")]
    suffixes = (RESCUE, CODEGEN, CODEGEN + RESCUE, FRESH, CODEGEN + FRESH)
    choices = sorted(SOLVERS) + [s + x for s in sqps for x in suffixes]
    ap.add_argument("--solvers", nargs="+", default=list(CONFIGS), choices=choices)
    ap.add_argument("--starts", nargs="+", default=["shift", "cold"], choices=["shift", "cold"])
    ap.add_argument("--campaign", action="store_true", help="the production closed loop")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} at the start")
    if args.campaign:
        campaign(args.scenarios, args.duration, args.seed)
        print(f"load average {os.getloadavg()[0]:.2f} at the end")
        return
    tic = time.perf_counter()
    runs = record(args.scenarios, args.duration, args.seed)
    n = sum(len(r) for r in runs)
    print(f"recorded {n} instances from {args.scenarios} AVP runs of <= {args.duration:g} s "
          f"(seed {args.seed}) in {time.perf_counter() - tic:.0f} s")  # fmt: skip
    results = replay(runs, args.solvers, args.starts)
    head = f"{'solver':<24}{'start':<7}{'median ms':>10}{'p99 ms':>9}{'max ms':>9}{'CPU ms':>8}"
    print(head + f"{'SQP it':>8}{'QP it':>9}{'accepted':>10}{'rescued':>9}{'vs IPOPT':>10}")
    medians = {}
    for (config, warm), rec in results.items():
        t = 1000 * np.array(rec["time"])
        medians[config, warm] = np.median(t)
        print(
            f"{config:<24}{warm:<7}{np.median(t):>10.2f}{np.percentile(t, 99):>9.1f}"
            f"{t.max():>9.1f}{1000 * np.median(rec['cpu']):>8.2f}"
            f"{np.mean(rec['sqp']):>8.2f}{np.mean(rec['qp']):>9.1f}"
            f"{100 * np.mean(rec['ok']):>9.1f}%{100 * np.mean(rec['rescued']):>8.1f}%"
            f"{_apart(rec, results.get(('ipopt', warm))):>10}"
        )
    print(f"control period {1000 * avp.CONTROL_PERIOD:g} ms; IPOPT's QP it = its iterations; "
          "vs IPOPT: median over the steps both accepted of the plans' largest coefficient "
          "difference (scaled units)")  # fmt: skip
    for (config, warm), m in medians.items():
        ipopt = medians.get(("ipopt", warm))
        if config.startswith("sqp") and ipopt:
            print(f"{config} {warm}: {ipopt / m:.2f}x faster than IPOPT at the median")
        twin = medians.get((config.replace(CODEGEN, ""), warm))
        if CODEGEN in config and twin:
            print(f"{config} {warm}: {twin / m:.2f}x faster than interpreted at the median")
        fresh = medians.get((config + FRESH, warm))
        if fresh:
            print(f"{config} {warm}: {fresh / m:.2f}x faster than fresh iterations only")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
