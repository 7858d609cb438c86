"""How the racing KPI monitors' skill grows with the circuits they are trained on.

Run: OMP_NUM_THREADS=1 python bench/bench_monitor_curve.py [--circuits 48] [--test 8]
     [--sizes 5,10,20,40] [--workers 2] [--jobs 2] [--cache out/paper] [--trees 20]
     [--seed 0] [--drop FEATURE,...]

One lap on each of --circuits built-in circuits (simulated, or read from the cache
`bench_paper.py` writes: the same files). A fixed --test of them, drawn at random,
are the test laps; the monitors (the forest in log space, with and without the
previous step's KPIs) are trained on the first k of a random order of the others,
for every k of --sizes, so each training set holds the one before it. Printed:
skill (1 - MSE / MSE of the training laps' mean) per KPI on the test laps, the
over-budget AUC, and the gain per doubling of the training laps between the two
largest sizes: what more circuits would still buy. --drop leaves those features out of
every monitor (an ablation on the same laps).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from bench_paper import Run, campaign, table

from exampc.learning.dataset import Normalizer, from_log
from exampc.learning.metrics import kpi_metrics
from exampc.learning.monitor import MonitorForest, previous_kpi_features
from exampc.learning.train import over_budget_metrics


def curve(data, test_runs, order, sizes, trees: int, seed: int, jobs: int) -> list[dict]:
    """Skill per KPI on the test runs of monitors trained on the first k runs of order."""
    te = data.subset(np.isin(data.run, test_runs))
    rows = []
    for k in sizes:
        tr = data.subset(np.isin(data.run, order[:k]))
        model = MonitorForest(output_names=data.output_names, n_estimators=trees,
                              random_state=seed, n_jobs=jobs)  # fmt: skip
        start = time.perf_counter()
        model.fit(tr.X, tr.Y, tr.t, tr.run)
        fit_s = time.perf_counter() - start
        metrics = kpi_metrics(te, model.predict(te.X), Normalizer().fit(tr.Y), tr.Y)
        budget = over_budget_metrics(model, te)
        rows.append({"laps": k, "instances": len(tr), "fit_s": fit_s,
                     "skill": metrics.skill_by_output,
                     "auc": None if budget is None else budget["auc"]})  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--circuits", type=int, default=48)
    parser.add_argument("--test", type=int, default=8, help="test laps, held out")
    parser.add_argument("--sizes", default="5,10,20,40", help="training laps, comma-separated")
    parser.add_argument("--workers", type=int, default=2, help="processes that simulate")
    parser.add_argument("--jobs", type=int, default=2, help="processes per forest fit")
    parser.add_argument("--cache", type=Path, default=Path("out/paper"))
    parser.add_argument("--trees", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--drop", default="", help="features left out, comma-separated")
    args = parser.parse_args()
    sizes = sorted(int(s) for s in args.sizes.split(","))
    if args.test < 1 or sizes[0] < 1 or sizes[-1] > args.circuits - args.test:
        parser.error(f"--sizes: 1 to {args.circuits - args.test} training laps "
                     f"(--circuits {args.circuits} less --test {args.test})")  # fmt: skip
    print(f"load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    runs = [Run("racing", c, c, None) for c in range(args.circuits)]
    log, sim_s, simulated = campaign(runs, args.cache, args.workers)
    print(f"{len(log)} instances of {len(runs)} laps ({simulated} simulated in {sim_s:.0f} s)")
    base = from_log(log, target="kpi")
    drop = set(filter(None, args.drop.split(",")))
    if drop - set(base.feature_names):
        parser.error(f"--drop: no feature {sorted(drop - set(base.feature_names))} in the laps")
    base = base.select_features([f for f in base.feature_names if f not in drop])
    order = np.random.default_rng(args.seed).permutation(np.unique(base.run))
    test_runs, pool = order[: args.test], order[args.test :]
    n_test = int(np.isin(base.run, test_runs).sum())
    print(f"test laps: circuits {sorted(int(r) for r in test_runs)}, {n_test} instances")
    kpis = base.output_names
    for name, data in (("forest", base), ("forest +prev", previous_kpi_features(base, log.kpis))):
        rows = curve(data, test_runs, pool, sizes, args.trees, args.seed, args.jobs)
        print(f"\n{name}: skill on the test laps (log space for solve times and iterations)")
        table(["laps", "instances", *kpis, "AUC", "fit s"],
              [[r["laps"], r["instances"], *(r["skill"][k] for k in kpis), r["auc"], r["fit_s"]]
               for r in rows], width=15)  # fmt: skip
        if len(rows) > 1:
            a, b = rows[-2], rows[-1]
            doublings = np.log2(b["laps"] / a["laps"])
            gains = ", ".join(f"{k} {(b['skill'][k] - a['skill'][k]) / doublings:+.3f}"
                              for k in kpis)  # fmt: skip
            print(f"  gain per doubling of the laps, {a['laps']} -> {b['laps']}: {gains}")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
