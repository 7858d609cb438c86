"""Learning on SYNTHETIC logs (tests/fixtures_learning.py): known functions, checked recovery."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from fixtures_learning import LAYOUT, synthetic_kpis, synthetic_log, synthetic_plans

from exampc.closedloop import Observation
from exampc.hull import hull_matrices, resafe_penalty
from exampc.learning.dataset import DatasetError, Normalizer, from_log, split_by_run
from exampc.learning.forest import Forest
from exampc.learning.metrics import kpi_metrics, trajectory_metrics
from exampc.learning.monitor import (
    DomainIndicator,
    lookahead_error,
    lookahead_features,
    lookahead_forecast,
)
from exampc.learning.net import SequenceNet, bound_units, resafe_penalty_torch
from exampc.learning.warmstart import cases_from_run


@pytest.fixture(scope="module")
def log():
    return synthetic_log()


@pytest.fixture(scope="module")
def split(log):
    return split_by_run(from_log(log), seed=0)


@pytest.fixture(scope="module")
def y_norm(split):
    return Normalizer().fit(split.train.Y)


def test_split_is_by_run_and_near_64_16_20(log, split):
    parts = [set(np.unique(p.run)) for p in (split.train, split.validation, split.test)]
    assert not (parts[0] & parts[1]) and not (parts[0] & parts[2]) and not (parts[1] & parts[2])
    assert sum(len(p) for p in parts) == len(np.unique(log.run))
    n = len(log)
    assert [len(split.train), len(split.validation), len(split.test)] == pytest.approx(
        [0.64 * n, 0.16 * n, 0.20 * n], abs=0.04 * n
    )


def test_split_needs_three_runs(log):
    data = from_log(log)
    with pytest.raises(DatasetError, match="at least 3 runs"):
        split_by_run(data.subset(data.run < 2))


def test_normalizer_maps_training_columns_onto_minus_one_one(split):
    z = Normalizer().fit_transform(split.train.X)
    assert np.allclose(z.min(axis=0), -1) and np.allclose(z.max(axis=0), 1)
    norm = Normalizer().fit(split.train.Y)
    assert np.allclose(norm.inverse_transform(norm.transform(split.test.Y)), split.test.Y)


def test_kpi_dataset_names_its_outputs(log):
    data = from_log(log, target="kpi")
    assert data.output_names == ("kpi_cost", "kpi_solve_time", "kpi_sqp_iter")
    with pytest.raises(DatasetError, match="kpi_energy"):
        from_log(log, target="kpi", kpis=["energy"])


def test_forest_beats_the_mean_by_a_wide_margin_on_test_runs(split, y_norm):
    forest = Forest().fit(split.train.X, split.train.Y)
    mean = np.tile(split.train.Y.mean(axis=0), (len(split.test), 1))
    ours = trajectory_metrics(split.test, forest.predict(split.test.X), y_norm)
    base = trajectory_metrics(split.test, mean, y_norm)
    assert ours.coef_mse < 0.25 * base.coef_mse
    assert all(ours.rmse[v] < 0.5 * base.rmse[v] for v in ours.rmse)
    assert ours.nmpc_violating == 0  # the synthetic controller's own plans keep the bounds


def test_forest_size_is_bounded(split):
    small = Forest(max_leaf_nodes=16).fit(split.train.X, split.train.Y)
    assert small.n_nodes_ <= 20 * (2 * 16 - 1)


def test_forest_kpi_monitor_is_accurate_on_test_runs(log):
    s = split_by_run(from_log(log, target="kpi"), seed=0)
    monitor = Forest().fit(s.train.X, s.train.Y)
    result = kpi_metrics(s.test, monitor.predict(s.test.X), Normalizer().fit(s.train.Y), s.train.Y)
    assert max(result.normalized_mse.values()) < 0.02


def test_torch_resafe_penalty_equals_the_hull_definition():
    rng = np.random.default_rng(3)
    coefs = rng.normal(0, 1, (7, 2, LAYOUT.n_sections, LAYOUT.order + 1))
    lower, upper = np.array([-0.5, -np.inf]), np.array([0.5, 1.0])
    want = resafe_penalty(LAYOUT, coefs, lower, upper, eps_tol=0.01)
    got = resafe_penalty_torch(
        torch.as_tensor(coefs),
        torch.as_tensor(np.array(hull_matrices(LAYOUT))),
        torch.as_tensor(lower),
        torch.as_tensor(upper),
        0.01,
    )
    assert np.allclose(got.numpy(), want)


@pytest.fixture(scope="module")
def nets(split):
    lo, hi = split.train.bound_arrays()
    out = {}
    for loss in ("mse", "resafe"):
        net = SequenceNet(loss=loss, layout=LAYOUT, lower=lo, upper=hi, epochs=60)
        out[loss] = net.fit(split.train.X, split.train.Y, split.validation.X, split.validation.Y)
    return out


def test_resafe_net_violates_on_fewer_test_instances_than_mse_net(split, y_norm, nets):
    mse = trajectory_metrics(split.test, nets["mse"].predict(split.test.X), y_norm)
    resafe = trajectory_metrics(split.test, nets["resafe"].predict(split.test.X), y_norm)
    assert mse.violating > 0
    assert resafe.violating < 0.5 * mse.violating
    assert resafe.violation_max < mse.violation_max
    mean = np.tile(split.train.Y.mean(axis=0), (len(split.test), 1))
    assert resafe.coef_mse < 0.25 * trajectory_metrics(split.test, mean, y_norm).coef_mse


def test_resafe_penalty_scaled_per_bound_and_held_inside_by_the_margin():
    hull = torch.as_tensor(np.array(hull_matrices(LAYOUT)))
    on_bound = np.zeros((1, 2, LAYOUT.n_sections, LAYOUT.order + 1))
    on_bound[..., 0] = [[0.5], [6.0]]  # constant plans at the upper bounds of delta and vx
    lower, upper = np.array([-0.5, 0.0]), np.array([0.5, 6.0])
    unit = torch.as_tensor(bound_units(lower, upper))
    assert np.allclose(unit.numpy(), [0.5, 3.0])

    def penalty(coefs, margin=0.0, scaled=False):
        inset = margin * unit
        lo, hi = torch.as_tensor(lower) + inset, torch.as_tensor(upper) - inset
        return float(
            resafe_penalty_torch(
                torch.as_tensor(coefs), hull, lo, hi, 0.0, unit if scaled else None
            )[0]
        )

    assert penalty(on_bound) == 0.0
    # with a margin of 10 % of the half width, each of the 2 variables x sections x regions
    # exceeds by 0.1 half widths: 0.05 rad and 0.3 m/s, or 0.1 each when scaled
    regions = LAYOUT.n_sections * LAYOUT.n_regions
    assert np.isclose(penalty(on_bound, 0.1), regions * (0.05 + 0.3))
    assert np.isclose(penalty(on_bound, 0.1, scaled=True), regions * 2 * 0.1)


def test_label_free_penalty_inputs_leave_the_batches_of_the_mse_net(split):
    """With gamma = 0 the RESAFE net with label-free inputs trains as the MSE net: same seed,
    same batches (the label-free inputs come from a generator of their own), same loss."""
    lo, hi = split.train.bound_arrays()
    kw = dict(layout=LAYOUT, lower=lo, upper=hi, epochs=3, random_state=5)
    mse = SequenceNet(loss="mse", **kw).fit(split.train.X, split.train.Y)
    free = SequenceNet(loss="resafe", gamma=0.0, augment=1.0, noise=0.3, **kw)
    free.fit(split.train.X, split.train.Y)
    assert np.allclose(free.predict(split.test.X), mse.predict(split.test.X), atol=1e-5)
    # a warm-up over all epochs starts from gamma = 0: its first epoch is the MSE net's
    kw["epochs"] = 1
    first = SequenceNet(loss="mse", **kw).fit(split.train.X, split.train.Y)
    ramped = SequenceNet(loss="resafe", warmup=1.0, **kw).fit(split.train.X, split.train.Y)
    assert np.allclose(ramped.predict(split.test.X), first.predict(split.test.X), atol=1e-5)


def test_net_training_is_seeded_and_deterministic(split):
    kw = dict(layout=LAYOUT, epochs=3, random_state=7)
    a = SequenceNet(**kw).fit(split.train.X, split.train.Y).predict(split.test.X)
    b = SequenceNet(**kw).fit(split.train.X, split.train.Y).predict(split.test.X)
    c = SequenceNet(**{**kw, "random_state": 8}).fit(split.train.X, split.train.Y)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c.predict(split.test.X))


def test_resafe_loss_needs_bounds(split):
    with pytest.raises(ValueError, match="needs layout, lower and upper"):
        SequenceNet(loss="resafe", layout=LAYOUT, epochs=1).fit(split.train.X, split.train.Y)


def test_domain_indicator_flags_far_instances_and_keeps_test_runs(split):
    ind = DomainIndicator().fit(split.train.X, groups=split.train.run)
    assert ind.predict(split.test.X).mean() > 0.8
    far = split.test.X[:5] + 10 * (split.train.X.max(axis=0) - split.train.X.min(axis=0))
    check = ind.check(far)
    assert not check.in_domain.any() and check.out_of_range.all() and (check.ratio > 1).all()


def test_lookahead_features_follow_the_plan_and_hold_the_rest(split):
    X = split.test.X[:4]
    plans = synthetic_plans(X)
    times = np.array([0.5, 2.0])
    feature_map = {"input_vx": ("vx", 1.0), "input_refv_error": ("vx", -1.0)}
    ahead = lookahead_features(
        X, plans, LAYOUT, ("vx", "delta"), split.test.feature_names, feature_map, times
    )
    vref = np.clip(X[:, 0] + X[:, 1], 0, 6)
    vx_at = X[:, 0, None] + (vref - X[:, 0])[:, None] * times[None, :] / LAYOUT.horizon
    assert np.allclose(ahead[:, :, 0], vx_at)
    assert np.allclose(ahead[:, :, 0] + ahead[:, :, 1], (X[:, 0] + X[:, 1])[:, None])
    assert np.array_equal(ahead[:, :, 2:], np.repeat(X[:, None, 2:], 2, axis=1))


class _Exact:
    """The synthetic controller's own plan and cost as 'models' (no learning error)."""

    def __init__(self, fn):
        self.fn = fn

    def predict(self, X):
        return self.fn(np.asarray(X))


def test_lookahead_forecast_is_exact_now_and_error_is_paired_with_the_future_instance(log):
    kpi = from_log(log, target="kpi", kpis=["cost"])
    plans = from_log(log)
    approximator = _Exact(lambda X: synthetic_plans(X).reshape(len(X), -1))
    monitor = _Exact(lambda X: synthetic_kpis(X)["cost"][:, None])
    times = (0.0, 0.5)
    feature_map = {"input_vx": ("vx", 1.0), "input_refv_error": ("vx", -1.0)}
    forecast = lookahead_forecast(monitor, approximator, kpi, plans, feature_map, times)
    assert forecast.shape == (len(kpi), 2, 1)
    error = lookahead_error(forecast, kpi, times)
    assert error[0.0]["kpi_cost"] < 1e-12
    assert error[0.5]["kpi_cost"] > 0  # the synthetic features drift, the plan cannot know
    # a forecast that is the future value itself has no error at any lookahead
    ahead = np.stack([kpi.t + tau for tau in times], axis=1)[:, :, None]
    clock = replace(kpi, Y=kpi.t[:, None], output_names=("t",))
    assert all(v["t"] < 1e-9 for v in lookahead_error(ahead, clock, times).values())


def test_warm_start_cases_are_labelled_first_disturbed_or_steady():
    flags = [np.array([0.0, 1.0, 2.0, 0.0]), np.array([0.0, 1.1, 2.0, 0.0])]
    flags += [np.array([0.0, 1.2, 2.0, 1.0]), np.array([0.0, 1.3, 2.0, 1.0])]
    observations = [Observation(np.zeros(3), np.zeros(2), f) for f in flags]
    coefs = np.arange(4 * 6, dtype=float).reshape(4, 1, 2, 3)
    cases = cases_from_run(observations, coefs, disturbance=[3])
    assert [c.label for c in cases] == ["first step", "steady", "after disturbance", "steady"]
    assert cases[0].previous is None
    assert all(np.array_equal(c.previous, coefs[k]) for k, c in enumerate(cases[1:]))


def test_trajectory_dataset_drops_failed_solves_and_kpi_dataset_keeps_them(log):
    status = np.zeros(len(log), dtype=int)
    status[::10] = 3  # FAILED: the logged plan is the previous one shifted
    failed = replace(log, kpis={**log.kpis, "status": status})
    assert len(from_log(failed)) == len(log) - len(status[::10])
    assert len(from_log(failed, solved_only=False)) == len(log)
    assert len(from_log(failed, target="kpi")) == len(log)
    with pytest.raises(DatasetError, match="no instance"):
        from_log(replace(log, kpis={**log.kpis, "status": np.full(len(log), 3)}))


def test_skill_is_one_minus_the_ratio_to_the_mean_predictors_error():
    from exampc.learning.metrics import skill

    rng = np.random.default_rng(0)
    y = rng.normal(size=(200, 3))
    mean = y[:100].mean(axis=0)
    mse_mean = np.mean((y[100:] - mean) ** 2, axis=0)
    assert np.allclose(skill(mse_mean, mse_mean), 0.0)  # the mean itself: no skill
    assert np.allclose(skill(np.zeros(3), mse_mean), 1.0)  # exact: full skill
    assert np.all(skill(4 * mse_mean, mse_mean) < 0)  # worse than the mean: negative
    assert skill(0.0, 0.0) == 1.0 and skill(0.1, 0.0) == -np.inf


def test_a_coefficient_that_hardly_spreads_in_training_is_constant_to_the_metrics(split):
    """A coefficient pinned (to a bound, within a solver's tolerance) in the training runs:
    an error of 1e-4 on it leaves the per-coefficient skill where it is, where weighed by
    its spread (1e-6) it swamped the pooled figure; the same error on a coefficient that
    spreads is the error it is."""
    from exampc.learning.metrics import CONSTANT_SHARE

    tr, te = split.train, split.test
    n = te.layout.n_coef
    pinned, spread = n - 1, 0  # the first variable's last coefficient, and its first
    rng = np.random.default_rng(0)
    Y_tr, Y_te = tr.Y.copy(), te.Y.copy()
    Y_tr[:, pinned] = 1.0 + 1e-6 * rng.uniform(-1, 1, len(Y_tr))
    Y_te[:, pinned] = 1.0
    tr, te = replace(tr, Y=Y_tr), replace(te, Y=Y_te)
    y_norm = Normalizer().fit(tr.Y)
    share = y_norm.scale_[pinned] / y_norm.scale_[:n].max()
    assert share < CONSTANT_SHARE < y_norm.scale_[spread] / y_norm.scale_[:n].max()
    mean = tr.Y.mean(axis=0)
    exact = trajectory_metrics(te, te.Y, y_norm, mean)
    assert exact.skill == 1.0
    off = te.Y.copy()
    off[:, pinned] += 1e-4
    near = trajectory_metrics(te, off, y_norm, mean)
    assert near.skill > 0.999 and near.coef_mse < 1e-8
    off = te.Y.copy()
    off[:, spread] += 0.5 * y_norm.scale_[spread]
    far = trajectory_metrics(te, off, y_norm, mean)
    assert far.coef_mse == pytest.approx(0.25 / te.Y.shape[1], rel=1e-9) and far.skill < near.skill


def test_make_model_refuses_what_check_training_refuses(log):
    from exampc.learning.train import TrainingError, make_model

    plans, kpis = from_log(log), from_log(log, target="kpi")
    with pytest.raises(TrainingError, match="net-mse learns OL plans"):
        make_model("net-mse", kpis)
    with pytest.raises(TrainingError, match="symbolic regression learns KPIs"):
        make_model("symbolic", plans)
    with pytest.raises(TrainingError, match="learns one KPI"):
        make_model("symbolic", kpis)  # the synthetic log has more than one KPI
    with pytest.raises(TrainingError, match="algo must be one of"):
        make_model("boosting", plans)
    assert type(make_model("forest", plans)).__name__ == "Forest"


def test_the_compiled_walk_of_the_trees_gives_scikit_learn_s_numbers():
    import pickle

    from sklearn.ensemble import ExtraTreesRegressor, RandomForestClassifier

    from exampc.learning import flat
    from exampc.learning.flat import FlatForest

    assert flat._walk is not None  # numba is installed with the learning extra: compiled
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 5))
    Y = np.column_stack([np.sin(X[:, 0]) + X[:, 1], X[:, 2] * X[:, 3], X[:, 4] > 0])
    X[rng.random(X.shape) < 0.05] = np.nan  # missing values take each node's side
    Z = rng.normal(size=(60, 5))
    Z[::7, 2] = np.nan
    Z[::5] = X[::35][: len(Z[::5])]  # points on the training thresholds' sides exactly
    regressor = ExtraTreesRegressor(n_estimators=7, random_state=0).fit(X, Y)
    walked = FlatForest.of_regressor(regressor.estimators_)
    np.testing.assert_allclose(walked.mean(Z), regressor.predict(Z), rtol=0, atol=1e-12)
    np.testing.assert_allclose(walked._mean_by_tree(Z), regressor.predict(Z), atol=1e-12)
    classifier = RandomForestClassifier(n_estimators=9, random_state=0).fit(X, Y[:, 2] > 0)
    shares = FlatForest.of_classifier(classifier.estimators_, 1).mean(Z)[:, 0]
    np.testing.assert_allclose(shares, classifier.predict_proba(Z)[:, 1], atol=1e-12)
    assert 0.05 < shares.mean() < 0.95  # both classes predicted: not a constant

    forest = Forest(n_estimators=5).fit(X[:, :2].clip(-3, 3), Y[:, :2])  # no NaN: normalized
    before = forest.predict(Z[:, :2])
    assert "flat_" in forest.__dict__  # built by the first prediction
    again = pickle.loads(pickle.dumps(forest))
    assert "flat_" not in again.__dict__  # not stored in the artifact, rebuilt on use
    np.testing.assert_array_equal(again.predict(Z[:, :2]), before)
    forest.fit(X[:, :2].clip(-3, 3), -Y[:, :2])  # refitted: the walk follows the new trees
    np.testing.assert_allclose(forest.predict(Z[:, :2]), -before, atol=1e-9)
