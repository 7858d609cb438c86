"""The racing NMPC and its closed loop: parameters, bounds, one solve, full laps, the CLI."""

import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from exampc.cli import main

from exampc.closedloop import ClosedLoop
from exampc.hull import dense_violation
from exampc.logformat import METADATA_KEY, SolveStatus
from exampc.nmpc import ACCEPTED, solvers
from exampc.nmpc.solvers import make_solver
from exampc.scenarios import racing
from exampc.spline import decode, fit
from exampc.tracks import (
    LONG_STRAIGHT,
    builtin_track,
    circuit_track,
    cornering_speed,
    from_points,
    load_track,
    qss_lap,
)
from exampc.vehicle import RACE_CAR, Plant, PlantState

RADIUS = 150.0


def track_ring():
    """A circular track of radius RADIUS m, 7 m to the left and 5 m to the right."""
    a = np.linspace(0.0, 2 * np.pi, 120, endpoint=False)
    n = len(a)
    return from_points("ring", RADIUS * np.cos(a), RADIUS * np.sin(a), np.full(n, 5.0),
                       np.full(n, 7.0), smoothing=0.0)  # fmt: skip


@pytest.fixture(scope="module")
def ring():
    return track_ring()


def constant_speed_plan(v: float) -> np.ndarray:
    """Coefficients of the progress s(t) = v t (m) over the racing horizon."""
    t = np.linspace(0.0, racing.LAYOUT.horizon, 351)
    return fit(racing.LAYOUT, t, v * t).coefs


def constant(value: float) -> np.ndarray:
    t = np.linspace(0.0, racing.LAYOUT.horizon, 351)
    return fit(racing.LAYOUT, t, np.full_like(t, value)).coefs


def test_curvature_parameters_on_a_ring(ring):
    params = racing.curvature_parameters(ring, 30.0, constant_speed_plan(40.0))
    n = len(racing.COLLOCATION_TIMES)
    assert params.shape == (3 * n,)
    assert len(racing.racing_ocp().parameters) == 3 * n + racing.N_PATH + 2 * n  # + relax, caps
    np.testing.assert_allclose(params[:n], 40.0 * racing.COLLOCATION_TIMES, atol=1e-6)
    np.testing.assert_allclose(params[n : 2 * n], 1.0 / RADIUS, rtol=1e-3)
    np.testing.assert_allclose(params[2 * n :], 0.0, atol=1e-6)


def test_curvature_is_averaged_over_each_collocation_stretch():
    track = builtin_track(0)
    corner = np.flatnonzero(np.abs(track.centerline.curvature(np.arange(track.length))) > 0.01)[0]
    # The car 200 m before the corner at 80 m/s: the stretches are 30-60 m long.
    params = racing.curvature_parameters(track, corner - 200.0, constant_speed_plan(80.0))
    n = len(racing.COLLOCATION_TIMES)
    along = np.linspace(corner - 200.0, corner - 200.0 + 80.0 * racing.LAYOUT.horizon, 5000)
    mean = np.trapezoid(track.centerline.curvature(along), along) / (along[-1] - along[0])
    horizon_mean = np.sum(params[n : 2 * n] * np.diff(racing.CELL_TIMES)) / racing.LAYOUT.horizon
    assert horizon_mean == pytest.approx(mean, rel=0.02)


def test_width_and_yaw_rate_bounds(ring):
    keep = 0.5 * RACE_CAR.width + racing.RacingTuning().margin
    lower, upper = racing.width_bounds(ring, 0.0, constant_speed_plan(50.0), keep)
    assert lower.shape == upper.shape == (3, 2)
    np.testing.assert_allclose(upper, 7.0 - keep, atol=1e-9)
    np.testing.assert_allclose(lower, -(5.0 - keep), atol=1e-9)
    tuning = racing.RacingTuning()
    vx = 50.0
    low, high = racing.yaw_rate_bounds(RACE_CAR, tuning, constant(vx))
    expected = tuning.grip * RACE_CAR.mu * (9.81 + RACE_CAR.downforce * vx**2 / RACE_CAR.mass) / vx
    np.testing.assert_allclose(high, expected, rtol=1e-3)
    np.testing.assert_allclose(low, -high)


def test_yaw_rate_bounds_allow_cornering_at_every_planned_speed():
    """A plan braking from 64 to 25 m/s: each region's bound admits steady cornering at
    the limit at every speed the region passes, as at its slowest (the limit per speed,
    mu (g / v + D v / m), is not monotonic in v)."""
    tuning = racing.RacingTuning()
    t = np.linspace(0.0, racing.LAYOUT.horizon, 351)
    speeds = 64.0 - (64.0 - 25.0) * t / racing.LAYOUT.horizon
    plan = fit(racing.LAYOUT, t, speeds).coefs
    _, high = racing.yaw_rate_bounds(RACE_CAR, tuning, plan)
    spans = racing.region_times(racing.LAYOUT)
    for k, (start, end) in enumerate(spans.reshape(-1, 2)):
        v = speeds[(t >= start) & (t <= end)]
        need = tuning.grip * racing.lateral_limit(RACE_CAR, v) / v
        assert high.ravel()[k] >= min(need.max(), tuning.max_yaw_rate) - 1e-3


def n_points() -> int:
    return len(racing.COLLOCATION_TIMES)


def envelope_of(track):
    lap = qss_lap(track, RACE_CAR, keep=0.5 * RACE_CAR.width + racing.RacingTuning().margin)
    return lap.s, lap.speed


def test_speed_caps_see_a_chicane_late_in_the_horizon():
    track = circuit_track(1, short=True)
    s = np.arange(0.0, track.length, 1.0)
    chicane = s[np.flatnonzero(np.abs(track.curvature(s)) > 0.01)[0]]
    # At 60 m/s, 250 m before the chicane: it lies in the horizon's last section.
    start, plan = chicane - 250.0, constant_speed_plan(60.0)
    caps = racing.speed_caps(envelope_of(track), RACE_CAR, start, plan)[: n_points()]
    last = racing.COLLOCATION_TIMES >= racing.LAYOUT.section_times[-2]
    np.testing.assert_array_equal(caps[~last], RACE_CAR.max_speed)
    n = len(racing.COLLOCATION_TIMES)
    mean = racing.curvature_parameters(track, start, plan)[n : 2 * n]
    # The averaged curvature there would allow far more than the chicane's corners do.
    tightest = np.abs(track.curvature(np.arange(chicane, chicane + 100.0))).max()
    assert caps[last].min() < 1.2 * cornering_speed(RACE_CAR, tightest)
    assert cornering_speed(RACE_CAR, np.abs(mean[last]).max()) > 1.3 * caps[last].min()
    # On a ring: the cornering speed on the radius widened by the room beside the car.
    ring_caps = racing.speed_caps(envelope_of(track_ring()), RACE_CAR, 0.0, plan)[: n_points()]
    room = 5.0 - 0.5 * RACE_CAR.width - racing.RacingTuning().margin
    widened = cornering_speed(RACE_CAR, 1.0 / (RADIUS + room))
    np.testing.assert_allclose(ring_caps[last], widened, rtol=0.02)


def test_speed_caps_move_continuously_with_the_guessed_plan():
    """The plans flipped between two solutions every step while a cap jumped from the top
    speed to a corner's as the stretch it is taken over reached the corner."""
    track = circuit_track(1, short=True)
    s = np.arange(0.0, track.length, 1.0)
    chicane = s[np.flatnonzero(np.abs(track.curvature(s)) > 0.01)[0]]
    envelope, last = envelope_of(track), racing.COLLOCATION_TIMES >= racing.LAYOUT.section_times[-2]
    speeds = np.arange(40.0, 70.0, 0.1)  # guessed plans whose last stretches sweep the chicane
    caps = np.array([racing.speed_caps(envelope, RACE_CAR, chicane - 250.0,
                                       constant_speed_plan(v))[:n_points()][last]
                     for v in speeds])  # fmt: skip
    assert np.abs(np.diff(caps, axis=0)).max() < 1.0  # m/s per 0.1 m/s of the guess
    # The slope the OCP linearizes the cap with is the caps' as the stretches move on.
    n, plan = n_points(), constant_speed_plan(55.0)
    at = [racing.speed_caps(envelope, RACE_CAR, chicane - 250.0 + d, plan) for d in (-1, 0, 1)]
    np.testing.assert_allclose(at[1][n:], 0.5 * (at[2][:n] - at[0][:n]), atol=0.05)
    assert np.abs(at[1][n:][last]).max() > 0.1  # it is braking for the chicane
    assert caps.min() < 0.5 * RACE_CAR.max_speed  # the chicane is in reach: the caps see it
    # The cornering speed of the tightest curvature over the same stretches jumps.
    tightest = []
    for v in speeds:
        _, lo, hi = racing._stretches(constant_speed_plan(v))
        where = chicane - 250.0 + lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, 17)
        tightest.append(cornering_speed(RACE_CAR, np.abs(track.curvature(where)).max(axis=1))[last])
    assert np.abs(np.diff(np.array(tightest), axis=0)).max() > 10.0


def test_the_ocp_caps_speed_linearized_in_progress_at_the_collocation_points():
    ocp, n = racing.racing_ocp(), n_points()
    last = int(np.flatnonzero(racing.COLLOCATION_TIMES >= racing.LAYOUT.section_times[-2])[0])
    p, caps = np.zeros(len(ocp.parameters)), 3 * n + racing.N_PATH
    p[:n], p[caps : caps + n], p[caps + n : caps + 2 * n] = 400.0, 40.0, -0.5  # guess, cap, slope
    x = np.zeros(len(racing.STATES))
    x[0], x[3] = 410.0, 30.0  # 10 m past the guess: the cap is 35 m/s there
    row = ocp.path_constraints(x, np.zeros(2), p, racing.COLLOCATION_TIMES[last])[-1]
    assert float(row) == pytest.approx((35.0 - 30.0) / 40.0)
    end = racing.LAYOUT.section_times[-1]  # a path point of its own: the cap as it is
    assert float(ocp.path_constraints(x, np.zeros(2), p, end)[-1]) == pytest.approx(0.25)


def test_throttle_bounds_keep_braking_within_friction():
    tuning = racing.RacingTuning()
    for vx in (20.0, 45.0, 85.0):
        low, high = racing.throttle_bounds(RACE_CAR, tuning, constant(vx))
        assert low.shape == high.shape == (3, 2)
        # At the lower bound the more loaded share of the brake force meets grip * mu * Fz.
        aero = RACE_CAR.downforce * vx**2
        front = RACE_CAR.mass * 9.81 * RACE_CAR.lr / RACE_CAR.wheelbase + 0.4 * aero
        rear = RACE_CAR.mass * 9.81 * RACE_CAR.lf / RACE_CAR.wheelbase + 0.6 * aero
        share = np.array([RACE_CAR.brake_front, 1.0 - RACE_CAR.brake_front])
        usage = -low[0, 0] * RACE_CAR.brake_force * share / (RACE_CAR.mu * np.array([front, rear]))
        assert usage.max() == pytest.approx(tuning.grip, rel=1e-3)
        assert 0.0 < high.min() <= 1.0
    # Downforce: more braking is allowed at speed.
    assert racing.throttle_bounds(RACE_CAR, tuning, constant(85.0))[0].max() < -0.6


def test_speed_reference():
    v = racing.speed_reference(RACE_CAR, np.array([0.0, 1e-4, 0.01, 0.05]))
    assert v[0] == v[1] == pytest.approx(RACE_CAR.max_speed)
    assert RACE_CAR.max_speed > v[2] > v[3] > 15.0
    # Steady cornering at the reference uses exactly the model's grip.
    kappa, speed = 0.05, v[3]
    lateral = speed**2 * kappa
    assert lateral == pytest.approx(
        RACE_CAR.mu * (9.81 + RACE_CAR.downforce * speed**2 / RACE_CAR.mass), rel=1e-6
    )


def test_the_fallback_lifts_the_throttle_of_a_sliding_car_and_keeps_the_braking():
    t = racing.FIT_TIMES
    coefs = np.zeros((len(racing.racing_ocp().variables), 3, 5))
    k = racing.STATES.index("t_r")
    coefs[k] = fit(racing.LAYOUT, t, np.cos(t)).coefs  # drive, brake, drive, ...
    coefs[1] = constant(2.0)  # w: left as it is
    coefs[3] = constant(30.0)  # vx (m/s)
    # Gripping (no slip): the shifted plan as it is, drive included.
    np.testing.assert_array_equal(racing.lift_throttle(coefs), coefs)
    # Sliding: vy - lr r = -3 m/s at 30 m/s is a rear slip angle of 0.1 rad > max_slip.
    coefs[racing.STATES.index("vy")] = constant(-3.0)
    lifted = racing.lift_throttle(coefs)
    t_r = decode(racing.LAYOUT, lifted[k], t)
    assert t_r.max() < 0.1  # the min() has kinks: the spline fit ripples a little
    brake = np.cos(t) < -0.2
    np.testing.assert_allclose(t_r[brake], np.cos(t)[brake], atol=0.1)
    np.testing.assert_array_equal(lifted[1], coefs[1])


def test_one_solve_respects_bounds_in_continuous_time(ring):
    nmpc = racing.racing_nmpc(ring)
    task = racing.RacingTask(ring, nmpc, RACE_CAR, racing.RacingTuning(), laps=1.0)
    x, y = ring.centerline.position(0.0)
    state = PlantState(float(x), float(y), float(ring.centerline.heading(0.0)), 40.0)
    obs = task.observe(0.0, state, np.zeros(2))
    # the features: the paper's, then all the NMPC gets (parameters, region bounds)
    assert len(task.feature_names) == len(obs.features)
    seen = obs.features[len(racing.PAPER_FEATURES) :]
    np.testing.assert_array_equal(seen[: len(obs.params)], obs.params)
    lo_w = task.feature_names.index("input_w_lower_0_0")
    assert obs.features[lo_w] == obs.bounds["w"][0][0, 0]
    plan = nmpc.solve(obs.x0, obs.params, bounds=obs.bounds)
    assert plan.status in (0, 1) and not plan.fallback
    names = nmpc.variables
    bounds = {**nmpc.ocp.bounds, **{k: (lo.min(), hi.max()) for k, (lo, hi) in obs.bounds.items()}}
    lower = np.array([bounds.get(n, (-np.inf, np.inf))[0] for n in names])
    upper = np.array([bounds.get(n, (-np.inf, np.inf))[1] for n in names])
    violation = dense_violation(racing.LAYOUT, plan.coefs, lower, upper, atol=1e-4)
    assert violation.count == 0, dict(zip(names, violation.magnitude, strict=True))
    # On a left-hand ring at 40 m/s the plan turns left and makes progress.
    s_end = nmpc.trajectory(plan, "s", [racing.LAYOUT.horizon])[0]
    assert s_end > 30.0 * racing.LAYOUT.horizon
    assert np.mean(nmpc.trajectory(plan, "r", np.linspace(0, 7, 50))) > 0.1


def offsets(track, log, refine: int = 5):
    """Lateral offset (m) and arc length of the plant, densely between logged steps."""
    x, y = log.extra["plant_x"], log.extra["plant_y"]
    fine = np.linspace(0, len(x) - 1, refine * (len(x) - 1) + 1)
    xs, ys = np.interp(fine, np.arange(len(x)), x), np.interp(fine, np.arange(len(y)), y)
    s, w, _ = track.centerline.to_frenet(xs, ys)
    return s, w


def assert_stays_on_track(track, log):
    s, w = offsets(track, log)
    half = 0.5 * RACE_CAR.width
    # The whole car: its center at least half its width inside each edge.
    assert np.all(w <= track.left(s) - half), float(np.max(w - track.left(s) + half))
    assert np.all(w >= -track.right(s) + half), float(np.max(-track.right(s) + half - w))


def assert_near_the_limit(track, log, seed: int):
    """The lap completes, the car's centre inside the width everywhere (densely checked),
    within 1.05 times the QSS centerline lap and never a second at the speed floor."""
    assert log.meta["end_reasons"][str(seed)] == "laps completed"
    assert len(log.meta["lap_times"]) == 1
    s, w = offsets(track, log)
    assert np.all((w <= track.left(s)) & (w >= -track.right(s)))
    lap, qss = log.meta["lap_times"][0], log.meta["qss_lap_time"]
    assert qss == pytest.approx(qss_lap(track, RACE_CAR).time, abs=1e-3)
    start = qss_lap(track, RACE_CAR, start_speed=log.extra["plant_vx"][0]).time
    assert log.meta["qss_start_lap_time"] == pytest.approx(start, abs=1e-3)
    assert lap <= 1.05 * qss, (lap, qss)
    floor = log.extra["plant_vx"] <= racing.RacingTuning().min_speed + 0.5
    edges = np.flatnonzero(np.diff(np.concatenate([[0], floor.astype(int), [0]])))
    assert np.max(np.diff(edges)[::2], initial=0) * racing.CONTROL_PERIOD <= 1.0


# A full lap of a short built-in circuit (seed 0, five corners in 2 to 3 km) that keeps
# the LONG_STRAIGHT m straight: past 300 km/h, then braking into a corner.
SHORT_CORNERS, SHORT_LENGTH = 5, (2000.0, 3000.0)


@pytest.mark.slow
def test_full_lap_of_a_short_builtin_track():
    """The plant stays on track all the way round (densely checked), the lap completes,
    and the car passes 300 km/h on the long straight."""
    track = builtin_track(0, corners=SHORT_CORNERS, length=SHORT_LENGTH)
    log = racing.race(track, laps=1.0, seed=0)
    assert log.meta["end_reasons"]["0"] == "laps completed"
    assert log.extra["progress"][-1] >= track.length
    assert len(log.meta["lap_times"]) == 1
    assert_stays_on_track(track, log)
    straight = log.extra["progress"] < LONG_STRAIGHT
    assert log.extra["plant_vx"][straight].max() * 3.6 > 300.0


# Laps of circuits with the features of real ones (`circuit_track`, short: 2.2-2.4 km,
# 45-50 s at the limit): a straight into a chicane, a 12-20 m hairpin on a narrow
# stretch, digitizing noise; one generated, one read from a file in the public format.
@pytest.mark.slow
def test_a_generated_circuit_with_noise_laps_near_the_limit():
    track = circuit_track(1, short=True, noise=0.2)
    log = racing.race(track, laps=1.0, seed=1)
    assert_near_the_limit(track, log, seed=1)


@pytest.mark.slow
def test_a_public_format_track_file_with_noise_and_a_chicane_laps_near_the_limit(tmp_path):
    rows = np.loadtxt(io.StringIO(circuit_track(2, short=True).to_csv()), delimiter=",")
    rows[:, :2] += np.random.default_rng(0).uniform(-0.2, 0.2, (len(rows), 2))  # digitized
    f = tmp_path / "circuit.csv"
    f.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(
        ",".join(f"{v:.3f}" for v in row) for row in rows) + "\n")  # fmt: skip
    track = load_track(f)
    log = racing.race(track, laps=1.0, seed=2)
    assert_near_the_limit(track, log, seed=2)


def test_cli_writes_the_upload_format(tmp_path):
    out = tmp_path / "race.parquet"
    result = CliRunner().invoke(
        main, ["simulate", "racing", "--track", "builtin", "--laps", "0.02", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    frame = pd.read_parquet(out)
    assert set(racing.PAPER_FEATURES) <= set(frame.columns)
    assert {"plant_x", "plant_y", "plant_psi", "kpi_cost", "kpi_solve_time"} <= set(frame.columns)
    assert "coef_w_2_4" in frame.columns
    meta = json.loads(pq.read_schema(out).metadata[METADATA_KEY.encode()])
    assert meta["kind"] == "racing"
    # 3 sections of order 4, the first 0.7 s short (see racing.LAYOUT).
    layout = {"horizon": 7.0, "sections": [-1.0, -0.8, -0.3, 1.0], "order": 4, "regions": 2}
    assert meta["layout"] == layout
    assert len(meta["track"]["x"]) == len(meta["track"]["left_y"]) > 100
    assert meta["end_reasons"]["0"] == "laps completed"
    # The QSS yardstick of the car on this track, in the metadata and beside the lap.
    qss = meta["qss_lap_time"]
    assert qss == pytest.approx(qss_lap(builtin_track(0), RACE_CAR).time, abs=1e-3)
    assert f"(QSS centerline lap {qss:.2f} s)" in result.output  # 2 % of a lap: none done
    # On the long straight the speed reference is the top speed, so refv_error = vx - v_max.
    np.testing.assert_allclose(
        frame["input_refv_error"], frame["input_vx"] - RACE_CAR.max_speed, atol=1e-6
    )


def test_cli_reports_a_bad_track_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "0,0,5,5\n" * 3 + "1,abc,5,5\n")
    result = CliRunner().invoke(
        main, ["simulate", "racing", "--track", str(bad), "--out", str(tmp_path / "o.parquet")]
    )
    assert result.exit_code == 1
    assert "row 5, column y_m: 'abc' is not a finite number" in result.output
    assert "Traceback" not in result.output


def test_campaign_scenarios_race_the_builtin_track_as_pure_tasks():
    scenarios = racing.sample_scenarios(2, seed=5)
    assert [s.id for s in scenarios] == [0, 1] and {s.track_seed for s in scenarios} == {5}
    assert racing.RacingScenario.from_dict(scenarios[1].to_dict()) == scenarios[1]
    log = racing.simulate(scenarios[1], duration=1.0)
    assert set(log.run) == {1} and log.meta["end_reasons"] == {"1": "duration"}
    assert log.t[-1] <= 1.0 and log.meta["kind"] == "racing"
    with pytest.raises(ValueError, match="racing has one tuning"):
        racing.simulate(scenarios[0], tuning="speed", duration=1.0)


def test_campaign_scenarios_take_a_generated_circuit_by_seed():
    from exampc.tracks import builtin_track, circuit_track

    (on_circuit,) = racing.sample_scenarios(1, seed=5, track="circuit:3")
    assert on_circuit.track_kind == "circuit" and on_circuit.track_seed == 3
    assert on_circuit.track().length == pytest.approx(circuit_track(3).length)
    assert on_circuit.track().length != pytest.approx(builtin_track(3).length)
    (seeded,) = racing.sample_scenarios(1, seed=5, track="circuit")  # the campaign's seed
    assert seeded.track().length == pytest.approx(circuit_track(5).length)
    old = {k: v for k, v in on_circuit.to_dict().items() if k != "track_kind"}
    assert racing.RacingScenario.from_dict(old).track_kind == "builtin"  # stored before
    with pytest.raises(racing.TrackError, match="circuit:<seed>"):
        racing.sample_scenarios(1, seed=5, track="circuit:three")


def recorded_slack_jump():
    """A converged racing step recorded on built-in track 1 (seed 1, step 693 of its lap):
    the state, parameters, region bounds, the last plan and its multipliers."""
    data = np.load(Path(__file__).parent / "data" / "racing_slack_jump.npz")
    bounds = {k: (data[f"bound_{k}_lo"], data[f"bound_{k}_hi"]) for k in ("w", "r", "t_r")}
    return data, bounds


def solved_slack_jump(project: bool, rescue: bool):
    """The recorded step solved by the racing NMPC from the last plan shifted and its
    multipliers; project: with the racing default's `Sqp.project_start`, else as it was
    recorded, without it, with one merit penalty for all rows and the reduced Hessian
    convexified along the active constraints (from the start as shifted, the penalty by
    row, `Sqp.row_penalties`, ends in an infeasible QP instead, which goes to the rescue
    as any failed solve does; without `Sqp.convexify` the SQP converges 4.7 off the bound,
    at a cost of 279)."""
    data, bounds = recorded_slack_jump()
    nmpc = racing.racing_nmpc(builtin_track(1))
    assert nmpc.solver.project_start is not None  # the racing default
    if not project:
        nmpc.solver.project_start, nmpc.solver.row_penalties = None, False
        nmpc.solver.convexify = True
    if not rescue:
        nmpc._rescue = None  # the SQP alone
    nmpc._lam = data["lam"].copy()  # what the last solve left
    return nmpc.solve(data["x0"], data["params"], guess=nmpc.shifted(data["last"]),
                      bounds=bounds)  # fmt: skip


@pytest.mark.parametrize("rescue", [False, True])
def test_a_plan_whose_slack_jumps_goes_to_the_rescue(rescue):
    """From the last plan shifted, as it is, and its multipliers the SQP converges to a
    point of its penalty 10 (scaled) off the soft width bound at the horizon's end, at a
    cost of 559; IPOPT finds the plan of the steps around it, -0.59, without slack. The
    controller keeps that one."""
    plan = solved_slack_jump(project=False, rescue=rescue)
    assert not plan.fallback and plan.status == SolveStatus.SOLVED
    if rescue:
        assert plan.rescued and plan.slack < 1e-3 and plan.cost < 0.0
    else:
        assert not plan.rescued and plan.slack > 5.0 and plan.cost > 100.0


def test_from_its_start_projected_onto_the_dynamics_the_sqp_alone_finds_the_plan_without_slack():
    plan = solved_slack_jump(project=True, rescue=False)
    assert plan.status == SolveStatus.SOLVED and not plan.rescued
    assert plan.slack < 1e-3 and plan.cost < 0.0


def rolled(track, s0: float):
    """The same circuit, its start moved to arc length s0 (m)."""
    e = track.edges(2.0)
    n = len(e["s"]) - 1  # the last sample repeats the first
    k = int(np.searchsorted(e["s"], s0))

    def roll(a):
        return np.roll(np.asarray(a)[:n], -k)

    widths = roll(track.right(e["s"])), roll(track.left(e["s"]))
    return from_points(f"{track.name} from {s0} m", roll(e["x"]), roll(e["y"]), *widths,
                       smoothing=0.01)  # fmt: skip


@pytest.fixture(scope="module")
def corner_steps():
    """Converged steps recorded braking into the corners of generated circuit 8 (3 s from
    s = 950 m), as handed to the SQP: (track, [(z, lam, par, lbg, ubg), ...])."""
    track = rolled(circuit_track(8), 950.0)
    steps = []
    original = racing.racing_nmpc

    def recording(*args, **kwargs):
        nmpc = original(*args, **kwargs)
        solve = nmpc.solver.solve

        def recorded(*instance):
            steps.append(tuple(np.array(a, dtype=float) for a in instance))
            return solve(*instance)

        nmpc.solver.solve = recorded
        return nmpc

    racing.racing_nmpc = recording
    try:
        racing.race(track, seed=0, duration=3.0, start_speed=70.0)
    finally:
        racing.racing_nmpc = original
    assert len(steps) >= 100
    return track, steps


def solved_with(sqp, steps, field: str, values) -> list[list]:
    """The recorded steps solved by sqp with its setting `field` at each of values."""
    runs = []
    for value in values:
        setattr(sqp, field, value)
        runs.append([sqp.solve(*step) for step in steps])
    return runs


def no_more_failures(new, old) -> bool:
    """Whether the results `new` stop at the iteration limit, fail and find QPs infeasible
    no more often than `old`, each."""
    bad = (SolveStatus.ITERATION_LIMIT, SolveStatus.FAILED, SolveStatus.INFEASIBLE)
    return all(sum(r.status == s for r in new) <= sum(r.status == s for r in old) for s in bad)


def cost_gaps(old, new) -> np.ndarray:
    """New cost less old, on the steps both solved."""
    return np.array([b.cost - a.cost for a, b in zip(old, new, strict=True)
                     if a.status == b.status == SolveStatus.SOLVED])  # fmt: skip


@pytest.mark.slow
def test_the_funnel_converges_racing_steps_the_merit_alone_cut_short(corner_steps):
    """The recorded corner steps solved again with the SQP's funnel and without it: with
    the merit test alone, steps along the tyres' curved dynamics are cut for tens of
    iterations. With the reduced Hessian convexified along the active constraints
    (`Sqp.convexify`, as when the funnel came in): with it only mirrored, the racing
    default, few steps are cut so (737 iterations without the funnel, 779 with it)."""
    track, steps = corner_steps
    sqp = racing.racing_nmpc(track).solver
    assert sqp.funnel is not None
    sqp.project_start = None  # from the starts as shifted: the projection takes most cuts
    sqp.convexify = True
    merit, funnel = solved_with(sqp, steps, "funnel", (None, sqp.funnel))

    def count(results, status):
        return sum(r.status == status for r in results)

    limited = count(merit, SolveStatus.ITERATION_LIMIT)
    assert limited >= 5  # what the funnel is for: here
    assert count(funnel, SolveStatus.ITERATION_LIMIT) <= limited / 4
    assert count(funnel, SolveStatus.SOLVED) > count(merit, SolveStatus.SOLVED)
    assert sum(r.sqp_iter for r in funnel) <= 0.85 * sum(r.sqp_iter for r in merit)
    # Where both converge, mostly to the same plan, and the funnel's is no dearer.
    gaps = cost_gaps(merit, funnel)
    assert np.median(np.abs(gaps)) < 1e-4 and np.sum(gaps > 1e-4) <= np.sum(gaps < -1e-4)


@pytest.mark.slow
def test_a_start_projected_onto_the_dynamics_converges_in_fewer_iterations(corner_steps):
    """The recorded corner steps from their shifted starts, as they are and moved onto the
    equalities first (`Sqp.project_start`): the shifted plan is off the dynamics between
    its collocation points, where the next plan's lie. Without `Sqp.settle`, the
    projection's part alone (with it as well, 672 -> 576 iterations: settling ends some
    of the walks off the constraints that the projection also shortens)."""
    track, steps = corner_steps
    sqp = racing.racing_nmpc(track).solver
    default = sqp.project_start
    assert default is not None
    sqp.settle = False
    plain, projected = solved_with(sqp, steps, "project_start", (None, default))
    assert sum(r.sqp_iter for r in projected) <= 0.85 * sum(r.sqp_iter for r in plain)
    assert no_more_failures(projected, plain)
    gaps = cost_gaps(plain, projected)
    assert len(gaps) >= 0.9 * len(steps)
    # The same plans but for a rare other local solution, from another start, either way
    # (here one of 148, 1.2e-3 dearer; the others within 6e-5).
    assert np.median(np.abs(gaps)) < 1e-4 and np.mean(np.abs(gaps) > 1e-3) <= 0.02


def far_starts(sqp, steps) -> list[int]:
    """The steps whose start's projection would move it further than PROJECTION_REACH."""
    fun, out = sqp._fun, []
    for i, (z, _, par, lbg, _) in enumerate(steps):
        off = solvers.violation(fun.objective(z, par)[1], lbg, steps[i][4])
        move = fun.projection(z, par, lbg) if off > sqp.project_start else None
        if move is not None and np.max(np.abs(move)) > solvers.PROJECTION_REACH:
            out.append(i)
    return out


@pytest.mark.slow
def test_a_start_far_off_is_not_projected_beyond_the_linearization_s_reach(
    corner_steps, monkeypatch
):
    """The corner steps' first warm starts are far off their dynamics (the lap's start):
    their projection's move is longer than PROJECTION_REACH, and they are solved from the
    start as it was; moved regardless, the SQP is led astray and solves them only again
    from there, in more iterations."""
    track, steps = corner_steps
    sqp = racing.racing_nmpc(track).solver
    far = far_starts(sqp, steps)
    assert far and max(far) < 10  # the lap's first warm steps, and only those
    for i in far:
        z, _, par, lbg, ubg = steps[i]
        assert solvers._projected(sqp._fun, z, par, lbg, ubg, sqp.project_start) is z
    within = [sqp.solve(*steps[i]) for i in far]
    monkeypatch.setattr(solvers, "PROJECTION_REACH", np.inf)
    beyond = [sqp.solve(*steps[i]) for i in far]
    assert no_more_failures(within, beyond)
    assert sum(r.sqp_iter for r in within) < sum(r.sqp_iter for r in beyond)


@pytest.mark.slow
def test_a_solve_the_projected_start_leads_astray_is_solved_again_from_the_start(
    corner_steps, monkeypatch
):
    """A fault injected: the SQP from a projected start fails (as the lap's far starts did
    moved beyond the reach). `Sqp.solve` then solves the step again from its start as it
    was, returns that solve and counts both attempts' iterations; within a time budget,
    where there is no time for a second attempt, it returns the failure."""
    track, steps = corner_steps
    sqp = racing.racing_nmpc(track).solver
    fun = sqp._fun
    moved = [i for i, (z, _, par, lbg, ubg) in enumerate(steps)
             if solvers._projected(fun, z, par, lbg, ubg, sqp.project_start) is not z]  # fmt: skip
    assert len(moved) >= len(steps) / 2
    step = steps[moved[len(moved) // 2]]
    plain = sqp._iterate(*step)
    assert plain.status in ACCEPTED
    iterate, starts = sqp._iterate, []

    def failing_when_moved(solver, z, *rest):
        starts.append(z)
        result = iterate.__func__(solver, z, *rest)
        if z is not step[0]:  # the projected start: led astray
            return dataclasses.replace(result, status=SolveStatus.FAILED, sqp_iter=30)
        return result

    monkeypatch.setattr(solvers.Sqp, "_iterate", failing_when_moved)
    result = sqp.solve(*step)
    assert len(starts) == 2 and starts[0] is not step[0] and starts[1] is step[0]
    assert result.status == plain.status and np.array_equal(result.z, plain.z)
    assert result.sqp_iter == 30 + plain.sqp_iter
    starts.clear()
    budgeted = sqp.within(10.0).solve(*step)
    assert len(starts) == 1 and budgeted.status == SolveStatus.FAILED


@pytest.mark.slow
def test_a_full_step_from_a_point_stationary_in_its_cost_ends_the_solve_where_it_lands(
    corner_steps,
):
    """The recorded corner steps solved with and without `Sqp.flat_step`: a full step
    from a point where the QP's step changes the cost by under tol_cost is a step onto
    the constraints, and the QP of the point it lands on found that point stationary
    too. So the solve ends there, when it holds the constraints, without that QP: fewer
    QPs, the same plans to the bit but for rare ones (none dearer by over tol_cost)."""
    track, steps = corner_steps
    sqp = racing.racing_nmpc(track).solver
    assert sqp.flat_step and sqp.tol_cost is not None
    judged, landed = solved_with(sqp, steps, "flat_step", (False, True))
    iterations = [sum(r.sqp_iter for r in results) for results in (judged, landed)]
    assert iterations[1] <= 0.95 * iterations[0]  # measured: 507 against 573
    assert all(b.sqp_iter <= a.sqp_iter for a, b in zip(judged, landed, strict=True))
    assert no_more_failures(landed, judged)
    same = [np.array_equal(a.z, b.z) for a, b in zip(judged, landed, strict=True)]
    assert np.mean(same) >= 0.95
    pairs = [(a, b) for a, b in zip(judged, landed, strict=True)
             if a.status == b.status == SolveStatus.SOLVED]  # fmt: skip
    assert len(pairs) >= 0.9 * len(steps)
    assert all(b.cost - a.cost <= sqp.tol_cost * max(1.0, abs(a.cost)) for a, b in pairs)
    solved = [r for r in landed if r.status == SolveStatus.SOLVED]
    assert max(r.violation for r in solved) <= sqp.tol_feas


@pytest.fixture(scope="module")
def hard_steps():
    """43 converged steps of generated circuit 8 (data file): those of 1249 recorded by
    `bench_racing_solver.record` (25 s, with one merit penalty for all rows and the
    reduced Hessian convexified along the active constraints) on which the SQP of those
    settings (and without `Sqp.settle`) took 10 or more iterations."""
    data = np.load(Path(__file__).parent / "data" / "racing_hard_steps.npz")
    return list(zip(*(data[k] for k in ("z", "lam", "par", "lbg", "ubg")), strict=True))


def test_a_merit_penalty_by_row_cuts_fewer_steps_along_the_curved_dynamics(hard_steps):
    """Hard converged steps of generated circuit 8 solved with one merit penalty for every
    constraint row (1.1 times the largest multiplier) and with one per row
    (`Sqp.row_penalties`): a row of small multiplier no longer weighs as the largest, so
    fewer steps are cut, in fewer iterations, to plans no dearer."""
    steps = hard_steps
    sqp = racing.racing_nmpc(circuit_track(8)).solver
    assert sqp.row_penalties and not sqp.convexify
    # As recorded: what was recorded is what is solved.
    sqp.convexify, sqp.settle, sqp.flat_step = True, False, False
    (recorded,) = solved_with(sqp, steps, "row_penalties", (False,))
    assert min(r.sqp_iter for r in recorded) >= 10
    sqp.convexify, sqp.settle, sqp.flat_step = False, True, True
    single, by_row = solved_with(sqp, steps, "row_penalties", (False, True))
    assert sum(r.sqp_iter for r in by_row) <= 0.8 * sum(r.sqp_iter for r in single)
    long = [sum(r.sqp_iter >= 15 for r in results) for results in (single, by_row)]
    assert long[1] <= 0.6 * long[0]
    assert no_more_failures(by_row, single)
    gaps = cost_gaps(single, by_row)
    assert len(gaps) >= 0.8 * len(steps)
    assert np.sum(gaps > 1e-3) <= np.sum(gaps < -1e-3)
    # Within a budget the weights are off: a stopped solve must end near the constraints.
    assert not sqp.within(0.015).row_penalties and not sqp.real_time(2).row_penalties


def test_a_reduced_hessian_only_mirrored_converges_the_hard_racing_steps_sooner(hard_steps):
    """The hard steps solved with the reduced Hessian convexified along the active
    constraints (`Sqp.convexify`, h + rho A'A, the AVP default) and with its negative
    eigenvalues only mirrored (the racing default): racing's negative curvature is not
    along its active rows, so convexifying seldom makes h positive, and the rho A'A it
    leaves in the mirrored Hessian holds back every step that frees an active row."""
    sqp = racing.racing_nmpc(circuit_track(8)).solver
    assert not sqp.convexify and make_solver(racing.DEFAULT_SOLVER).convexify  # AVP's
    sqp.flat_step = False  # as measured: it also ends many convexified walks (9 -> 2 long)
    convexified, mirrored = solved_with(sqp, hard_steps, "convexify", (True, False))
    assert sum(r.sqp_iter for r in mirrored) <= 0.8 * sum(r.sqp_iter for r in convexified)
    long = [sum(r.sqp_iter >= 15 for r in results) for results in (convexified, mirrored)]
    assert long[0] >= 5 and long[1] <= 0.3 * long[0]
    assert no_more_failures(mirrored, convexified)
    gaps = cost_gaps(convexified, mirrored)
    assert len(gaps) >= 0.9 * len(hard_steps)
    assert np.sum(gaps > 1e-3) <= np.sum(gaps < -1e-3)
    # Within a budget it is on: its steps end nearer the active constraints when stopped.
    assert sqp.within(0.015).convexify and sqp.real_time(2).convexify


def test_a_solve_stationary_in_its_cost_settles_onto_its_constraints_and_stops(hard_steps):
    """The hard steps solved with and without `Sqp.settle`: where the QP's step would gain
    under tol_cost but the point is a little off its constraints, settled (moved onto the
    equalities) it stops there; else it walks on along the flat directions. No solve takes
    longer, and each settled plan holds its constraints and costs at most tol_cost (of
    the cost) more than the plan the walk ends at."""
    sqp = racing.racing_nmpc(circuit_track(8)).solver
    assert sqp.settle and sqp.tol_cost is not None
    sqp.flat_step = False  # which ends many of the same walks (15 -> 5 of 43 sooner)
    walked, settled = solved_with(sqp, hard_steps, "settle", (False, True))
    sooner = [b.sqp_iter - a.sqp_iter for a, b in zip(walked, settled, strict=True)]
    assert max(sooner) <= 0 and sum(d < 0 for d in sooner) >= len(hard_steps) / 4
    assert all(r.status == SolveStatus.SOLVED for r in walked + settled)
    assert max(r.violation for r in settled) <= sqp.tol_feas
    for a, b in zip(walked, settled, strict=True):
        assert b.cost - a.cost <= sqp.tol_cost * max(1.0, abs(a.cost))


def test_the_runner_leads_the_actuators_so_that_they_follow_the_plan(ring):
    """The plant's steering and throttle lag their commands (first order); the runner
    commands the plan ahead of those lags, so at the period's end the actuators are where
    the plan has them; commanding the plan itself, they are still far from it."""
    nmpc = racing.racing_nmpc(ring)
    names = nmpc.variables
    t = racing.FIT_TIMES
    coefs = np.zeros((len(names), racing.LAYOUT.n_sections, racing.LAYOUT.order + 1))
    coefs[names.index("vx")] = fit(racing.LAYOUT, t, np.full_like(t, 40.0)).coefs
    ramps = {"delta": 0.5 * t, "t_r": 2.0 * t}  # rad/s and 1/s, within the rate limits
    for name, ramp in ramps.items():
        coefs[names.index(name)] = fit(racing.LAYOUT, t, ramp).coefs
    period = racing.CONTROL_PERIOD
    misses = {}
    for lead in (False, True):
        loop = ClosedLoop(Plant(RACE_CAR, mismatch=racing.RACE_MISMATCH), nmpc, lead=lead)
        steer = loop._apply_steer @ coefs[names.index("delta")].ravel()
        throttle = loop._apply_throttle @ coefs[names.index("t_r")].ravel()
        end = loop.plant.advance(PlantState(0.0, 0.0, 0.0, 40.0), steer, throttle)
        misses[lead] = np.array([end.delta - 0.5 * period, end.t_r - 2.0 * period])
    planned = np.array([0.5 * period, 2.0 * period])  # the plan's change over the period
    assert np.all(np.abs(misses[False]) > 0.5 * planned)  # most of it still to come
    assert np.all(np.abs(misses[True]) < 0.05 * np.abs(misses[False]))
