"""Valet parking in closed loop on the richer plant: the car follows the path, parks at
the spot, keeps clear of obstacles (measured on the plant), and its plans keep their
bounds; seeds fix scenarios; the three tunings behave differently; an obstacle on the
car is a plan with a logged broken (soft) barrier, never a traceback."""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from exampc.cli import main

from exampc.hull import dense_violation
from exampc.nmpc import ACCEPTED
from exampc.nmpc.controller import SLACK_ACTIVE
from exampc.scenarios import avp
from exampc.vehicle import AVP_PROTOTYPE

SEED = 11  # short scenarios: two static obstacles; a static obstacle and a pedestrian
LATERAL_BOUND = avp.LANE_HALF_WIDTH + 0.1  # m, plant |w|: the lane plus model mismatch
LATERAL_RMS = 0.5  # m


@pytest.fixture(scope="module")
def batch():
    scenarios = avp.sample_scenarios(2, SEED, short=True)
    return scenarios, [avp.simulate(s, "baseline", duration=40.0) for s in scenarios]


def barrier(scenario, log, margin: float) -> np.ndarray:
    """h of every obstacle's ellipse (axes less `margin`) along the plant trajectory."""
    s, w = log.extra["plant_s"], log.extra["plant_w"]
    out = []
    for o in scenario.obstacles:
        so, wo = o.at(log.t)
        a, b = (x - margin for x in o.axes(AVP_PROTOTYPE))
        out.append(((s - so) / a) ** 2 + ((w - wo) / b) ** 2 - 1.0)
    return np.array(out)


def test_the_same_seed_gives_the_same_scenarios():
    first, again = avp.sample_scenarios(4, 5), avp.sample_scenarios(4, 5)
    assert first == again
    assert first != avp.sample_scenarios(4, 6)
    for s in first:
        assert avp.AvpScenario.from_dict(s.to_dict()) == s
        assert 0 < s.speed_ref <= 20 / 3.6 and 0 < s.spot < s.path.length
    assert [s.id for s in first] == [0, 1, 2, 3]


@pytest.mark.slow
def test_a_batch_follows_the_path_parks_and_keeps_clear_of_obstacles(batch):
    scenarios, logs = batch
    assert sum(len(s.obstacles) for s in scenarios) >= 3
    for scenario, log in zip(scenarios, logs, strict=True):
        assert log.meta["end_reasons"] == {str(scenario.id): "parked"}
        w = log.extra["plant_w"]
        assert np.abs(w).max() <= LATERAL_BOUND
        assert np.sqrt(np.mean(w**2)) <= LATERAL_RMS
        assert abs(scenario.spot - log.extra["plant_s"][-1]) <= avp.PARKED_DISTANCE
        # Never inside the obstacle grown by the car's half size: the CBF margin holds.
        assert barrier(scenario, log, margin=avp.CBF_MARGIN).min() >= 0.0


@pytest.mark.slow
def test_accepted_plans_keep_their_bounds_on_dense_samples(batch):
    _, logs = batch
    for log in logs:
        names = log.variables
        lower = [log.bounds.get(v, (-np.inf, np.inf))[0] for v in names]
        upper = [log.bounds.get(v, (-np.inf, np.inf))[1] for v in names]
        ok = np.isin(log.kpis["status"], [int(s) for s in ACCEPTED])
        inside = np.abs(log.extra["plant_w"]) < avp.LANE_HALF_WIDTH  # x0 within its bounds
        check = dense_violation(log.layout, log.coefs[ok & inside], lower, upper)
        assert check.magnitude.max() < 1e-2, dict(
            zip(names, check.magnitude.max(axis=0), strict=True)
        )


@pytest.mark.slow
def test_the_three_tunings_behave_measurably_differently():
    scenario = dataclasses.replace(avp.sample_scenarios(1, SEED, short=True)[0], w0=0.3)
    logs = {name: avp.simulate(scenario, name, duration=10.0) for name in avp.TUNINGS}

    def rms(log, column):  # after the launch, where full throttle caps every tuning alike
        after = log.t >= 3.0
        return float(np.sqrt(np.mean(log.features[after, log.feature_names.index(column)] ** 2)))

    assert rms(logs["speed"], "input_refv_error") < 0.9 * rms(logs["baseline"], "input_refv_error")
    assert rms(logs["lateral"], "input_w") < 0.7 * rms(logs["baseline"], "input_w")
    weights = {n: log.features[0, log.feature_names.index("input_weight_speed")] for n, log in
               logs.items()}  # fmt: skip
    assert weights == {"baseline": 3.1, "speed": 20.0, "lateral": 3.1}


def test_an_obstacle_on_the_car_is_a_logged_broken_barrier_not_a_traceback():
    # The barriers are soft: a plan exists, its slack logged; the hard OCP has none there
    # (tests/test_realtime.py).
    base = avp.sample_scenarios(1, SEED, short=True)[0]
    blocked = dataclasses.replace(base, obstacles=(avp.Obstacle("static", 0.5, base.w0, 2.2, 0.9),))
    log = avp.simulate(blocked, "baseline", duration=1.0)
    assert len(log) == 20
    assert np.all(np.isin(log.kpis["status"], [int(s) for s in ACCEPTED]))
    assert np.all(log.kpis["slack"] > SLACK_ACTIVE)  # inside the barrier all along
    assert log.meta["end_reasons"][str(blocked.id)] == "duration"
    assert np.all(np.isfinite(log.coefs))


def test_the_cli_writes_a_campaign_in_the_upload_format(tmp_path):
    out = tmp_path / "avp.parquet"
    args = ["simulate", "avp", "--scenarios", "2", "--duration", "0.5", "--seed", "3",
            "--tuning", "speed", "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    table = pq.read_table(out)
    assert table.num_rows == 20
    cols = set(table.column_names)
    need = {"run", "t", "input_vx", "input_yawrate", "input_w", "input_theta", "input_steer",
            "input_throttle", "input_refv_error", "input_paramCBF_obs0_ds", "kpi_cost",
            "kpi_solve_time", "kpi_sqp_iter", "kpi_qp_iter", "kpi_status", "plant_x",
            "plant_y", "plant_psi", "coef_vx_2_4"}  # fmt: skip
    assert need <= cols
    import json

    meta = json.loads(table.schema.metadata[b"exampc"])
    assert meta["kind"] == "avp" and meta["tuning"] == "speed" and meta["control_period"] == 0.05
    assert set(meta["scenarios"]) == {"0", "1"}
    assert meta["scenarios"]["1"]["waypoints"]
    assert meta["layout"] == {"horizon": 4.0, "sections": 3, "order": 4, "regions": 2}
    assert meta["bounds"]["vx"] == [0.0, pytest.approx(20 / 3.6)]


def test_the_features_are_the_state_and_the_whole_parameter_vector_the_nmpc_gets():
    scenario = avp.sample_scenarios(1, SEED, short=True)[0]
    task = avp.AvpTask(scenario, avp.TUNINGS["lateral"])
    start = avp.start_state(scenario)
    obs = task.observe(0.0, start, np.array([0.02, 0.1]))
    names = task.feature_names
    assert len(names) == len(obs.features) == len(avp.STATE_NAMES) + len(avp.PARAMETERS)
    np.testing.assert_array_equal(obs.features[len(avp.STATE_NAMES) :], obs.params)
    named = dict(zip(names, obs.features, strict=True))
    kappa = scenario.path.curvature(avp.CURVATURE_SPACING * np.arange(avp.N_CURVATURE))
    assert [named[f"input_kappa_{i}"] for i in range(avp.N_CURVATURE)] == pytest.approx(kappa)
    assert named["input_d_spot"] == pytest.approx(scenario.spot, abs=0.5)
    assert named["input_weight_lateral"] == avp.TUNINGS["lateral"].lateral
    assert named["input_steer"] == 0.02 and named["input_throttle"] == 0.1
    assert set(avp.PAPER_FEATURES) < set(names)
    assert {"input_paramCBF_obs2_a", "input_paramCBF_obs2_on"} <= set(avp.PAPER_FEATURES)
