"""The quasi-steady-state (QSS) lap: a point mass on the centerline at the car's limits."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize import brentq
from test_tracks import stadium_points

from exampc.tracks import cornering_speed, from_points, qss_lap
from exampc.vehicle import RACE_CAR
from exampc.vehicle.params import GRAVITY


def stadium(straight: float, radius: float):
    """A stadium circuit (m), points every 2 m, 6 m wide each side."""
    s = np.arange(0.0, 2 * straight + 2 * np.pi * radius, 2.0)
    x, y = stadium_points(s, straight, radius)
    width = np.full(len(s), 6.0)
    return from_points("stadium", x, y, width, width, smoothing=0.0)


def resistance(car, v):
    """Drag and rolling resistance (N) at speed v (m/s)."""
    return car.drag * v * v + car.rolling * car.mass * GRAVITY


def drive(car, v):
    return car.power / np.sqrt(v * v + (car.power / car.drive_force) ** 2)


def test_a_ring_runs_at_the_cornering_limit_with_downforce():
    radius = 100.0
    a = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    width = np.full(len(a), 6.0)
    ring = from_points("ring", radius * np.cos(a), radius * np.sin(a), width, width, smoothing=0.0)
    lap = qss_lap(ring, RACE_CAR)
    # v^2 / R = mu (g + D v^2 / m): downforce lets it run faster than sqrt(mu g R).
    car = RACE_CAR
    v = np.sqrt(car.mu * GRAVITY / (1.0 / radius - car.mu * car.downforce / car.mass))
    assert v > 1.2 * np.sqrt(car.mu * GRAVITY * radius)
    np.testing.assert_allclose(lap.speed, v, rtol=5e-3)
    assert lap.time == pytest.approx(2 * np.pi * radius / v, rel=5e-3)


def test_a_long_straight_reaches_the_power_limited_top_speed():
    track = stadium(straight=6000.0, radius=60.0)
    # Without the speed cap the car runs to where drive force meets drag and rolling.
    free = dataclasses.replace(RACE_CAR, max_speed=200.0)
    top = brentq(lambda v: drive(free, v) - resistance(free, v), 50.0, 200.0)
    lap = qss_lap(track, free)
    assert 0.97 * top < lap.speed.max() <= top
    # The car's own top speed caps it.
    capped = qss_lap(track, RACE_CAR)
    assert capped.speed.max() == pytest.approx(RACE_CAR.max_speed)
    assert capped.time > lap.time


def test_the_passes_respect_the_limits():
    car = RACE_CAR
    track = stadium(straight=800.0, radius=40.0)
    lap = qss_lap(track, car)
    v, ds = lap.speed, np.diff(lap.s)
    kappa = track.curvature(lap.s)  # averaged: what the car drives by
    assert np.all(v <= cornering_speed(car, kappa) + 1e-9)
    # Acceleration between points against what the tires, motor and brakes give at the
    # speed the step starts from (the forward pass speeds up, the backward one slows down).
    accel = np.diff(v**2) / (2 * ds)
    start = np.where(accel > 0, v[:-1], v[1:])
    bend = np.where(accel > 0, kappa[:-1], kappa[1:])
    grip = car.mu * (GRAVITY + car.downforce * start**2 / car.mass)
    tire = np.sqrt(np.maximum(grip**2 - (start**2 * np.abs(bend)) ** 2, 0.0))
    most = np.minimum(drive(car, start) / car.mass, tire) - resistance(car, start) / car.mass
    least = -np.minimum(car.brake_force / car.mass, tire) - resistance(car, start) / car.mass
    speeding, slowing = accel > 0, accel < 0
    assert np.all(accel[speeding] <= most[speeding] + 1e-6)
    assert np.all(accel[slowing] >= least[slowing] - 1e-6)
    # Limits are reached: full drive out of the corners, full braking into them.
    assert np.max(accel / np.maximum(most, 1e-9)) > 0.99
    assert np.max(accel / least) > 0.99
    # Corner to straight and back: slow in the corners, near top speed on the straights.
    apex = np.interp(800.0 + np.pi * 40.0 / 2, lap.s, v)
    assert apex == pytest.approx(float(cornering_speed(car, 1 / 40.0)), rel=1e-2)
    assert v.max() > 75.0


def test_a_lap_from_a_rolling_start_pays_for_the_speed_it_lacks():
    car = RACE_CAR
    track = stadium(straight=800.0, radius=40.0)  # s = 0 on a straight
    flying = qss_lap(track, car)
    v0 = flying.speed[0]
    same = qss_lap(track, car, start_speed=v0)
    assert same.speed[0] == pytest.approx(v0)
    assert same.time <= flying.time + 1e-9  # and nothing past the line slows it down
    rolling = qss_lap(track, car, start_speed=0.5 * v0)
    standing = qss_lap(track, car, start_speed=0.0)
    assert standing.time > rolling.time > same.time + 0.5
    # From standstill the first step takes what the motor gives less the rolling resistance.
    ds = standing.s[1] - standing.s[0]
    gain = (drive(car, 0.0) - resistance(car, 0.0)) / car.mass
    assert standing.speed[0] == 0.0
    assert standing.speed[1] == pytest.approx(np.sqrt(2.0 * gain * ds))
    # A start faster than the car can take the line's bend, or than its top speed: capped.
    fast = qss_lap(track, car, start_speed=500.0)
    assert fast.speed[0] == pytest.approx(cornering_speed(car, track.curvature(0.0)))
    with pytest.raises(ValueError, match=r"start speed must be >= 0 m/s, got -1\.0"):
        qss_lap(track, car, start_speed=-1.0)
