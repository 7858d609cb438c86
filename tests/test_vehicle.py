"""Vehicle models: the NMPC's fused bicycle is well posed at standstill and blends into
the dynamic one; the plant accelerates, brakes to a stop without rolling back, lags
its actuators; the parameter sets are the vehicles they claim to be."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from exampc.vehicle import AVP_PROTOTYPE, RACE_CAR, Plant, PlantState
from exampc.vehicle.model import curvature_at, model_function, path_dynamics
from exampc.vehicle.plant import Noise

F = model_function(AVP_PROTOTYPE)


def xdot(x, u=(0.0, 0.0), kappa=0.0):
    return np.array(F(x, u, kappa)).ravel()


def test_model_is_finite_with_finite_derivatives_at_standstill():
    x, u, k = ca.SX.sym("x", 8), ca.SX.sym("u", 2), ca.SX.sym("k")
    f = path_dynamics(AVP_PROTOTYPE, x, u, k)
    jac = ca.Function("j", [x, u, k], [ca.jacobian(f, ca.vertcat(x, u))])
    for state in ([0, 0, 0, 0, 0, 0, 0.3, -1.0], [0, 0.5, 0.1, 0, 0, 0, -0.6, 1.0]):
        assert np.all(np.isfinite(xdot(state, (0.5, 1.0), 0.2)))
        assert np.all(np.isfinite(np.array(jac(state, [0.5, 1.0], 0.2))))


def test_a_braking_car_at_rest_stays_at_rest():
    d = xdot([0, 0, 0, 0, 0, 0, 0.2, -1.0])
    assert abs(d[3]) < 5e-3 and d[0] == 0.0
    # Coasting at rest creeps by less than 0.1 m/s^2 (the smooth drive/brake split).
    assert abs(xdot([0, 0, 0, 0, 0, 0, 0, 0])[3]) < 0.1


def test_low_speed_yaw_follows_the_kinematic_bicycle():
    vx, delta, steer_rate = 0.3, 0.2, 0.4
    r = vx * np.tan(delta) / AVP_PROTOTYPE.wheelbase  # on the kinematic bicycle already
    d = xdot([0, 0, 0, vx, AVP_PROTOTYPE.lr * r, r, delta, 0.0], (steer_rate, 0.0))
    r_kin_dot = (d[3] * np.tan(delta) + vx * steer_rate / np.cos(delta) ** 2) / (
        AVP_PROTOTYPE.wheelbase
    )
    assert d[5] == pytest.approx(r_kin_dot, rel=0.05)


def test_dynamic_regime_turns_left_for_left_steering_and_mirrors():
    left = xdot([0, 0, 0, 5.0, 0, 0, 0.1, 0.0])
    right = xdot([0, 0, 0, 5.0, 0, 0, -0.1, 0.0])
    assert left[5] > 0 and left[4] > 0  # yaw and lateral acceleration to the left
    np.testing.assert_allclose(left[[4, 5]], -right[[4, 5]], rtol=1e-9)


def test_path_frame_on_a_curve_heading_error_grows_when_going_straight():
    # Driving straight along a left curve: the path turns away, theta becomes negative.
    d = xdot([0, 0, 0, 4.0, 0, 0, 0, 0], kappa=0.1)
    assert d[0] == pytest.approx(4.0) and d[2] == pytest.approx(-0.4)


def test_curvature_window_passes_through_its_samples_smoothly_and_levels_off():
    s = ca.SX.sym("s")
    samples = ca.DM([0.0, 0.1, 0.2, 0.05, -0.1])
    kappa = curvature_at(s, samples, 2.0)
    f = ca.Function("k", [s], [kappa])
    slope = ca.Function("dk", [s], [ca.jacobian(kappa, s)])
    values = [float(f(2.0 * i)) for i in range(5)]
    np.testing.assert_allclose(values, np.array(samples).ravel(), atol=1e-12)
    # Between samples close to the straight lines (corners rounded); the slope has no jump
    # at a sample, where the straight lines' jumps from +0.05 to -0.075 per m.
    assert float(f(1.0)) == pytest.approx(0.05, abs=0.01)
    assert float(f(5.0)) == pytest.approx(0.125, abs=0.015)
    left, right = float(slope(4.0 - 1e-6)), float(slope(4.0 + 1e-6))
    assert left == pytest.approx(right, abs=1e-4) and abs(left) < 0.05
    # Beyond the window it tends to the end values (the slope dies away).
    assert float(f(60.0)) == pytest.approx(-0.1, abs=0.025)
    assert abs(float(slope(60.0))) < 1e-4 and abs(float(slope(-60.0))) < 1e-4


def drive(plant, state, steer, throttle, seconds):
    n = round(seconds / plant.step)
    return plant.advance(state, [steer] * n, [throttle] * n)


def test_plant_accelerates_turns_and_brakes_to_a_stop_without_rolling_back():
    plant = Plant(AVP_PROTOTYPE)
    state = drive(plant, PlantState(0, 0, 0, 0), 0.0, 0.5, 3.0)
    assert 2.0 < state.vx < 8.0
    turning = drive(plant, state, 0.3, 0.0, 1.0)
    assert turning.r > 0.1 and turning.psi > 0.1
    stopped = drive(plant, turning, 0.0, -1.0, 4.0)
    assert abs(stopped.vx) < 0.02
    assert drive(plant, stopped, 0.0, -1.0, 2.0).vx > -1e-3


def test_plant_actuators_lag_and_are_limited():
    plant = Plant(AVP_PROTOTYPE)
    after = drive(plant, PlantState(0, 0, 0, 2.0), 1.0, 0.0, 0.1)
    # The command is out of range (clipped to max_steer) and the rate is limited.
    assert after.delta == pytest.approx(0.1 * AVP_PROTOTYPE.max_steer_rate, rel=0.05)
    settled = drive(plant, after, 1.0, 0.0, 2.0)
    assert settled.delta == pytest.approx(AVP_PROTOTYPE.max_steer)


def test_plant_is_deterministic_and_noise_touches_only_measurements():
    noisy = Plant(AVP_PROTOTYPE, noise=Noise(), seed=3)
    state = PlantState(1.0, 2.0, 0.3, 3.0)
    assert drive(Plant(AVP_PROTOTYPE), state, 0.1, 0.2, 1.0) == drive(noisy, state, 0.1, 0.2, 1.0)
    seen = noisy.measure(state)
    assert seen != state and abs(seen.x - state.x) < 0.2
    assert Plant(AVP_PROTOTYPE, noise=Noise(), seed=3).measure(state) == seen


def test_plant_rejects_a_non_positive_step():
    with pytest.raises(ValueError, match="step"):
        Plant(AVP_PROTOTYPE, step=0.0)


def test_parameter_sets_are_the_vehicles_they_claim():
    assert AVP_PROTOTYPE.max_speed == pytest.approx(20 / 3.6)
    assert 700 <= RACE_CAR.mass <= 800
    v = 300 / 3.6
    assert RACE_CAR.downforce * v**2 > RACE_CAR.mass * 9.81  # more than 1 g of downforce


def test_race_car_plant_tops_out_near_330_kmh():
    plant = Plant(RACE_CAR, step=0.005)
    state = drive(plant, PlantState(0, 0, 0, 1.0), 0.0, 1.0, 40.0)
    assert 280 < state.vx * 3.6 < 370
