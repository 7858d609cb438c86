"""KPI monitors: skill against the training mean, log-space forecasts in units, the chance
of missing the solve budget, previous-step KPIs, and formulas that cannot blow up."""

from __future__ import annotations

import numpy as np
import pytest
import sympy
from fixtures_learning import synthetic_log
from sklearn.metrics import roc_auc_score

from exampc.learning.dataset import Dataset, DatasetError, Normalizer, from_log
from exampc.learning.metrics import kpi_metrics, skill, to_log
from exampc.learning.monitor import MonitorForest, OverBudget, previous_kpi_features
from exampc.learning.symbolic import SymbolicRegressor, formula_function

NAMES = ("kpi_cost", "kpi_solve_time")


def _kpi_data(X, Y, run=None, t=None) -> Dataset:
    n = len(X)
    return Dataset(
        X=np.asarray(X, dtype=float),
        Y=np.asarray(Y, dtype=float),
        run=np.zeros(n, dtype=int) if run is None else np.asarray(run),
        t=np.arange(n) * 0.05 if t is None else np.asarray(t, dtype=float),
        feature_names=("input_a", "input_b"),
        output_names=NAMES,
        target="kpi",
    )


def test_skill_is_against_the_training_runs_mean_not_the_test_runs():
    rng = np.random.default_rng(0)
    Y_train = np.column_stack([rng.normal(5.0, 1.0, 400), rng.lognormal(-4.0, 0.5, 400)])
    Y_test = np.column_stack([rng.normal(6.0, 1.0, 300), rng.lognormal(-3.5, 0.5, 300)])
    test = _kpi_data(np.zeros((300, 2)), Y_test)
    y_norm = Normalizer().fit(Y_train)
    as_mean = kpi_metrics(test, np.tile(Y_train.mean(axis=0), (300, 1)), y_norm, Y_train)
    assert as_mean.skill_by_output["kpi_cost"] == pytest.approx(0.0, abs=1e-12)
    assert as_mean.log_outputs == ["kpi_solve_time"]
    # the test runs' own mean is closer to them than the training runs' mean: skill > 0
    own = kpi_metrics(test, np.tile(Y_test.mean(axis=0), (300, 1)), y_norm, Y_train)
    assert own.skill_by_output["kpi_cost"] > 0.3
    expected = skill(
        np.mean((Y_test[:, 0].mean() - Y_test[:, 0]) ** 2),
        np.mean((Y_train[:, 0].mean() - Y_test[:, 0]) ** 2),
    )
    assert own.skill_by_output["kpi_cost"] == pytest.approx(expected)
    assert own.skill_in_units_by_output["kpi_cost"] == pytest.approx(expected)
    # solve time is scored in log space, against the training runs' mean of the log
    shift = 0.01 * np.median(Y_train[:, 1])
    log_true, log_train = to_log(Y_test[:, 1], shift), to_log(Y_train[:, 1], shift)
    log_own = to_log(np.full(300, Y_test[:, 1].mean()), shift)
    expected_log = skill(
        np.mean((log_own - log_true) ** 2), np.mean((log_train.mean() - log_true) ** 2)
    )
    assert own.skill_by_output["kpi_solve_time"] == pytest.approx(expected_log)
    assert -np.inf < own.skill < 1.0


def _heavy_tailed_solves(n: int, seed: int):
    """Solve times (s) over three decades: a known function of feature a; failing solves
    (20 x longer) at a > 0.8."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 1.0, (n, 2))
    solve_time = 0.002 * np.exp(3.0 * X[:, 0]) * (1.0 + 0.02 * rng.normal(size=n))
    solve_time[X[:, 0] > 0.8] *= 20.0
    return X, np.column_stack([X[:, 1] ** 2, solve_time])


def test_log_space_monitor_answers_in_seconds():
    X, Y = _heavy_tailed_solves(3000, seed=1)
    monitor = MonitorForest(output_names=NAMES, n_estimators=10).fit(X, Y)
    assert monitor.logged_.tolist() == [False, True]
    X_new, Y_new = _heavy_tailed_solves(500, seed=2)
    pred = monitor.predict(X_new)
    assert pred.shape == (500, 2)
    ratio = pred[:, 1] / Y_new[:, 1]
    assert np.median(np.abs(np.log(ratio))) < 0.1  # seconds, within 10 %, over three decades
    learned = monitor.y_norm_.inverse_transform(monitor.predict_normalized(X_new))
    assert np.allclose(np.exp(learned[:, 1]) - monitor.shift_[0], pred[:, 1])
    assert np.allclose(learned[:, 0], pred[:, 0])  # the cost stays in units


def test_over_budget_chance_is_a_probability_that_ranks_a_known_boundary():
    X, Y = _heavy_tailed_solves(3000, seed=3)
    t = np.tile(np.arange(300) * 0.05, 10)  # 10 runs at a 50 ms control period
    run = np.repeat(np.arange(10), 300)
    classifier = OverBudget().fit(X, Y[:, 1], t, run)
    assert classifier.budget_ == pytest.approx(0.05)  # the control period by default
    X_new, Y_new = _heavy_tailed_solves(1000, seed=4)
    chance = classifier.predict_proba(X_new)[:, 1]
    assert ((chance >= 0.0) & (chance <= 1.0)).all()
    over = Y_new[:, 1] > 0.05  # 0.002 exp(3a) > 0.05 from a = 1.07: only the failing solves
    assert 0.1 < over.mean() < 0.3
    assert roc_auc_score(over, chance) > 0.97
    assert (chance[X_new[:, 0] > 0.9] > 0.5).all() and (chance[X_new[:, 0] < 0.7] < 0.5).all()
    # the trees averaged one by one give scikit-learn's own probabilities
    Z = classifier.x_norm_.transform(X_new)
    np.testing.assert_allclose(classifier.predict_proba(X_new), classifier.forest_.predict_proba(Z))
    small = OverBudget(max_leaf_nodes=16, n_estimators=5).fit(X, Y[:, 1], t, run)
    assert all(tree.get_n_leaves() <= 16 for tree in small.forest_.estimators_)
    # every training solve within budget: the chance is 0, not an error
    never = OverBudget(budget=10.0).fit(X, Y[:, 1])
    assert (never.predict_proba(X_new)[:, 1] == 0.0).all()


def _rare_slow_solves(n: int, seed: int):
    """Solve times with a rare slow class (about 0.4 %) whose chance rises with feature a
    alone (at most 2 %), among 29 noise features; and that true chance."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 1.0, (n, 30))
    chance = 0.02 / (1.0 + np.exp(-15.0 * (X[:, 0] - 0.8)))
    slow = rng.uniform(size=n) < chance
    return X, np.where(slow, 0.08, 0.01), chance


def test_the_over_budget_chance_of_a_rare_slow_class_ranks_near_the_true_chance():
    X, solve_time, _ = _rare_slow_solves(20_000, seed=2)
    X_new, solve_new, truth = _rare_slow_solves(20_000, seed=102)
    over = solve_new > 0.05
    best = roc_auc_score(over, truth)  # no ranking of the features does better (0.86)
    classifier = OverBudget(budget=0.05).fit(X, solve_time)
    assert 50 < (solve_time > 0.05).sum() < 120  # few solves over, as on racing laps
    assert roc_auc_score(over, classifier.predict_proba(X_new)[:, 1]) > best - 0.06  # 0.83
    # leaves of 5 samples alone: one solve over, weighed as hundreds, is a leaf of its own
    small_leaves = OverBudget(budget=0.05, min_weight_fraction_leaf=0.0).fit(X, solve_time)
    assert roc_auc_score(over, small_leaves.predict_proba(X_new)[:, 1]) < best - 0.1  # 0.73


def test_monitor_carries_the_over_budget_classifier_when_it_forecasts_solve_time():
    X, Y = _heavy_tailed_solves(1000, seed=5)
    monitor = MonitorForest(output_names=NAMES, n_estimators=5, budget=0.05).fit(X, Y)
    assert monitor.over_budget_.budget_ == 0.05
    cost_only = MonitorForest(output_names=("kpi_cost",), n_estimators=5).fit(X, Y[:, 0])
    assert cost_only.over_budget_ is None and cost_only.predict(X[:3]).shape == (3,)


def test_previous_kpis_are_the_previous_step_of_the_same_run():
    run = np.array([0, 0, 0, 1, 1])
    t = np.array([0.0, 0.1, 0.2, 0.0, 0.1])
    order = np.array([2, 0, 4, 1, 3])  # rows shuffled: the previous step is found by (run, t)
    data = _kpi_data(np.zeros((5, 2)), np.zeros((5, 2)), run[order], t[order])
    solve = np.array([1.0, 2.0, 3.0, 10.0, 20.0])[order]
    out = previous_kpi_features(data, {"solve_time": solve})
    assert out.feature_names[-1] == "prev_kpi_solve_time"
    prev = out.X[:, -1]
    expected = np.array([np.nan, 1.0, 2.0, np.nan, 10.0])[order]
    firsts = np.isnan(expected)
    assert np.array_equal(prev[~firsts], expected[~firsts])
    assert (prev[firsts] == np.median([1.0, 2.0, 10.0])).all()


def test_a_formula_that_explodes_off_its_range_is_clipped_and_flagged():
    x, y = sympy.symbols("input_a input_b", real=True)
    names = ("input_a", "input_b")
    exploding = formula_function(sympy.exp(40 * x**2) + y, names, [-1.0, 0.0], [1.0, 2.0])
    far = np.array([[30.0, 1.0], [-1e6, 5.0], [0.5, 1.0]])
    out = exploding(far)
    assert np.isfinite(out).all()
    assert out[0] == pytest.approx(np.exp(40.0) + 1.0) and out[1] == pytest.approx(np.exp(40) + 2)
    assert out[2] == pytest.approx(np.exp(10.0) + 1.0)  # inside: the formula itself
    rng = np.random.default_rng(6)
    X = rng.uniform(0.0, 1.0, (200, 2))
    model = SymbolicRegressor(
        backend="operon", feature_names=names, generations=20, population_size=100
    ).fit(X, np.exp(3.0 * X[:, 0]))
    off = np.array([[400.0, 0.5], [X[:, 0].max(), 0.5], [0.5, 0.5]])
    pred = model.predict(off)
    assert np.isfinite(pred).all() and pred[0] == pytest.approx(pred[1])
    assert model.out_of_range(off).tolist() == [True, False, False]


def test_a_formula_no_better_than_the_mean_on_validation_runs_is_rejected():
    rng = np.random.default_rng(7)
    X = rng.uniform(0.0, 1.0, (200, 2))
    X_val = rng.uniform(0.0, 1.0, (100, 2))
    budget = {"backend": "operon", "generations": 20, "population_size": 100}
    flipped = SymbolicRegressor(**budget).fit(X, X[:, 0], X_val, -X_val[:, 0])
    summary = flipped.validation_summary()
    assert flipped.rejected_ and summary["rejected"] and "no better" in summary["rejection"]
    assert summary["selected_on"] == "validation"
    assert all(f.validation_mse is not None for f in flipped.pareto_)
    same = SymbolicRegressor(**budget).fit(X, X[:, 0], X_val, X_val[:, 0])
    assert not same.rejected_ and "rejection" not in same.validation_summary()
    assert same.validation_summary()["selection_mse"] < 1e-3 * same.mean_mse_


def test_a_kpi_some_steps_lack_is_left_out_of_the_default_and_refused_by_name():
    log = synthetic_log(n_runs=4, steps=10)
    log.kpis["solve_cpu"] = np.where(np.arange(len(log)) % 3 == 0, np.nan, 0.01)
    assert "kpi_solve_cpu" not in from_log(log, target="kpi").output_names
    with pytest.raises(DatasetError, match="kpi_solve_cpu holds NaN"):
        from_log(log, target="kpi", kpis=["solve_cpu"])
    data = previous_kpi_features(from_log(log, target="kpi"), log.kpis)
    assert "prev_kpi_solve_cpu" not in data.feature_names and np.isfinite(data.X).all()
    log.kpis["solve_cpu"] = np.full(len(log), 0.01)  # timed on every step: forecast too
    assert "kpi_solve_cpu" in from_log(log, target="kpi").output_names


def test_a_forest_per_kpi_keeps_a_noisy_kpi_from_taking_the_others_splits():
    """Solve time that no feature explains (machine noise) shares no splits with the cost
    in a forest per KPI: the cost is forecast better than by one forest of both, and the
    compiled walk and SHAP give each KPI's own forest exactly."""
    from exampc.learning.explain import explain

    rng = np.random.default_rng(7)
    X = rng.uniform(-1.0, 1.0, (4000, 6))
    cost = np.sin(3.0 * X[:, 0]) + 0.5 * X[:, 1]
    noise = rng.lognormal(-4.0, 1.0, len(X))  # s, independent of every feature
    Y = np.column_stack([cost, noise])
    train, test = slice(0, 3000), slice(3000, None)
    fitted = {
        per: MonitorForest(output_names=NAMES, per_output=per, random_state=0).fit(
            X[train], Y[train]
        )
        for per in (False, True)
    }
    error = {
        per: np.mean((m.predict(X[test])[:, 0] - cost[test]) ** 2) for per, m in fitted.items()
    }
    assert error[True] < 0.5 * error[False], error
    monitor = fitted[True]
    assert len(monitor.forests_) == 2 and monitor.forest_ is None
    own = [f.predict(monitor.x_norm_.transform(X[test])) for f in monitor.forests_]
    np.testing.assert_allclose(
        monitor.predict_normalized(X[test]), np.column_stack(own), atol=1e-12
    )
    shap = explain(monitor, X[test][:40], output_names=NAMES)
    assert shap.additivity_error() < 1e-9
    assert shap.importance("kpi_cost")[0][0] == "x0"
    assert monitor.n_nodes_ == sum(
        t.tree_.node_count for f in monitor.forests_ for t in f.estimators_
    )
