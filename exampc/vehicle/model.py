"""The NMPC's prediction model: a fused kinematic/dynamic bicycle in the path frame.

States x (8): s (progress along the path, m), w (lateral offset, left
positive, m), theta (heading error, rad), vx, vy (body-frame velocity, m/s),
r (yaw rate, rad/s), delta (steering angle, rad), t_r (normalized throttle,
-1 full brake .. 1 full drive, -). Controls u (2): steering rate (rad/s) and
throttle rate (1/s). The path enters through its curvature kappa (1/m) at s.

Lateral tire forces are Pacejka (B, C, peak mu Fz, no E term, no load
transfer; the plant has those). The yaw and lateral accelerations blend from
the kinematic bicycle (well posed at standstill) to the dynamic one around
`blend_speed`; slip angles use a regularized speed, and brakes and rolling
resistance fade under `stop_speed`, so the model stays smooth and finite at
vx = 0. Every function here takes and returns CasADi expressions (SX or MX).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from exampc.vehicle.params import GRAVITY, VehicleParams

STATES = ("s", "w", "theta", "vx", "vy", "r", "delta", "t_r")
CONTROLS = ("steer_rate", "throttle_rate")
SLIP_SPEED = 0.5  # m/s: regularizes slip angles at standstill


def smooth_pos(x, eps: float = 0.05):
    """A smooth max(x, 0)."""
    return 0.5 * (x + ca.sqrt(x * x + eps * eps))


def drive_limit(p: VehicleParams, vx):
    """Largest drive force at speed vx (N): peak force, capped by power, smoothly."""
    return p.power / ca.sqrt(vx * vx + (p.power / p.drive_force) ** 2)


def longitudinal_force(p: VehicleParams, vx, t_r):
    """Net longitudinal force (N) for throttle t_r at speed vx, resistances included."""
    drive = smooth_pos(t_r)
    brake = t_r - drive  # <= 0
    fade = ca.tanh(vx / p.stop_speed)  # brakes and rolling hold a stopped car, never push back
    return (
        drive_limit(p, vx) * drive
        + p.brake_force * brake * fade
        - p.drag * vx * vx
        - p.rolling * p.mass * GRAVITY * fade
    )


def axle_loads(p: VehicleParams, vx):
    """Static axle loads plus downforce (N), front and rear."""
    aero = p.downforce * vx * vx
    front = p.mass * GRAVITY * p.lr / p.wheelbase + p.downforce_front * aero
    rear = p.mass * GRAVITY * p.lf / p.wheelbase + (1.0 - p.downforce_front) * aero
    return front, rear


def pacejka(b: float, c: float, peak, alpha):
    """Pacejka lateral force (N) at slip angle alpha (rad), without curvature factor."""
    return peak * ca.sin(c * ca.atan(b * alpha))


def slip_angles(p: VehicleParams, x):
    """Front and rear slip angle (rad) of the path-frame state x."""
    vy, r, delta = x[4], x[5], x[6]
    speed = ca.sqrt(x[3] * x[3] + SLIP_SPEED**2)
    return delta - ca.atan((vy + p.lf * r) / speed), -ca.atan((vy - p.lr * r) / speed)


def body_dynamics(p: VehicleParams, x, u, peaks=None):
    """d/dt of (vx, vy, r, delta, t_r) for body states x[3:8] and controls u.

    peaks: (front, rear) peak lateral tire forces (N), by default mu times the
    axle loads of `axle_loads`; a caller with a richer tire balance passes its own.
    """
    vx, vy, r, delta, t_r = x[3], x[4], x[5], x[6], x[7]
    steer_rate, throttle_rate = u[0], u[1]
    if peaks is None:
        fzf, fzr = axle_loads(p, vx)
        peaks = (p.mu * fzf, p.mu * fzr)
    alpha_f, alpha_r = slip_angles(p, x)
    fyf = pacejka(p.pacejka_b, p.pacejka_c, peaks[0], alpha_f)
    fyr = pacejka(p.pacejka_b, p.pacejka_c, peaks[1], alpha_r)
    fx = longitudinal_force(p, vx, t_r)

    dynamic = 0.5 * (1.0 + ca.tanh((vx - p.blend_speed) / p.blend_width))
    # Slip angles mean nothing at standstill: there the front tire force fades out of vx_dot.
    vx_dot = (fx - dynamic * fyf * ca.sin(delta)) / p.mass + vy * r
    vy_dyn = (fyr + fyf * ca.cos(delta)) / p.mass - vx * r
    r_dyn = (p.lf * fyf * ca.cos(delta) - p.lr * fyr) / p.yaw_inertia
    # Kinematic bicycle: r = vx tan(delta) / L, vy = lr r; differentiate in time.
    r_kin = (vx_dot * ca.tan(delta) + vx * steer_rate / ca.cos(delta) ** 2) / p.wheelbase
    vy_kin = p.lr * r_kin
    vy_dot = dynamic * vy_dyn + (1.0 - dynamic) * vy_kin
    r_dot = dynamic * r_dyn + (1.0 - dynamic) * r_kin
    return ca.vertcat(vx_dot, vy_dot, r_dot, steer_rate, throttle_rate)


def path_dynamics(p: VehicleParams, x, u, kappa, peaks=None):
    """dx/dt of the 8 path-frame states for controls u at path curvature kappa (1/m).

    peaks: of the lateral tire forces, see `body_dynamics`.
    """
    w, theta, vx, vy, r = x[1], x[2], x[3], x[4], x[5]
    s_dot = (vx * ca.cos(theta) - vy * ca.sin(theta)) / (1.0 - kappa * w)
    w_dot = vx * ca.sin(theta) + vy * ca.cos(theta)
    theta_dot = r - kappa * s_dot
    return ca.vertcat(s_dot, w_dot, theta_dot, body_dynamics(p, x, u, peaks))


def model_function(p: VehicleParams) -> ca.Function:
    """The model as a numeric CasADi Function (x[8], u[2], kappa) -> dx/dt, for checks."""
    x, u, kappa = ca.SX.sym("x", 8), ca.SX.sym("u", 2), ca.SX.sym("kappa")
    return ca.Function("path_dynamics", [x, u, kappa], [path_dynamics(p, x, u, kappa)])


# Half width of the rounding of the curvature window's corners, in sample spacings.
CURVATURE_ROUNDING = 0.25


def curvature_at(s, samples, spacing):
    """kappa(s) (1/m) through curvature samples taken every `spacing` m, smooth in s.

    samples: CasADi vector of kappa at s = 0, spacing, 2 spacing, ... (relative
    progress, the window the NMPC sees); s beyond the window tends to the end value.
    kappa(u) = a + sum_i c_i sqrt((u - i)^2 + e^2), u = s / spacing and
    e = CURVATURE_ROUNDING, with sum_i c_i = 0, through every sample: the straight
    lines between the samples (which are a + sum_i c_i |u - i|) with their corners
    rounded, so the dynamics' Jacobian is continuous in s. With sharp corners it
    jumps at every sample, and the SQP was seen to cycle between two iterates with
    collocation points either side of one (AVP: 7 % of the steps of a replayed
    campaign ran to the iteration limit).
    """
    n = int(samples.shape[0])
    weights = ca.mtimes(ca.DM(_rounded_weights(n)), samples)  # a, c_0 .. c_n-1
    u, e2 = s / spacing, CURVATURE_ROUNDING**2
    return weights[0] + sum(weights[1 + i] * ca.sqrt((u - i) ** 2 + e2) for i in range(n))


@functools.lru_cache(maxsize=8)
def _rounded_weights(n: int) -> np.ndarray:
    """(n + 1, n) map from n samples to a, c_0 .. c_n-1 of `curvature_at`."""
    k = np.arange(n)
    system = np.zeros((n + 1, n + 1))
    system[:n, 0] = 1.0
    system[:n, 1:] = np.sqrt((k[:, None] - k[None, :]) ** 2 + CURVATURE_ROUNDING**2)
    system[n, 1:] = 1.0  # sum c_i = 0: level beyond both ends
    return np.linalg.solve(system, np.vstack([np.eye(n), np.zeros((1, n))]))
