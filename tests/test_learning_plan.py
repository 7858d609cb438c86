"""The plans' space (exampc.learning.plan): continuity, known starts, the relative frame,
and skill against the training runs' mean, on SYNTHETIC logs (tests/fixtures_learning.py)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from fixtures_learning import LAYOUT, synthetic_log
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from exampc.learning.dataset import Normalizer, from_log, split_by_run
from exampc.learning.explain import explain
from exampc.learning.forest import Forest
from exampc.learning.metrics import skill, trajectory_metrics
from exampc.learning.net import SequenceNet
from exampc.learning.plan import PlanError, PlanSpace, from_relative, origin, to_relative
from exampc.learning.serialize import dump_model, load_model
from exampc.learning.train import plan_space
from exampc.spline import basis_matrix, continuity_matrix, fit


@pytest.fixture(scope="module")
def split():
    return split_by_run(from_log(synthetic_log(n_runs=12, steps=40)), seed=0)


def joins(coefs: np.ndarray) -> np.ndarray:
    """Jumps (n, V, joints) of plans (n, V, S, M + 1) at the section joints."""
    flat = coefs.reshape(*coefs.shape[:2], -1)
    return flat @ continuity_matrix(LAYOUT, 0).T


def test_the_space_pins_the_starts_the_training_plans_hold(split):
    space = plan_space(split.train)
    names = split.train.feature_names
    # the synthetic controller's vx and steering plans start at input_vx and input_steer
    assert space.starts == {0: names.index("input_vx"), 1: names.index("input_steer")}
    later = split.train.coefs().copy()
    later[..., 0] += 0.01  # the plans one centimetre / centiradian off where they start
    assert plan_space(replace(split.train, Y=later.reshape(len(later), -1))).starts == {}
    # a few plans that start elsewhere (steps the NMPC did not solve) leave the start pinned
    n = len(later)
    few, many = split.train.coefs().copy(), split.train.coefs().copy()
    few[: n // 200, :, :, 0] += 0.01  # 0.5 %
    many[: n // 20, :, :, 0] += 0.01  # 5 %
    assert plan_space(replace(split.train, Y=few.reshape(n, -1))).starts == space.starts
    assert plan_space(replace(split.train, Y=many.reshape(n, -1))).starts == {}


@settings(max_examples=40, deadline=None)
@given(
    raw=arrays(float, (3, 2 * LAYOUT.n_coef), elements=st.floats(-50, 50)),
    start=arrays(float, (3,), elements=st.floats(-5, 5)),
)
def test_every_projected_plan_joins_and_starts_where_known(split, raw, start):
    space = plan_space(split.train)
    X = np.zeros((3, len(split.train.feature_names)))
    X[:, space.starts[1]] = start
    coefs = space.project(raw, X).reshape(3, 2, LAYOUT.n_sections, -1)
    scale = 1.0 + np.abs(raw).max()
    np.testing.assert_allclose(joins(coefs), 0.0, atol=1e-12 * scale)
    np.testing.assert_allclose(origin(LAYOUT, coefs[:, 1]), start, atol=1e-12 * scale)
    np.testing.assert_allclose(origin(LAYOUT, coefs[:, 0]), X[:, space.starts[0]], atol=1e-12)


def test_a_plan_already_in_the_space_is_left_as_it_is(split):
    space = plan_space(split.test)
    np.testing.assert_allclose(space.project(split.test.Y, split.test.X), split.test.Y, atol=1e-10)


def test_the_projection_moves_a_plan_least_in_the_trajectory_norm():
    space = PlanSpace(LAYOUT, ("x",))
    t = np.linspace(0.0, LAYOUT.horizon, 2001)
    basis = basis_matrix(LAYOUT, t)
    raw = np.random.default_rng(3).normal(size=(1, LAYOUT.n_coef))
    best = space.project(raw, np.zeros((1, 0)))[0]
    dist = np.mean((basis @ (best - raw[0])) ** 2)
    null = np.linalg.svd(continuity_matrix(LAYOUT, 0))[2][-3:].T  # other joined plans
    for z in np.random.default_rng(4).normal(size=(20, 3)):
        other = best + 0.05 * null @ z
        assert np.mean((basis @ (other - raw[0])) ** 2) > dist


def test_forest_predictions_start_at_the_state_and_join_and_its_shap_still_adds_up(split):
    tr, te = split.train, split.test
    forest = Forest(n_estimators=5, plan=plan_space(tr)).fit(tr.X, tr.Y)
    pred = forest.predict(te.X)
    coefs = te.coefs(pred)
    raw = te.coefs(forest.predict_raw(te.X))
    # leaves average training plans: those join, but start where other instances did
    assert np.abs(origin(LAYOUT, raw[:, 0]) - te.X[:, 0]).max() > 1e-2
    np.testing.assert_allclose(joins(coefs), 0.0, atol=1e-10)
    np.testing.assert_allclose(origin(LAYOUT, coefs[:, 0]), te.X[:, 0], atol=1e-10)
    shap = explain(forest, te.X[:30])
    np.testing.assert_allclose(shap.prediction, pred[:30], atol=1e-12)
    assert shap.additivity_error() < 1e-9
    loaded, _ = load_model(dump_model(forest))
    np.testing.assert_array_equal(loaded.predict(te.X), pred)


def test_relative_variables_are_learned_from_their_start_and_moved_back_exactly():
    log = synthetic_log(n_runs=4, steps=20)
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, LAYOUT.horizon, 81)
    s0 = rng.uniform(0.0, 5000.0, len(log))  # absolute progress, m
    s = fit(LAYOUT, t, s0[:, None] + 3.0 * t[None, :] + 0.1 * t[None, :] ** 2).coefs
    log = replace(log, variables=("s", *log.variables), coefs=np.concatenate(
        [s[:, None], log.coefs], axis=1))  # fmt: skip
    data = from_log(log)
    coefs = data.coefs()
    np.testing.assert_allclose(origin(LAYOUT, coefs[:, 0]), 0.0, atol=1e-9)
    np.testing.assert_allclose(data.origin[:, 0], s0, rtol=1e-12)
    assert not data.origin[:, 1:].any()  # only s is relative
    np.testing.assert_allclose(data.absolute_coefs(), log.coefs, rtol=0, atol=1e-9)
    # the frame repeats: the same plan further along the path is the same target
    further = np.zeros((len(data), 3))
    further[:, 0] = 250.0  # m
    moved, _ = to_relative(LAYOUT, from_relative(coefs, further), data.variables, ("s",))
    np.testing.assert_allclose(moved, coefs, atol=1e-9)
    assert plan_space(data).starts[0] == -1  # and the learner's plans start at s = 0


def test_skill_is_against_the_training_runs_mean(split):
    tr, te = split.train, split.test
    y_norm, mean = Normalizer().fit(tr.Y), tr.Y.mean(axis=0)
    exact = trajectory_metrics(te, te.Y, y_norm, mean)
    assert exact.skill == 1.0 and set(exact.skill_by_order.values()) == {1.0}
    constant = trajectory_metrics(te, np.tile(mean, (len(te), 1)), y_norm, mean)
    assert constant.skill == 0.0 and all(v == 0.0 for v in constant.rmse_skill.values())
    # the test runs' own mean is a better constant than the training runs'
    own = trajectory_metrics(te, np.tile(te.Y.mean(axis=0), (len(te), 1)), y_norm, mean)
    nerr = y_norm.transform(te.Y) - y_norm.transform(mean)
    expected = skill(np.sum(np.var(y_norm.transform(te.Y), axis=0)), np.sum(np.mean(nerr**2, 0)))
    assert own.skill == pytest.approx(expected) and own.skill > 0
    assert set(own.skill_by_variable) == set(te.variables)
    assert len(own.skill_by_output) == te.Y.shape[1]


def test_per_variable_normalization_weighs_a_coefficient_by_its_size(split):
    tr = split.train
    groups = plan_space(tr, "variable").output_groups()
    norm = Normalizer(groups).fit(tr.Y)
    half = 0.5 * np.ptp(tr.Y, axis=0)  # each coefficient's own scale
    for v in range(2):
        cols = groups == v
        assert np.all(norm.scale_[cols] == half[cols].max())
        assert np.all(norm.center_[cols] == Normalizer().fit(tr.Y).center_[cols])
    with pytest.raises(PlanError, match="normalization must be one of"):
        plan_space(tr, "per-order")


def test_a_forest_pickled_before_plans_existed_still_predicts(split):
    tr = split.train
    forest = Forest(n_estimators=2).fit(tr.X, tr.Y)
    before = {k: v for k, v in forest.__dict__.items() if k not in ("plan", "extra")}
    old = Forest.__new__(Forest)
    old.__setstate__(before)  # what unpickling an artifact of the earlier Forest does
    assert old.plan is None and old.extra is False
    np.testing.assert_array_equal(old.predict(tr.X[:5]), forest.predict(tr.X[:5]))


@pytest.mark.parametrize("previous", [False, True], ids=["plain", "warm-started"])
def test_a_net_is_trained_on_its_projected_plans_and_serves_them(split, previous):
    if previous:  # the warm start is part of the affine map the net is trained through
        split = split_by_run(from_log(synthetic_log(n_runs=12, steps=40), previous_plan=True))
    tr, va, te = split.train, split.validation, split.test
    assert bool(plan_space(tr).previous) is previous
    lo, hi = tr.bound_arrays()
    net = SequenceNet(loss="resafe", layout=LAYOUT, lower=lo, upper=hi, epochs=3,
                      hidden=(32, 16), lstm_units=8, plan=plan_space(tr))  # fmt: skip
    net.fit(tr.X, tr.Y, va.X, va.Y)
    # the net's own outputs (float32) already join and start at the state: the projection is
    # inside what it was trained on, not only applied afterwards
    inner = te.coefs(net.y_norm_.inverse_transform(net.predict_normalized(te.X)))
    assert np.abs(joins(inner)).max() < 1e-4
    assert np.abs(origin(LAYOUT, inner[:, 1]) - te.X[:, 2]).max() < 1e-4
    served = te.coefs(net.predict(te.X))
    np.testing.assert_allclose(joins(served), 0.0, atol=1e-10)
    np.testing.assert_allclose(served, inner, atol=1e-4)
    loaded, _ = load_model(dump_model(net))
    np.testing.assert_allclose(loaded.predict(te.X), net.predict(te.X), atol=1e-9)


def test_a_net_learns_plans_whose_start_is_pinned_nowhere(split):
    from exampc.learning.train import make_model

    coefs = split.train.coefs().copy()
    coefs[: len(coefs) // 10, :, :, 0] += 0.5  # a tenth start away from the state: no pin
    data = replace(split.train, Y=coefs.reshape(len(coefs), -1))
    net = make_model("net-mse", data, epochs=2)
    assert net.plan.starts == {}
    predicted = net.fit(data.X, data.Y).predict(split.test.X)
    assert predicted.shape == split.test.Y.shape and np.isfinite(predicted).all()
    jumps = joins(predicted.reshape(len(predicted), *coefs.shape[1:]))
    np.testing.assert_allclose(jumps, 0.0, atol=1e-4)  # still continuous at the joints


def test_the_previous_plan_is_each_step_s_warm_start_from_the_whole_log():
    from exampc.learning.train import TrainingError, check_training
    from exampc.logformat import SolveStatus

    log = synthetic_log(n_runs=4, steps=10)
    status = np.full(len(log), float(SolveStatus.SOLVED))
    status[13] = SolveStatus.FAILED  # run 1's fourth step: dropped as a target, still a warm start
    log = replace(log, kpis={**log.kpis, "status": status})
    plain, data = from_log(log), from_log(log, previous_plan=True)
    n_plan = len(data.output_names)
    assert data.feature_names[:-n_plan] == plain.feature_names
    assert data.feature_names[-n_plan:] == tuple(
        "prev_plan_" + n.removeprefix("coef_") for n in plain.output_names
    )
    assert len(data) == len(log) - 1  # the failed step is no target
    rel, _ = to_relative(LAYOUT, np.asarray(log.coefs), log.variables)
    rel = rel.reshape(len(log), -1)
    kept = np.flatnonzero(status != SolveStatus.FAILED)
    previous = data.X[:, -n_plan:]
    after_failed = int(np.flatnonzero(kept == 14)[0])
    np.testing.assert_array_equal(previous[after_failed], rel[13])  # the failed step's plan
    np.testing.assert_array_equal(previous[kept == 5][0], rel[4])
    firsts = [int(np.flatnonzero(kept == 10 * r)[0]) for r in range(4)]  # each run's first
    np.testing.assert_allclose(previous[firsts], np.tile(previous[firsts[0]], (4, 1)))
    assert not np.allclose(previous[firsts[0]], rel[0])  # the mean warm start, not its own
    with pytest.raises(TrainingError, match="previous plans are features of approximate"):
        check_training("kpi", "forest", has_coefs=True, kpi_names=("cost",), previous_plan=True)


def test_the_warm_start_is_the_nmpc_s_own_shifted_previous_plan():
    """PlanSpace.warm moves a previous plan on exactly as the NMPC's warm start does
    (Transcription.shift_operator, then the relative progress re-zeroed)."""
    from exampc.nmpc.transcription import Transcription
    from exampc.scenarios import avp
    from exampc.spline import coef_names

    tr = Transcription(avp.avp_ocp())
    variables, layout = avp.avp_ocp().variables, avp.LAYOUT
    names = ["prev_plan_" + n.removeprefix("coef_") for n in coef_names(layout, variables)]
    rng = np.random.default_rng(5)
    coefs, _ = to_relative(layout, rng.normal(size=(4, len(variables), 3, 5)), variables)
    X = np.hstack([rng.normal(size=(4, 2)), coefs.reshape(4, -1)])  # two other features first
    space = PlanSpace.fit(layout, variables, ("a", "b", *names), X, coefs.reshape(4, -1),
                          period=avp.CONTROL_PERIOD)  # fmt: skip
    assert space.previous == tuple(range(2, 2 + len(names)))
    shift = tr.shift_operator(avp.CONTROL_PERIOD)
    nmpc = [tr.rezero((c.reshape(tr.nv, -1) @ shift.T).reshape(c.shape)) for c in coefs]
    np.testing.assert_allclose(space.warm(X), np.reshape(nmpc, (4, -1)), atol=1e-12)
    assert origin(layout, space.warm(X).reshape(coefs.shape)[:, 0]) == pytest.approx(0, abs=1e-12)


def steady_log(n_runs: int = 8, steps: int = 30, seed: int = 1):
    """SYNTHETIC runs whose every plan is the previous one moved on by a control period plus
    a small function of the features: the warm start carries what the features do not."""
    from exampc.spline import shift_operator

    log = synthetic_log(n_runs=n_runs, steps=steps, seed=seed)
    rng = np.random.default_rng(seed)
    shift = shift_operator(LAYOUT, 0.1)
    coefs = np.array(log.coefs, copy=True)
    for r in range(n_runs):
        rows = np.flatnonzero(log.run == r)
        coefs[rows[0]] += rng.normal(0, 0.5, coefs.shape[1:])[:, :, :1]  # a run's own offset
        for k, j in itertools.pairwise(rows):
            moved = (coefs[k].reshape(2, -1) @ shift.T).reshape(coefs.shape[1:])
            coefs[j] = moved + 0.01 * (log.coefs[j] - log.coefs[k])
    return replace(log, coefs=coefs)


def test_a_forest_with_the_warm_start_learns_the_correction_and_still_explains_exactly():
    log = steady_log()
    skills = {}
    for previous in (False, True):
        split = split_by_run(from_log(log, previous_plan=previous), seed=0)
        tr, te = split.train, split.test
        space = plan_space(tr)
        assert bool(space.previous) is previous and (space.period == 0.1) is previous
        forest = Forest(n_estimators=10, plan=space, extra=True).fit(tr.X, tr.Y)
        pred = forest.predict(te.X)
        if previous:
            # the plan served is the warm start plus the trees' correction, projected
            expected = space.project(forest.predict_raw(te.X), te.X)
            np.testing.assert_allclose(pred, expected, atol=1e-12)
            np.testing.assert_allclose(joins(te.coefs(pred)), 0.0, atol=1e-10)
            shap = explain(forest, te.X[:20])
            assert shap.additivity_error() < 1e-9
            np.testing.assert_allclose(shap.prediction, pred[:20], atol=1e-12)
            loaded, _ = load_model(dump_model(forest))
            assert loaded.plan == space
            np.testing.assert_array_equal(loaded.predict(te.X), pred)
        later = te.t > 0  # a run's first step has no previous plan: its offset is unknown
        metrics = trajectory_metrics(
            te.subset(later), pred[later], Normalizer().fit(tr.Y), tr.Y.mean(0)
        )
        skills[previous] = metrics.skill
    # every run drifts from an offset of its own that only the previous plan carries
    assert skills[True] > 0.99 > skills[False], skills


def test_a_warm_start_needs_a_period_inside_the_horizon_and_every_previous_coefficient(split):
    tr = split.train
    data = from_log(synthetic_log(n_runs=4, steps=10), previous_plan=True)
    space = plan_space(data)
    assert space.previous and space.period == 0.1
    with pytest.raises(PlanError, match="period must be in"):
        replace(space, period=LAYOUT.horizon)
    with pytest.raises(PlanError, match="needs 16 previous-plan features"):
        replace(space, previous=space.previous[:-1])
    one_step = replace(data, run=np.arange(len(data)))  # no run has two steps: no period
    assert plan_space(one_step).previous == ()
    sparse = replace(data, t=data.t * 50)  # steps of 5 s, longer than the 4 s horizon
    assert plan_space(sparse).previous == ()
    partial = data.select_features(data.feature_names[:-1])  # one coefficient missing
    assert plan_space(partial).previous == () and plan_space(tr).previous == ()
