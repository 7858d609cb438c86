"""The paper's table, reproduced: its AVP dataset, racing laps, every model, its figures and ours.

Run: OMP_NUM_THREADS=1 python bench/bench_paper.py [--quick] [--scenarios 200] [--duration 60]
     [--circuits 4] [--racing-duration S] [--epochs 200] [--workers 1] [--cache out/paper]
     [--only AVP|racing]

The paper's dataset: 200 AVP scenarios of 60 s (a run ends when parked, as the
scenarios do), and racing laps, here one lap on each of >= 4 built-in circuits
(--racing-duration cuts them short). Every closed-loop run is cached on disk as
Parquet under --cache, keyed by what it depends on, so a rerun simulates only
what is missing. --quick: 12 AVP scenarios of 20 s, 15 s of 4 circuits, 30
epochs, a small symbolic search: minutes, not hours; the figures are then of a
small dataset and say little about the paper's scale.

Trained on each dataset, split 64/16/20 by run: the approximate NMPC (forest,
MSE net, RESAFE net with the paper's exact loss: margin 0 and no label-free
augmentation, and with the service's defaults), the KPI monitors (forest in
log space, with and without the previous step's KPIs; the forest on raw KPIs;
symbolic regression per KPI, chosen on the validation runs; the forest without
the start's residuals, `START_FEATURES`, with and without the previous KPIs), and the chance
of missing the solve budget (the control period). Printed: the paper's figure
beside ours, skill (1 - MSE / MSE of the training runs' mean) everywhere,
and the wall time of every stage. Violations are counted on every test instance and on
those whose measured start lies inside the bounds: a plan starts at the measured state, so
no model can keep the bounds on an instance that starts outside them (on racing, a car
past its soft bound on w, in the track's margin).
"""

from __future__ import annotations

import argparse
import importlib
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from exampc.hull import dense_violation
from exampc.learning.dataset import Normalizer, from_log, split_by_run
from exampc.learning.metrics import kpi_metrics, skill, trajectory_metrics
from exampc.learning.monitor import MonitorForest, previous_kpi_features
from exampc.learning.symbolic import SymbolicRegressor
from exampc.learning.train import make_model, over_budget_metrics
from exampc.logformat import ClosedLoopLog
from exampc.nmpc.controller import START_FEATURES
from exampc.spline import decode

# The paper's figures (exampc-paper.tex, AVP): coefficient MSE, violating test instances
# of 57 632, violation magnitude reduction, monitor MSE of K1 and K2 pooled.
PAPER = {
    "coef_mse net-mse": 1.7e-4,
    "coef_mse net-resafe": 2.0e-4,
    "violating net-mse": 8113,
    "violating net-resafe": 556,
    "test instances": 57632,
    "violation reduction %": 93.0,
    "magnitude reduction %": 99.94,
    "monitor mse forest": 1.8e-4,
    "monitor mse symbolic": 2.3e-3,
}
# The paper's RESAFE loss: L_MSE + gamma max(0, g - eps_tol), on the training batches only.
PAPER_RESAFE = {"margin": 0.0, "augment": 0.0, "eps_tol": 0.0, "gamma": 1.0}
SAMPLES = 50  # per section, where the bounds are checked


@dataclass(frozen=True)
class Run:
    """One closed-loop run to simulate (or read from the cache)."""

    kind: str  # "avp" or "racing"
    index: int  # AVP scenario id of the campaign / built-in circuit seed
    seed: int
    duration: float | None  # s; racing None: one whole lap

    def path(self, cache: Path) -> Path:
        length = "lap" if self.duration is None else f"{self.duration:g}s"
        return cache / f"{self.kind}-seed{self.seed}-{self.index}-{length}.parquet"


def simulate(run: Run) -> ClosedLoopLog:
    if run.kind == "avp":
        from exampc.scenarios import avp

        scenario = avp.sample_scenarios(run.index + 1, run.seed)[run.index]
        return avp.simulate(scenario, "baseline", run.duration)
    from exampc.scenarios.racing import race
    from exampc.tracks import builtin_track

    return race(builtin_track(run.index), laps=1.0, seed=run.seed, duration=run.duration,
                run_id=run.index)  # fmt: skip


def cached(run: Run, cache: Path) -> tuple[ClosedLoopLog, float]:
    """The run's log, simulated and written to the cache when missing; simulation s (0 if read)."""
    from exampc.ingest import read_log

    path = run.path(cache)
    if path.exists():
        return read_log(path), 0.0
    start = time.perf_counter()
    log = simulate(run)
    elapsed = time.perf_counter() - start
    tmp = path.with_suffix(".tmp.parquet")
    log.write_parquet(tmp)
    os.replace(tmp, path)  # a run cut short never leaves a half-written cache file
    return read_log(path), elapsed


def campaign(runs: list[Run], cache: Path, workers: int) -> tuple[ClosedLoopLog, float, int]:
    """The merged log of the runs, the simulation CPU-side seconds summed, runs simulated."""
    from exampc.scenarios.avp import merge

    cache.mkdir(parents=True, exist_ok=True)
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            results = list(pool.map(cached, runs, [cache] * len(runs)))
    else:
        results = [cached(r, cache) for r in runs]
    simulated = sum(1 for _, s in results if s > 0)
    return merge([log for log, _ in results]), sum(s for _, s in results), simulated


def table(header: list[str], rows: list[list], width: int = 14) -> None:
    print("".join(f"{h:>{width}}" for h in header))
    for row in rows:
        cells = []
        for c in row:
            if isinstance(c, float):
                cells.append(f"{c:>{width}.4g}")
            else:
                cells.append(f"{'-' if c is None else c!s:>{width}}")
        print("".join(cells))


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def approximations(log: ClosedLoopLog, args, stages: dict) -> dict:
    """Forest, MSE net, RESAFE net (paper's loss and service default) on the trajectory."""
    data = from_log(log, target="trajectory")
    split = split_by_run(data, seed=args.seed)
    tr, te = split.train, split.test
    y_norm = Normalizer().fit(tr.Y)
    mean = trajectory_metrics(te, np.tile(tr.Y.mean(axis=0), (len(te), 1)), y_norm)
    variants = {
        "forest": ("forest", {}),
        "net-mse": ("net-mse", {}),
        "net-resafe paper": ("net-resafe", PAPER_RESAFE),
        "net-resafe default": ("net-resafe", {}),
    }
    # the NMPC's own plans: where its soft constraints let them leave the bounds
    out = {"instances": len(te), "mean": mean,
           "NMPC itself": _scored(te, te.Y, y_norm, mean),
           "starting outside": int(_starts_outside(te).sum())}  # fmt: skip
    # ablations of the forest's features: the paper's named features only; and the previous
    # plan (the NMPC's warm start) added
    module = importlib.import_module(f"exampc.scenarios.{args.label.lower()}")
    paper = [f for f in module.PAPER_FEATURES if f in tr.feature_names]
    warm = split_by_run(from_log(log, target="trajectory", previous_plan=True), seed=args.seed)
    ablations = {
        "forest paper features": (tr.select_features(paper), te.select_features(paper)),
        "forest +previous plan": (warm.train, warm.test),
    }
    for name, (a_tr, a_te) in ablations.items():
        model = make_model("forest", a_tr, seed=args.seed, trees=args.trees)
        _, fit_s = timed(lambda m=model, a=a_tr: m.fit(a.X, a.Y))
        stages[f"{args.label} train {name}"] = fit_s
        out[name] = _scored(a_te, model.predict(a_te.X), y_norm, mean)
    # the nets warm-started too: the correction to the previous plan moved on
    warm_variants = {f"{n} +previous plan": v for n, v in variants.items() if n != "forest"}
    for name, (algo, params) in {**variants, **warm_variants}.items():
        part = warm if name.endswith("+previous plan") else split
        model = make_model(algo, part.train, seed=args.seed, epochs=args.epochs, trees=args.trees)
        model.set_params(**params)
        p_tr, p_va, p_te = part.train, part.validation, part.test
        if algo == "forest":
            _, fit_s = timed(lambda m=model, d=p_tr: m.fit(d.X, d.Y))
        else:
            _, fit_s = timed(lambda m=model, d=p_tr, v=p_va: m.fit(d.X, d.Y, v.X, v.Y))
        stages[f"{args.label} train {name}"] = fit_s
        out[name] = _scored(p_te, model.predict(p_te.X), y_norm, mean)
    return out


def _starts_outside(data) -> np.ndarray:
    """(n,) the instances whose plan (the NMPC's) starts outside a bound: the measured state."""
    lo, hi = data.bound_arrays()
    start = decode(data.layout, data.coefs(), np.array([0.0]))[..., 0]  # (n, variables)
    return ((start < lo - 1e-9) | (start > hi + 1e-9)).any(axis=1)


def _scored(data, predicted, y_norm, mean) -> dict:
    """Metrics of predicted plans, and the violating count of the instances starting inside."""
    metrics = trajectory_metrics(data, predicted, y_norm, samples_per_section=SAMPLES)
    inside = ~_starts_outside(data)
    count, total = 0, 0.0
    if inside.any():
        lo, hi = data.bound_arrays()
        viol = dense_violation(data.layout, data.coefs(predicted)[inside], lo, hi, SAMPLES)
        mags = viol.magnitude[viol.violated]
        count, total = viol.count, viol.count * (float(mags.mean()) if mags.size else 0.0)
    return {
        "metrics": metrics,
        "skill": float(skill(metrics.coef_mse, mean.coef_mse)),
        "total_violation": metrics.violating * metrics.violation_mean,
        "violating_inside": count,
        "total_violation_inside": total,
    }


def monitors(log: ClosedLoopLog, args, stages: dict) -> dict:
    """KPI monitors: forest (log space, +previous KPIs, raw) and symbolic regression per KPI."""
    base = from_log(log, target="kpi")
    out = {"kpis": base.output_names}
    # the ablation of the start's residuals (known before the solve, `START_FEATURES`)
    unstarted = base.select_features([f for f in base.feature_names if f not in START_FEATURES])
    variants = {
        "forest": (base, {}),
        "forest +prev": (previous_kpi_features(base, log.kpis), {}),
        "forest raw": (base, {"log_outputs": ()}),
        "forest -start": (unstarted, {}),
        "forest +prev -start": (previous_kpi_features(unstarted, log.kpis), {}),
    }
    for name, (data, params) in variants.items():
        split = split_by_run(data, seed=args.seed)
        tr, te = split.train, split.test
        model = MonitorForest(
            output_names=data.output_names, n_estimators=args.trees, random_state=args.seed
        ).set_params(**params)
        _, fit_s = timed(lambda m=model, tr=tr: m.fit(tr.X, tr.Y, tr.t, tr.run))
        stages[f"{args.label} train monitor {name}"] = fit_s
        y_norm = Normalizer().fit(tr.Y)
        out[name] = {
            "metrics": kpi_metrics(te, model.predict(te.X), y_norm, tr.Y),
            "over_budget": over_budget_metrics(model, te),
        }
        if "kpi_solve_cpu" in te.output_names:  # the same budget against CPU time
            out[name]["over_budget_cpu"] = over_budget_metrics(model, te, "kpi_solve_cpu")["auc"]
    split = split_by_run(base, seed=args.seed)
    tr, va, te = split.train, split.validation, split.test
    out["symbolic"] = {}
    for j, kpi in enumerate(base.output_names):
        if kpi not in ("kpi_cost", "kpi_solve_time", "kpi_solve_cpu"):
            continue
        sr = SymbolicRegressor(
            backend="operon",
            feature_names=base.feature_names,
            generations=args.generations,
            population_size=args.population,
            random_state=args.seed,
        )
        _, fit_s = timed(lambda sr=sr, j=j: sr.fit(tr.X, tr.Y[:, j], va.X, va.Y[:, j]))
        stages[f"{args.label} train symbolic {kpi}"] = fit_s
        one = replace(te, Y=te.Y[:, [j]], output_names=(kpi,))
        norm = Normalizer().fit(tr.Y[:, [j]])
        out["symbolic"][kpi] = {
            "metrics": kpi_metrics(one, sr.predict(te.X), norm, tr.Y[:, [j]]),
            "rejected": sr.rejected_,
            "formula": str(sr.formula_),
        }
    return out


def report_approx(name: str, a: dict) -> None:
    print(f"\n{name}: approximate NMPC on {a['instances']} test instances"
          + (f" (paper: {PAPER['test instances']})" if name == "AVP" else ""))  # fmt: skip
    rows = []
    models = ("forest", "forest paper features", "forest +previous plan", "net-mse",
              "net-resafe paper", "net-resafe default", "net-mse +previous plan",
              "net-resafe paper +previous plan", "net-resafe default +previous plan")  # fmt: skip
    for model in models:
        m = a[model]["metrics"]
        algo = model.split(" ")[0]  # the paper's figures are of its AVP dataset only
        paper = PAPER.get(f"coef_mse {algo}") if name == "AVP" else None
        label = model.replace("forest ", "  ")  # the ablations indented under the forest
        viol = PAPER.get(f"violating {algo}") if name == "AVP" else None
        rows.append([label, m.coef_mse, paper, a[model]["skill"], m.violating, viol,
                     m.violation_max, a[model]["total_violation"], a[model]["violating_inside"],
                     a[model]["total_violation_inside"]])  # fmt: skip
    nmpc = a["NMPC itself"]
    rows.append(["NMPC itself", 0.0, None, 1.0, nmpc["metrics"].violating, None,
                 nmpc["metrics"].violation_max, nmpc["total_violation"],
                 nmpc["violating_inside"], nmpc["total_violation_inside"]])  # fmt: skip
    rows.append(["mean", a["mean"].coef_mse, None, 0.0, a["mean"].violating, None,
                 a["mean"].violation_max, None, None, None])  # fmt: skip
    table(["model", "coef MSE", "paper", "skill", "violating", "paper", "max exceed",
           "total exceed", "inside: viol", "exceed"], rows)  # fmt: skip
    print(f"  {a['starting outside']} test instances start outside a bound (inside: the others)")
    for variant in ("net-resafe paper", "net-resafe default", "net-resafe paper +previous plan",
                    "net-resafe default +previous plan"):  # fmt: skip
        mse = a["net-mse +previous plan" if variant.endswith("+previous plan") else "net-mse"]
        r = a[variant]
        fewer = 100 * (1 - r["metrics"].violating / max(mse["metrics"].violating, 1))
        smaller = 100 * (1 - r["total_violation"] / mse["total_violation"]) if mse[
            "total_violation"] else None  # fmt: skip
        ratio = r["metrics"].coef_mse / mse["metrics"].coef_mse
        fewer_in = 100 * (1 - r["violating_inside"] / max(mse["violating_inside"], 1))
        total_in = mse["total_violation_inside"]
        smaller_in = (
            f"{100 * (1 - r['total_violation_inside'] / total_in):.2f}" if total_in else "-"
        )
        paper = ("", "")
        if name == "AVP":
            keys = ("violation reduction %", "magnitude reduction %")
            paper = tuple(f" (paper {PAPER[k]:g} %)" for k in keys)
        against = "net-mse" + (" +previous plan" if variant.endswith("plan") else "")
        print(f"  {variant} vs {against}: {fewer:.1f} % fewer violating{paper[0]}, magnitude "
              f"{'-' if smaller is None else f'{smaller:.2f}'} % smaller{paper[1]}, "
              f"coef MSE x{ratio:.2f}; starting inside: {fewer_in:.1f} % fewer, magnitude "
              f"{smaller_in} % smaller")  # fmt: skip


def report_monitors(name: str, m: dict) -> None:
    print(f"\n{name}: KPI monitors on the test runs (skill: log space for {LOGGED})")
    rows = []
    for kpi in m["kpis"]:
        row = [kpi]
        for variant in ("forest", "forest +prev", "forest raw"):
            k = m[variant]["metrics"]
            row += [k.normalized_mse[kpi], k.skill_by_output[kpi]]
        sr = m["symbolic"].get(kpi)
        row += [None, None, None] if sr is None else [
            sr["metrics"].normalized_mse[kpi], sr["metrics"].skill_by_output[kpi],
            "rejected" if sr["rejected"] else "kept"]  # fmt: skip
        rows.append(row)
    table(["kpi", "forest nMSE", "skill", "+prev nMSE", "skill", "raw nMSE", "skill",
           "SR nMSE", "skill", "SR"], rows, width=12)  # fmt: skip
    print("  without the start's residuals (START_FEATURES), skill:")
    for kpi in m["kpis"]:
        alone, prev = (m[v]["metrics"].skill_by_output[kpi] for v in ("forest -start",
                       "forest +prev -start"))  # fmt: skip
        print(f"    {kpi}: {alone:.3f}, +prev {prev:.3f}")
    if name == "AVP":  # the paper's monitor figures are of its AVP dataset
        print(
            f"  paper (K1 cost and K2 solve time pooled): forest MSE "
            f"{PAPER['monitor mse forest']:g}, SR MSE {PAPER['monitor mse symbolic']:g}"
        )
    for variant in ("forest", "forest +prev"):
        ob = m[variant]["over_budget"]
        if ob is None:
            continue
        auc = "-" if ob["auc"] is None else f"{ob['auc']:.3f}"
        cpu = m[variant].get("over_budget_cpu")
        cpu = "" if cpu is None else f", against CPU time {cpu:.3f}"
        print(
            f"  over budget {ob['budget'] * 1e3:.0f} ms ({variant}): AUC {auc}{cpu}, "
            f"{100 * ob['over_fraction']:.1f} % of test solves over"
        )
    for kpi, sr in m["symbolic"].items():
        print(f"  SR {kpi}: {sr['formula'][:120]}")


LOGGED = "solve times and iterations"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="minutes: a small dataset")
    parser.add_argument("--scenarios", type=int, default=200)
    parser.add_argument("--duration", type=float, default=60.0, help="s per AVP scenario")
    parser.add_argument("--circuits", type=int, default=4, help="built-in circuits, >= 4")
    parser.add_argument("--racing-duration", type=float, default=None, help="s (default a lap)")
    parser.add_argument("--epochs", type=int, default=200)
    parser.add_argument("--trees", type=int, default=20)
    parser.add_argument("--generations", type=int, default=200)
    parser.add_argument("--population", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1, help="processes that simulate")
    parser.add_argument("--cache", type=Path, default=Path("out/paper"))
    parser.add_argument("--only", choices=["AVP", "racing"], help="one dataset of the two")
    args = parser.parse_args()
    if args.quick:
        args.scenarios, args.duration, args.racing_duration = 12, 20.0, 15.0
        args.epochs, args.generations, args.population = 30, 30, 200
    if args.circuits < 4:
        parser.error("--circuits: the paper's comparison needs at least 4 circuits")
    print(f"load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    stages: dict[str, float] = {}
    datasets = {
        "AVP": [Run("avp", i, args.seed, args.duration) for i in range(args.scenarios)],
        "racing": [Run("racing", c, c, args.racing_duration) for c in range(args.circuits)],
    }
    for label, runs in datasets.items():
        if args.only not in (None, label):
            continue
        (log, sim_s, simulated), wall = timed(lambda r=runs: campaign(r, args.cache, args.workers))
        stages[f"{label} simulate ({simulated} of {len(runs)} runs new)"] = wall
        print(f"\n{label}: {len(log)} instances of {len(runs)} runs "
              f"({simulated} simulated in {sim_s:.0f} s, the rest from {args.cache})")  # fmt: skip
        args.label = label
        report_approx(label, approximations(log, args, stages))
        report_monitors(label, monitors(log, args, stages))
    print("\nwall time per stage (s)")
    table(["s", "stage"], [[s, name] for name, s in stages.items()], width=10)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
