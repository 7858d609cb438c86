"""Autonomous racing: a lap-time NMPC on a track, and its closed loop.

The OCP maximizes progress s at the end of a 7 s horizon (3 sections of order
4, 20 ms control period) in the path frame of the track's centerline, with a
small regularization of the control rates. Constraints: the track width minus
a margin on w, in continuous time through the hulls, region by region from the
widths the previous plan drives past; a friction ellipse on the tire forces and
slip-angle (non-slip) limits at the collocation points; a yaw-rate limit and the
actuator limits through the hulls. The progress s is relative: each plan
starts at s = 0 at the car's position. The track's curvature enters as
parameters: at every collocation point, linearized in s about the progress the
warm start (the previous plan, shifted) reaches there.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.polynomial import legendre as npleg

from exampc.nmpc.problem import OcpDefinition, ProblemError
from exampc.spline import SplineLayout, decode
from exampc.tracks import Track
from exampc.vehicle import CONTROLS, RACE_CAR, STATES, VehicleParams
from exampc.vehicle.model import SLIP_SPEED, axle_loads, path_dynamics

LAYOUT = SplineLayout(horizon=7.0, sections=3, order=4, regions=2)
CONTROL_PERIOD = 0.02  # s
_NODES, _WEIGHTS = npleg.leggauss(LAYOUT.order)
_START, _WIDTH = LAYOUT.section_times[:-1, None], np.diff(LAYOUT.section_times)[:, None]
# The transcription enforces the dynamics at the Gauss-Legendre points of every section.
COLLOCATION_TIMES = (_START + (_NODES + 1.0) * 0.5 * _WIDTH).ravel()
# The stretch of horizon each collocation point stands for: its share of the quadrature.
_SHARE = np.concatenate([[0.0], np.cumsum(_WEIGHTS) * 0.5])
CELL_TIMES = np.append((_START + _SHARE[:-1] * _WIDTH).ravel(), LAYOUT.horizon)


@dataclass(frozen=True)
class RacingTuning:
    """Weights and limits of the racing OCP.

    margin: distance kept from each track edge, beyond half the car's width (m).
    progress: weight of -s(T) / (T v_max) (-). steer_rate, throttle_rate: weights
    of the squared control rates normalized by their limits, averaged over the
    horizon (-). grip: share of the model's friction the ellipse may use (-).
    max_slip: largest front and rear slip angle (rad). max_yaw_rate: (rad/s).
    min_speed: lowest planned speed (m/s).
    """

    margin: float = 0.5
    progress: float = 1.0
    steer_rate: float = 2e-3
    throttle_rate: float = 1e-3
    grip: float = 0.9
    max_slip: float = 0.12
    max_yaw_rate: float = 1.5
    min_speed: float = 5.0


def collocation_index(t: float) -> int:
    """Which collocation point the prediction time t (s) is."""
    k = int(np.argmin(np.abs(COLLOCATION_TIMES - t)))
    if abs(COLLOCATION_TIMES[k] - t) > 1e-9:
        raise ProblemError(f"dynamics asked at t = {t} s, which is no collocation point")
    return k


def tire_usage(car: VehicleParams, x, u):
    """Friction-ellipse usage (-) and slip angles (rad) of the model at state x."""
    vx, vy, r, delta, t_r = x[3], x[4], x[5], x[6], x[7]
    front, rear = axle_loads(car, vx)
    drive = 0.5 * (t_r + ca.sqrt(t_r * t_r + 1e-6))
    tire_fx = car.power / ca.sqrt(vx * vx + (car.power / car.drive_force) ** 2) * drive
    tire_fx += car.brake_force * (t_r - drive)
    lateral = car.mass * vx * r
    usage = (tire_fx**2 + lateral**2) / (car.mu * (front + rear)) ** 2
    speed = ca.sqrt(vx * vx + SLIP_SPEED**2)
    alpha_f = delta - ca.atan((vy + car.lf * r) / speed)
    alpha_r = -ca.atan((vy - car.lr * r) / speed)
    return usage, alpha_f, alpha_r


def racing_ocp(
    car: VehicleParams = RACE_CAR,
    tuning: RacingTuning = RacingTuning(),
    width: tuple[float, float] = (6.0, 6.0),
) -> OcpDefinition:
    """The lap-time OCP for `car`.

    width: (right, left) distance from the centerline to the edges (m), giving
    the default w bounds; a closed loop tightens them region by region (see
    `width_bounds`). Parameters: see `curvature_parameters`.
    """
    horizon = LAYOUT.horizon
    n = len(COLLOCATION_TIMES)

    def dynamics(x, u, p, t):
        # Curvature linearized in s about the guessed progress at this collocation point.
        k = collocation_index(float(t))
        kappa = p[n + k] + p[2 * n + k] * (x[0] - p[k])
        return path_dynamics(car, x, u, kappa)

    def stage_cost(x, u, p, t):
        steer = u[0] / car.max_steer_rate
        throttle = u[1] / car.max_throttle_rate
        return (tuning.steer_rate * steer**2 + tuning.throttle_rate * throttle**2) / horizon

    def terminal_cost(x, p):
        return -tuning.progress * x[0] / (horizon * car.max_speed)

    def path_constraints(x, u, p, t):
        usage, alpha_f, alpha_r = tire_usage(car, x, u)
        slip = tuning.max_slip
        return ca.vertcat(
            tuning.grip**2 - usage,
            slip - alpha_f,
            slip + alpha_f,
            slip - alpha_r,
            slip + alpha_r,
        )

    keep = 0.5 * car.width + tuning.margin
    return OcpDefinition(
        states=STATES,
        controls=CONTROLS,
        parameters=tuple(
            f"{name}_{k}" for name in ("s_guess", "kappa", "dkappa") for k in range(n)
        ),
        dynamics=dynamics,
        stage_cost=stage_cost,
        terminal_cost=terminal_cost,
        path_constraints=path_constraints,
        layout=LAYOUT,
        bounds={
            "w": (-(width[0] - keep), width[1] - keep),
            "vx": (tuning.min_speed, car.max_speed),
            "r": (-tuning.max_yaw_rate, tuning.max_yaw_rate),
            "delta": (-car.max_steer, car.max_steer),
            "t_r": (-1.0, 1.0),
            "steer_rate": (-car.max_steer_rate, car.max_steer_rate),
            "throttle_rate": (-car.max_throttle_rate, car.max_throttle_rate),
        },
        scale={
            "s": 300.0,
            "w": 3.0,
            "theta": 0.1,
            "vx": 50.0,
            "vy": 1.0,
            "r": 0.5,
            "delta": 0.1,
            "t_r": 1.0,
            "steer_rate": 0.5,
            "throttle_rate": 4.0,
        },
        relative=("s",),
    )


def curvature_parameters(track: Track, s: float, s_plan: np.ndarray) -> np.ndarray:
    """The OCP parameters for the car at arc length s (m) and a guessed plan of s.

    s_plan: (sections, order + 1) coefficients of the relative progress (m), the
    warm start. Returns the guessed progress at the collocation times (m), and
    the curvature (1/m) averaged over the stretch of track each collocation
    point stands for, with the slope of that average as the stretch moves
    (1/m^2). Averaging is what lets a few collocation points per section see
    corners shorter than their spacing (50 m and more at speed).
    """
    s_mid = decode(LAYOUT, s_plan, COLLOCATION_TIMES)
    edges = decode(LAYOUT, s_plan, CELL_TIMES)
    lo = np.minimum(edges[:-1], s_mid - 0.5)
    hi = np.maximum(edges[1:], s_mid + 0.5)
    frac = np.linspace(0.0, 1.0, 17)
    kappa = track.centerline.curvature(s + lo[:, None] + (hi - lo)[:, None] * frac)
    mean = np.trapezoid(kappa, frac, axis=1)
    slope = (kappa[:, -1] - kappa[:, 0]) / (hi - lo)
    return np.concatenate([s_mid, mean, slope])
