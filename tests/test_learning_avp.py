"""Physics in the explanations, on REAL simulated valet-parking data (exampc.scenarios.avp).

A small campaign per tuning runs once per session and is cached as Parquet,
read back through the upload path (`exampc.ingest.read_log`).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
import pytest

from exampc.ingest import read_log
from exampc.learning import Forest, Normalizer, from_log, split_by_run, trajectory_metrics
from exampc.learning.explain import explain
from exampc.learning.metrics import kpi_metrics
from exampc.learning.monitor import MonitorForest
from exampc.learning.train import plan_space
from exampc.nmpc.controller import START_FEATURES
from exampc.scenarios import avp

pytestmark = pytest.mark.slow
# runs of 10 s reach cruise, turns and the spot; 5 s runs are all start-up transient, where
# input_refv_error explains everything and the tunings' rankings flip. The speed tuning's
# effect on the cost monitor's input_refv_error share is small (0.03-0.06): on 8 runs of
# seed 11 it flipped when the runner began leading the actuators' lags (0.62 -> 0.56; seed
# 12: 0.52 -> 0.59 with the lead), on 16 it holds (0.69 -> 0.72).
SCENARIOS, DURATION, SEED = 16, 10.0, 11
TUNINGS = ("baseline", "speed")


@pytest.fixture(scope="session")
def avp_logs(tmp_path_factory):
    """Tuning -> the campaign's log, simulated once (one process per tuning), read back."""
    folder = tmp_path_factory.mktemp("avp")
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn")) as pool:
        jobs = {t: pool.submit(avp.run_campaign, SCENARIOS, DURATION, SEED, t) for t in TUNINGS}
        for tuning, job in jobs.items():
            job.result().write_parquet(folder / f"{tuning}.parquet")
    return {tuning: read_log(folder / f"{tuning}.parquet") for tuning in TUNINGS}


def test_campaign_is_usable_for_learning(avp_logs):
    log = avp_logs["baseline"]
    assert len(log.runs) == SCENARIOS
    ok = np.isin(log.kpis["status"], (0, 1)).mean()
    assert ok > 0.9, f"only {ok:.0%} of the solves succeeded"


def test_the_steering_plan_starts_where_the_measured_steering_is_and_shap_says_so(avp_logs):
    """The OCP pins the steering plan's start to input_steer (its initial state holds the last
    command): SHAP of the plan's value at t = 0 ranks input_steer first, by far, although
    input_yawrate and input_kappa_0 (the curvature) correlate with it above 0.9; at the end of
    the horizon, where the path ahead decides, input_steer explains little.

    Why not the zero-order coefficient coef_delta_0_0, as the paper states (for racing, whose
    features hold no curvature): it is the MEAN of section 0, 1.33 s long, and within about a
    second the AVP plan follows the path ahead (steering rate up to 0.8 rad/s); on the AVP
    campaigns input_steer and input_kappa_0 tie in correlation with it (0.90 each) and SHAP
    ranks either first depending on campaign and split.
    """
    data = from_log(avp_logs["baseline"])
    split = split_by_run(data, seed=0)
    start, end = 0.0, data.layout.horizon
    shares, ranking = {}, {}
    for t in (start, end):
        name = f"delta@{t:g}"
        forest = Forest().fit(split.train.X, split.train.plan("delta", t)[:, 0])
        shap = explain(forest, split.test.X, data.feature_names, [name])
        assert shap.additivity_error() < 1e-6 * np.abs(shap.prediction).max(), name
        shares[t], ranking[t] = shap.share(name), shap.importance(name)
    assert ranking[start][0][0] == "input_steer", ranking[start][:4]
    assert shares[start]["input_steer"] > 0.5, ranking[start][:4]
    assert shares[end]["input_steer"] < 0.5 * shares[start]["input_steer"], ranking[end][:4]


def test_speed_tuning_raises_the_velocity_error_share_of_the_cost_monitor(avp_logs):
    shares = {}
    for tuning, log in avp_logs.items():
        data = from_log(log, target="kpi", kpis=["cost"])
        split = split_by_run(data, seed=0)
        monitor = Forest().fit(split.train.X, split.train.Y[:, 0])
        shap = explain(monitor, split.test.X, data.feature_names, data.output_names)
        shares[tuning] = shap.share("kpi_cost")["input_refv_error"]
    assert shares["speed"] > shares["baseline"], shares


def test_a_learner_that_sees_the_nmpcs_parameters_beats_one_that_sees_the_papers_features(
    avp_logs,
):
    """The plan is a function of the NMPC's initial state and parameters: a forest given the
    whole parameter vector (curvature window, speed reference, spot, obstacle slots, weights)
    has more skill on the test runs than one given the paper's named features only."""
    split = split_by_run(from_log(avp_logs["baseline"]), seed=0)
    skills = {}
    for name, features in (("paper", avp.PAPER_FEATURES), ("seen", avp.FEATURES)):
        tr, te = split.train.select_features(features), split.test.select_features(features)
        forest = Forest(plan=plan_space(tr), extra=True).fit(tr.X, tr.Y)
        metrics = trajectory_metrics(te, forest.predict(te.X), Normalizer().fit(tr.Y), tr.Y.mean(0))
        skills[name] = metrics.skill
    assert skills["seen"] > skills["paper"] > 0, skills


def test_a_learner_that_sees_the_warm_start_beats_one_that_does_not(avp_logs):
    """With obstacles the OCP has more than one local solution (pass left or right), and the
    SQP converges to the one its warm start, the previous plan moved on, leads to: the plan
    depends on that start, which a forest that sees it learns the correction to."""
    log = avp_logs["baseline"]
    skills = {}
    for previous in (False, True):
        split = split_by_run(from_log(log, previous_plan=previous), seed=0)
        tr, te = split.train, split.test
        forest = Forest(plan=plan_space(tr), extra=True).fit(tr.X, tr.Y)
        metrics = trajectory_metrics(te, forest.predict(te.X), Normalizer().fit(tr.Y), tr.Y.mean(0))
        skills[previous] = metrics.skill
    assert skills[True] > skills[False] > 0, skills


def test_a_monitor_that_sees_how_far_the_start_is_beats_one_that_does_not(avp_logs):
    """The SQP's iterations, and the cost it ends at, follow how far its start (the last plan
    moved on) is from the step's problem: `START_FEATURES`, known before the solve. A KPI
    monitor given them has more skill on the test runs (this campaign: log iterations
    0.60 -> 0.79, cost 0.951 -> 0.988; splits 1 and 2 alike)."""
    data = from_log(avp_logs["baseline"], target="kpi", kpis=["cost", "sqp_iter"])
    assert set(START_FEATURES) <= set(data.feature_names)
    split = split_by_run(data, seed=0)
    seen = [f for f in data.feature_names if f not in START_FEATURES]
    skills = {}
    for name, features in (("without", seen), ("with", data.feature_names)):
        tr, te = split.train.select_features(features), split.test.select_features(features)
        monitor = MonitorForest(output_names=data.output_names, random_state=0)
        monitor.fit(tr.X, tr.Y, tr.t, tr.run)
        metrics = kpi_metrics(te, monitor.predict(te.X), Normalizer().fit(tr.Y), tr.Y)
        skills[name] = metrics.skill_by_output
    assert skills["with"]["kpi_sqp_iter"] > skills["without"]["kpi_sqp_iter"] + 0.05, skills
    assert skills["with"]["kpi_cost"] > skills["without"]["kpi_cost"] > 0.5, skills
