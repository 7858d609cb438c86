"""SHAP, symbolic formulas, operating regions and artifacts on SYNTHETIC data, known answers."""

from __future__ import annotations

import re
import time
from itertools import pairwise

import numpy as np
import pytest
import sympy
from fixtures_learning import LAYOUT, synthetic_log

from exampc.learning.dataset import from_log, split_by_run
from exampc.learning.explain import ExplainError, along_plan, explain, tree_explainer
from exampc.learning.forest import Forest
from exampc.learning.monitor import DomainIndicator
from exampc.learning.net import SequenceNet
from exampc.learning.region import operating_region
from exampc.learning.serialize import (
    ArtifactError,
    dump_model,
    load_model,
    model_metadata,
    read_metadata,
)
from exampc.learning.symbolic import SymbolicError, SymbolicRegressor, julia_available


@pytest.fixture(scope="module")
def kpi_split():
    return split_by_run(from_log(synthetic_log(), target="kpi"), seed=0)


@pytest.fixture(scope="module")
def monitor(kpi_split):
    return Forest().fit(kpi_split.train.X, kpi_split.train.Y)


def test_shap_additivity_holds_in_physical_units(kpi_split, monitor):
    data = kpi_split.test
    exp = explain(monitor, data.X, data.feature_names, data.output_names)
    assert exp.values.shape == (len(data), len(data.feature_names), 3)
    scale = np.abs(data.Y).max()
    assert exp.additivity_error() < 1e-9 * scale
    assert np.allclose(exp.prediction, monitor.predict(data.X))


def test_shap_ranks_the_features_the_kpi_is_made_of(kpi_split, monitor):
    data = kpi_split.test
    exp = explain(monitor, data.X, data.feature_names, data.output_names)
    top_cost = {f for f, _ in exp.importance("kpi_cost")[:2]}
    assert top_cost == {"input_refv_error", "input_w"}  # cost = 3 e_v^2 + 10 w^2 + theta^2
    assert exp.importance("kpi_sqp_iter")[0][0] == "input_refv_error"
    assert sum(exp.share("kpi_cost").values()) == pytest.approx(1.0)
    bee = exp.beeswarm("kpi_solve_time")
    assert bee["shap"].shape == bee["feature"].shape == data.X.shape


def test_explainer_is_cached_per_model_and_one_instance_is_one_fast_call(kpi_split, monitor):
    assert tree_explainer(monitor) is tree_explainer(monitor)
    other = Forest(n_estimators=2).fit(kpi_split.train.X, kpi_split.train.Y)
    assert tree_explainer(other) is not tree_explainer(monitor)
    one = explain(monitor, kpi_split.test.X[0])
    assert one.values.shape == (1, 5, 3) and one.additivity_error() < 1e-9


def test_explain_refuses_what_it_cannot_explain(kpi_split, monitor):
    with pytest.raises(ExplainError, match="fitted Forest"):
        explain(Forest(), kpi_split.test.X)
    exp = explain(monitor, kpi_split.test.X[:3], output_names=("a", "b", "c"))
    with pytest.raises(ExplainError, match="no output 'd'"):
        exp.importance("d")


def _known_formula_data(seed: int = 0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2.0, 2.0, (400, 3))
    y = 0.02 + 0.01 * X[:, 0] ** 2 + 0.005 * X[:, 1]  # a solve time in s, say
    return X, y


@pytest.fixture(scope="module")
def formula_model():
    X, y = _known_formula_data()
    return SymbolicRegressor(backend="operon", feature_names=("a", "b", "c")).fit(X, y)


def test_symbolic_backend_recovers_a_known_formula_up_to_constants(formula_model):
    expr = sympy.expand(formula_model.formula_.expression)
    a, b = sympy.symbols("a b", real=True)
    assert expr.free_symbols == {a, b}
    poly = sympy.Poly(expr, a, b)
    assert set(poly.monoms()) == {(2, 0), (0, 1), (0, 0)}
    coef = {m: float(c) for m, c in zip(poly.monoms(), poly.coeffs(), strict=True)}
    assert coef[(2, 0)] == pytest.approx(0.01, rel=1e-2)
    assert coef[(0, 1)] == pytest.approx(0.005, rel=1e-2)
    assert coef[(0, 0)] == pytest.approx(0.02, rel=1e-2)
    latex = formula_model.formula_.latex
    assert r"\mathrm{a}^{2}" in latex  # feature names upright
    constants = re.findall(r"\d+\.\d+", latex)
    assert constants and all(len(c.replace(".", "").lstrip("0")) <= 4 for c in constants)


def test_symbolic_pareto_front_trades_complexity_for_loss(formula_model):
    front = formula_model.pareto_
    assert len(front) >= 2
    complexity = [f.complexity for f in front]
    loss = [f.loss for f in front]
    # a Pareto front: every step up in complexity buys a strictly lower loss
    assert all(a < b for a, b in pairwise(complexity)), complexity
    assert all(a > b for a, b in pairwise(loss)), loss
    assert formula_model.formula_ in front


def test_symbolic_backend_choice_never_imports_pysr_without_julia():
    if julia_available():
        pytest.skip("a Julia runtime is on PATH here")
    assert SymbolicRegressor()._backend() == "operon"
    with pytest.raises(SymbolicError, match=r"needs a Julia runtime.*exampc\[pysr\]"):
        SymbolicRegressor(backend="pysr").fit(np.zeros((3, 1)), np.zeros(3))


def test_operating_region_of_a_recovered_formula_matches_the_analytic_region(formula_model):
    budget = 0.04
    region = operating_region(
        formula_model.predict,
        ("a", "b", "c"),
        budget,
        ranges={"a": (-2.0, 2.0), "b": (-2.0, 2.0)},
        held={"c": 0.3},
    )
    a, b = np.meshgrid(region.axes["a"], region.axes["b"], indexing="ij")
    analytic = 0.02 + 0.01 * a**2 + 0.005 * b <= budget
    assert region.within.shape == (101, 101)
    assert np.mean(region.within == analytic) > 0.99
    assert 0.2 < region.fraction_within < 0.9


def test_operating_region_of_the_exact_formula_is_exact():
    def kpi(X):
        return X[:, 0] ** 2 + X[:, 2] ** 2

    region = operating_region(kpi, ("x", "y", "z"), 1.0, {"x": (-1, 1), "z": (-1, 1)}, {"y": 5.0})
    x, z = np.meshgrid(region.axes["x"], region.axes["z"], indexing="ij")
    assert np.array_equal(region.within, x**2 + z**2 <= 1.0)
    assert region.held == {"y": 5.0}
    one = operating_region(kpi, ("x", "y", "z"), 0.25, {"x": (-1, 1)}, {"y": 0.0, "z": 0.0})
    assert np.array_equal(one.within, np.abs(one.axes["x"]) <= 0.5)
    with pytest.raises(ValueError, match="held values"):
        operating_region(kpi, ("x", "y", "z"), 1.0, {"x": (-1, 1)}, {"y": 0.0})


def test_artifacts_round_trip_every_kind(kpi_split, monitor, formula_model):
    X = kpi_split.test.X
    traj = split_by_run(from_log(synthetic_log(n_runs=6, steps=20)), seed=0)
    lo, hi = traj.train.bound_arrays()
    net = SequenceNet(loss="resafe", layout=LAYOUT, lower=lo, upper=hi, epochs=2)
    net.fit(traj.train.X, traj.train.Y)
    domain = DomainIndicator().fit(kpi_split.train.X, groups=kpi_split.train.run)
    meta = model_metadata(kpi_split.train, {"normalized_mse": 1e-3})
    for model, x in ((monitor, X), (net, traj.test.X), (formula_model, X[:, :3]), (domain, X)):
        blob = dump_model(model, meta)
        back, back_meta = load_model(blob)
        assert type(back) is type(model)
        assert np.array_equal(back.predict(x), model.predict(x))
        assert back_meta == meta
    assert read_metadata(blob)["kind"] == "DomainIndicator"
    assert read_metadata(dump_model(net))["kind"] == "SequenceNet"
    # A formula of the Pareto front that diverged on the validation runs (inf) is stored
    # with a null MSE, not refused as JSON that is not.
    diverged = {"pareto": [{"validation_mse": np.inf, "validation_diverged": True}]}
    meta = model_metadata(kpi_split.train, {"normalized_mse": np.nan, **diverged})
    _, back_meta = load_model(dump_model(formula_model, meta))
    assert back_meta["metrics"] == {
        "normalized_mse": None,
        "pareto": [{"validation_mse": None, "validation_diverged": True}],
    }
    with pytest.raises(ArtifactError, match="not an ExAMPC model"):
        load_model(b"\x80\x04 anything else")


def test_tree_explanation_of_one_instance_is_fast_after_the_first(monitor, kpi_split):
    explain(monitor, kpi_split.test.X[0])
    start = time.perf_counter()
    explain(monitor, kpi_split.test.X[1])
    assert time.perf_counter() - start < 5.0  # a sanity bound, not a speed goal (bench/)


def test_shap_along_the_plan_is_additive_and_follows_the_pinned_start():
    log = synthetic_log()
    data = from_log(log)
    s = split_by_run(data, seed=0)
    forest = Forest().fit(s.train.X, s.train.Y)
    exp = explain(forest, s.test.X, data.feature_names, data.output_names)
    times = np.array([0.0, 4.0])
    steer = along_plan(exp, LAYOUT, data.variables, "delta", times)
    assert steer.output_names == ("delta@0", "delta@4")
    assert steer.additivity_error() < 1e-9
    # the synthetic plan starts at input_steer and ends at the target set by w and theta
    assert steer.importance("delta@0")[0][0] == "input_steer"
    assert steer.importance("delta@4")[0][0] == "input_w"
