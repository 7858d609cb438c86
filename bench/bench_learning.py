"""Learning benchmark: training cost and model size vs dataset size, latency, RESAFE, warm start.

Run: OMP_NUM_THREADS=1 python bench/bench_learning.py [--sizes 1000 10000 100000 | --sizes]
     [--scenarios 12] [--duration 15] [--seed 0] [--epochs 100] [--log campaign.parquet]
     [--resafe-only] [--gamma 1] [--margin M] [--scaled | --no-scaled] [--augment A] ...

1. Scaling (SYNTHETIC instances with the AVP output size: 10 features -> 10
   variables x 15 coefficients): forest fit time and artifact size, net time per
   epoch and artifact size, for each dataset size.
2. On a simulated AVP campaign (exampc.scenarios.avp, or --log to reuse one):
   predict + decode latency for one instance and a batch of 1000 next to the
   NMPC's median solve time (goal: >= 20x faster), SHAP latency per instance,
   MSE vs RESAFE net violations on the test runs, and warm-start SQP iterations
   (cold / shifted / approximate) on a held-out scenario.
4. --determinism [I ...]: only this, every step of scenarios I re-solved cold (IPOPT)
   and from its logged plan (SQP): is the plan a function of the features?
Timings are medians of --repeat runs. --resafe-only: only the MSE vs RESAFE
comparison (both nets: same seed, epochs and batches; the RESAFE options set
the RESAFE net, defaults those of SequenceNet), with the violating instances
on the training and validation runs beside the test runs.
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
from timing import timed

from exampc.learning import (
    Forest,
    Normalizer,
    SequenceNet,
    dump_model,
    from_log,
    lookahead_error,
    lookahead_forecast,
    split_by_run,
    trajectory_metrics,
)
from exampc.learning.explain import explain
from exampc.learning.warmstart import compare_warm_starts, recorded_cases, summarize
from exampc.logformat import STATE_FEATURES
from exampc.spline import SplineLayout, decode


def table(header: list[str], rows: list[list], width: int = 13) -> None:
    print("".join(f"{h:>{width}}" for h in header))
    for row in rows:
        cells = [f"{c:>{width}.4g}" if isinstance(c, float) else f"{c!s:>{width}}" for c in row]
        print("".join(cells))


def synthetic_instances(n: int, features: int, outputs: int, seed: int = 0):
    """SYNTHETIC smooth map features -> outputs, in runs of 100 near-copy instances."""
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-1, 1, (n // 100 + 1, features))
    X = np.repeat(centers, 100, axis=0)[:n] + rng.normal(0, 0.05, (n, features))
    W = rng.normal(0, 1, (features, outputs))
    return X, np.tanh(X @ W) + 0.01 * rng.normal(size=(n, outputs))


def scaling(sizes, features: int, variables: int, epochs: int) -> None:
    layout = SplineLayout(horizon=4.0, sections=3, order=4, regions=2)
    outputs = variables * layout.n_coef
    print(f"\n1. scaling on SYNTHETIC data: {features} features -> {outputs} outputs")
    rows = []
    for n in sizes:
        X, Y = synthetic_instances(n, features, outputs)
        start = time.perf_counter()
        forest = Forest().fit(X, Y)
        t_forest = time.perf_counter() - start
        start = time.perf_counter()
        net = SequenceNet(layout=layout, epochs=epochs).fit(X, Y)
        t_net = (time.perf_counter() - start) / epochs
        mb = [len(dump_model(m)) / 1e6 for m in (forest, net)]
        rows.append([n, t_forest, mb[0], t_net, mb[1]])
    table(["instances", "forest fit s", "forest MB", "net s/epoch", "net MB"], rows)


def campaign(args):
    from exampc.ingest import read_log
    from exampc.scenarios import avp

    if args.log:
        return read_log(args.log)
    start = time.perf_counter()
    log = avp.run_campaign(args.scenarios, args.duration, seed=args.seed, tuning="baseline")
    print(f"\nAVP campaign simulated in {time.perf_counter() - start:.0f} s")
    return log


def latency(models: dict, data, solve_time: float, repeat: int) -> None:
    layout = data.layout
    t = np.linspace(0, layout.horizon, 201)  # the 20 ms grid of the horizon
    one, batch = data.X[:1], data.X[np.arange(1000) % len(data.X)]
    print(f"\n2a. predict + decode, NMPC median solve time {solve_time * 1e3:.2f} ms")
    rows = []
    for name, model in models.items():

        def run(x, model=model):
            return decode(layout, data.coefs(model.predict(x)), t)

        (t1, _), (tb, _) = timed(lambda: run(one), repeat), timed(lambda: run(batch), repeat)
        rows.append([name, t1 * 1e3, f"{solve_time / t1:.0f}x", tb * 1e3, tb * 1e6 / 1000])
    table(["model", "1 inst ms", "vs NMPC", "1000 inst ms", "us per inst"], rows)


def warm_start(model, duration: float) -> None:
    from exampc.closedloop import ClosedLoop
    from exampc.nmpc import Nmpc
    from exampc.scenarios import avp
    from exampc.vehicle import AVP_PROTOTYPE
    from exampc.vehicle.plant import Plant

    scenario = avp.sample_scenarios(3, seed=12)[2]  # not in a campaign of seed 0 or 11
    ocp, solver, period = avp.avp_ocp(), avp.DEFAULT_SOLVER, avp.CONTROL_PERIOD
    # the steps come from the production loop (IPOPT bootstrap and rescue); the
    # comparison measures the SQP alone from each start
    production = Nmpc(ocp, solver, period, bootstrap=True, rescue=True)
    loop = ClosedLoop(Plant(AVP_PROTOTYPE, seed=scenario.seed), production)
    flags = tuple(f for f in avp.FEATURES if f.endswith("_on"))
    task = avp.AvpTask(scenario, avp.TUNINGS["baseline"])
    cases = recorded_cases(loop, task, avp.start_state(scenario), duration, flags)
    summary = summarize(compare_warm_starts(Nmpc(ocp, solver, period), model, cases))
    print(f"\n2d. SQP warm start on a held-out scenario ({len(cases)} steps), medians")
    rows = [[label, start, r["cases"], r["converged"], r["sqp_iter"], r["solve_time"] * 1e3]
            for (label, start), r in summary.items()]  # fmt: skip
    table(["step", "start", "cases", "converged", "SQP iter", "solve ms"], rows, width=18)


def determinism(scenarios: list[int], duration: float, seed: int) -> None:
    """Is the NMPC's plan a function of what it sees? Each step of the scenarios' closed loop
    solved again: by IPOPT from a cold start (the features alone), and by the SQP from the
    plan logged there (it must return that plan: the logged plans are converged solves)."""
    from exampc.closedloop import ClosedLoop
    from exampc.nmpc import Nmpc
    from exampc.scenarios import avp
    from exampc.vehicle import AVP_PROTOTYPE
    from exampc.vehicle.plant import Plant

    ocp, period = avp.avp_ocp(), avp.CONTROL_PERIOD
    production = Nmpc(ocp, avp.DEFAULT_SOLVER, period, bootstrap=True, rescue=True,
                      budget=avp.BUDGET, budget_clock=avp.BUDGET_CLOCK)  # fmt: skip
    cold = Nmpc(ocp, "ipopt", period)
    again = Nmpc(ocp, avp.DEFAULT_SOLVER, period, bootstrap=True)
    flags = [avp.FEATURES.index(f) for f in avp.FEATURES if f.endswith("_on")]
    logged, solved, obstacle = [], {"IPOPT cold": [], "SQP from the logged plan": []}, []
    for i in scenarios:
        scenario = avp.sample_scenarios(i + 1, seed)[i]
        loop = ClosedLoop(Plant(AVP_PROTOTYPE, seed=scenario.seed), production)
        task = avp.AvpTask(scenario, avp.TUNINGS["baseline"])
        cases = recorded_cases(loop, task, avp.start_state(scenario), duration, ())
        for case, after in itertools.pairwise(cases):
            plan = after.previous  # what the loop logged at this step
            for name, nmpc, guess in (("IPOPT cold", cold, None),
                                      ("SQP from the logged plan", again, plan)):  # fmt: skip
                nmpc.reset()
                solved[name].append(nmpc.solve(case.x0, case.params, guess=guess).coefs.ravel())
            logged.append(plan.ravel())
            obstacle.append(case.features[flags].sum() > 0)
    Y, obstacle = np.array(logged), np.array(obstacle)
    norm = Normalizer().fit(Y)
    spread = np.mean((norm.transform(Y) - norm.transform(Y).mean(axis=0)) ** 2)
    print(f"\n4. determinism: {len(Y)} steps of scenarios {scenarios} (seed {seed}, "
          f"{duration:g} s), {obstacle.mean():.0%} with an obstacle in view")  # fmt: skip
    rows = []
    for name, plans in solved.items():
        err = np.mean((norm.transform(np.array(plans)) - norm.transform(Y)) ** 2, axis=1)
        parts = [1 - err[m].mean() / spread if m.any() else None for m in (obstacle, ~obstacle)]
        rows.append([name, float(np.mean(err < 1e-4 * spread)), 1 - err.mean() / spread, *parts])
    print("    share of steps that give the logged plan; ceiling skill (1 - MSE / spread of the")
    print("    logged plans, per-coefficient normalized) of a learner that imitated this solve")
    table(["solve", "same plan", "skill", "obstacle", "no obstacle"], rows, width=26)


# AVP: the state features, and the distance to the spot shrinking as the relative progress s grows
AVP_FEATURE_MAP = {**STATE_FEATURES, "input_d_spot": ("s", -1.0)}
AHEAD_S = (0.5, 1.0, 2.0, 3.0)


def lookahead(log, split, approximator, plan_test) -> None:
    kpi = from_log(log, target="kpi", kpis=["cost", "solve_time"])
    train_runs, test_runs = np.unique(split.train.run), np.unique(split.test.run)
    train, test = kpi.subset(np.isin(kpi.run, train_runs)), kpi.subset(np.isin(kpi.run, test_runs))
    monitor = Forest().fit(train.X, train.Y)
    ahead = lookahead_error(
        lookahead_forecast(monitor, approximator, test, plan_test, AVP_FEATURE_MAP, AHEAD_S),
        test,
        AHEAD_S,
    )
    now = np.repeat(monitor.predict(test.X)[:, None], len(AHEAD_S), axis=1)
    held = lookahead_error(now, test, AHEAD_S)
    print("\n2e. KPI lookahead on test runs: RMSE along the plan vs with the features held")
    rows = [[tau, ahead[tau]["kpi_cost"], held[tau]["kpi_cost"],
             ahead[tau]["kpi_solve_time"] * 1e3, held[tau]["kpi_solve_time"] * 1e3]
            for tau in ahead]  # fmt: skip
    table(["ahead s", "cost plan", "cost held", "solve ms plan", "solve ms held"], rows, width=15)


def violations(models: dict, split) -> None:
    tr, va, te = split.train, split.validation, split.test
    y_norm = Normalizer().fit(tr.Y)
    rows = []
    for name, model in models.items():
        m = trajectory_metrics(te, model.predict(te.X), y_norm)
        seen = [trajectory_metrics(d, model.predict(d.X), y_norm).violating for d in (tr, va)]
        rows.append([name, m.coef_mse, m.violating, m.violation_max, m.violation_mean, *seen])
    rows.append(["NMPC itself", "", m.nmpc_violating, "", "", "", ""])
    print(f"\n2c. test runs, {len(te)} instances: continuous-time violations on dense samples")
    print(f"    (and violating instances of the {len(tr)} training, {len(va)} validation ones)")
    header = ["model", "coef MSE", "violating", "max excess", "mean excess", "on train", "on val"]
    table(header, rows)


FIDELITY_MODELS = {
    # name: (features, normalization, projected, Forest options)
    "forest paper features": ("paper", "coefficient", True, {"extra": True}),
    "forest all seen": ("all", "coefficient", True, {"extra": True}),
    "  unprojected": ("all", "coefficient", False, {"extra": True}),
    "  per variable": ("all", "variable", True, {"extra": True}),
    "  best splits": ("all", "coefficient", True, {}),
    "  best, per variable": ("all", "variable", True, {}),
    "  50 trees": ("all", "coefficient", True, {"extra": True, "n_estimators": 50}),
    "  leaf 1, 4000 leaves": ("all", "coefficient", True, {"extra": True, "min_samples_leaf": 1,
                                                          "max_leaf_nodes": 4000}),
}  # fmt: skip
NETS = ("mse", "resafe")


def fidelity(split, models: tuple[str, ...], nets: tuple[str, ...], epochs: int) -> None:
    """Skill of the approximate NMPC on the test runs: the paper's features against all the
    NMPC sees, the normalization of the coefficients, the projection, forest settings; the
    nets (all features, projected) with each normalization."""
    from exampc.learning.train import plan_space
    from exampc.scenarios import avp

    tr, va, te = split.train, split.validation, split.test
    y_norm, mean = Normalizer().fit(tr.Y), tr.Y.mean(axis=0)
    paper = [f for f in avp.PAPER_FEATURES if f in tr.feature_names]
    lo, hi = tr.bound_arrays()
    specs = {n: ("forest", *FIDELITY_MODELS[n]) for n in models}
    for loss in nets:
        for normalization in ("coefficient", "variable"):
            specs[f"net-{loss}, {normalization}"] = ("net", "all", normalization, True, loss)
    rows, by_var = [], []
    for name, (algo, features, normalization, projected, option) in specs.items():
        start = time.perf_counter()
        train = tr.select_features(paper) if features == "paper" else tr
        test = te.select_features(paper) if features == "paper" else te
        plan = plan_space(train, normalization)
        if algo == "forest":
            model = Forest(plan=plan, **option).fit(train.X, train.Y)
            pred = model.predict(test.X) if projected else model.predict_raw(test.X)
        else:
            model = SequenceNet(loss=option, layout=tr.layout, lower=lo, upper=hi, epochs=epochs,
                                plan=plan).fit(train.X, train.Y, va.X, va.Y)  # fmt: skip
            pred = model.predict(test.X)
        fit_s = time.perf_counter() - start
        m = trajectory_metrics(test, pred, y_norm, mean)
        orders = [m.skill_by_order[str(j)] for j in range(te.layout.order + 1)]
        rows.append([name, train.X.shape[1], m.skill, m.coef_mse, m.skill_variable,
                     m.coef_mse_variable, *orders, m.violating, fit_s])  # fmt: skip
        by_var.append([name, *(m.skill_by_variable[v] for v in te.variables)])
        rmse = ", ".join(f"{v} {k:.3f}" for v, k in m.rmse_skill.items())
        print(f"    {name}: skill of the decoded plan in units: {rmse}", flush=True)
    print(f"\n3. approximate NMPC fidelity on {len(te)} test instances ({len(np.unique(te.run))} "
          f"runs; skill against the {len(np.unique(tr.run))} training runs' mean)")  # fmt: skip
    order_cols = [f"order {j}" for j in range(te.layout.order + 1)]
    header = ["model", "features", "skill", "coef MSE", "skill var", "MSE var", *order_cols,
              "violating", "fit s"]  # fmt: skip
    table(header, rows, width=11)
    print("    skill by variable (per-coefficient normalization)")
    table(["model", *te.variables], by_var, width=11)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[1000, 10_000, 100_000])
    parser.add_argument("--features", type=int, default=10)
    parser.add_argument("--variables", type=int, default=10)
    parser.add_argument("--scaling-epochs", type=int, default=3)
    parser.add_argument("--scenarios", type=int, default=12)
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated campaign")
    parser.add_argument("--log", help="reuse a campaign log file instead of simulating one")
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--warm-duration", type=float, default=6.0)
    warm_models = ("forest", "net-mse", "net-resafe")
    parser.add_argument("--warm-model", choices=warm_models, default="forest")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--resafe-only", action="store_true", help="only MSE vs RESAFE nets")
    parser.add_argument(
        "--fidelity",
        nargs="*",
        choices=tuple(FIDELITY_MODELS),
        default=tuple(FIDELITY_MODELS),
        help="forest variants of the fidelity table (none: skip it)",
    )
    parser.add_argument("--fidelity-only", action="store_true", help="only the fidelity table")
    parser.add_argument("--determinism", type=int, nargs="*", default=None,
                        help="only re-solve the steps of these scenarios (seed --seed, "
                        "--duration s): is the plan a function of the features?")  # fmt: skip
    parser.add_argument(
        "--fidelity-nets", nargs="*", choices=NETS, default=(), help="nets in that table too"
    )
    defaults = SequenceNet().get_params()
    for name in ("gamma", "margin", "augment", "noise", "warmup"):
        parser.add_argument(f"--{name}", type=float, default=defaults[name])
    parser.add_argument(
        "--scaled", action=argparse.BooleanOptionalAction, default=defaults["scaled"]
    )
    args = parser.parse_args()
    resafe = {
        k: getattr(args, k) for k in ("gamma", "margin", "augment", "noise", "warmup", "scaled")
    }

    if args.determinism is not None:
        determinism(args.determinism or [3, 7], args.duration, args.seed)
        return
    if args.sizes:
        scaling(args.sizes, args.features, args.variables, args.scaling_epochs)
    log = campaign(args)
    data = from_log(log)
    split = split_by_run(data, seed=0)
    tr, va, te = split.train, split.validation, split.test
    print(f"\n2. AVP campaign: {len(log.runs)} runs, {len(log)} instances, {len(te)} on test runs")
    lo, hi = tr.bound_arrays()
    if args.fidelity or args.fidelity_nets:
        fidelity(split, tuple(args.fidelity), tuple(args.fidelity_nets), args.epochs)
    if args.fidelity_only:
        return
    models = {} if args.resafe_only else {"forest": Forest().fit(tr.X, tr.Y)}
    for loss in ("mse", "resafe"):
        options = resafe if loss == "resafe" else {}
        net = SequenceNet(
            loss=loss, layout=data.layout, lower=lo, upper=hi, epochs=args.epochs, **options
        )
        start = time.perf_counter()
        models[f"net-{loss}"] = net.fit(tr.X, tr.Y, va.X, va.Y)
        print(f"net-{loss} trained in {time.perf_counter() - start:.0f} s {options}")
    if args.resafe_only:
        violations(models, split)
        return
    latency(models, te, float(np.median(log.kpis["solve_time"])), args.repeat)

    forest = models["forest"]
    explain(forest, te.X[0])
    t_shap, _ = timed(lambda: explain(forest, te.X[1]), args.repeat)
    print(f"\n2b. SHAP of one instance, all {forest.n_outputs_} outputs: {t_shap * 1e3:.1f} ms")

    violations(models, split)
    lookahead(log, split, forest, te)
    warm_start(models[args.warm_model], args.warm_duration)


if __name__ == "__main__":
    main()
