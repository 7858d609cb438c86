"""The plant: a richer vehicle than the NMPC's model, simulated in the world frame.

What the plant has that the prediction model lacks (the model mismatch is the
point): combined-slip tires (friction ellipse) with the Pacejka E factor,
longitudinal load transfer, rear-wheel drive with a front/rear brake split,
first-order steering and drive lag with rate and range limits, a heavier car
and slightly different tires (`Mismatch`), and optional measurement noise.
It is integrated by fixed-step RK4 (`step`, s) in plain Python floats, which is
faster than numpy for 8 states.

State (`PlantState`): x, y (m), psi (rad), vx, vy (m/s, body frame), r
(rad/s), delta (actual steering, rad), t_r (actual normalized throttle, -).
Inputs: commanded steering angle (rad) and commanded throttle (-), from the
NMPC's plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from exampc.vehicle.params import GRAVITY, VehicleParams

KINEMATIC_RELAX = 0.05  # s: how fast vy, r settle on the kinematic values at low speed


def _axpy(s: list[float], k: list[float], h: float) -> list[float]:
    """s + h k for lists of floats."""
    return [a + h * b for a, b in zip(s, k, strict=True)]


@dataclass(frozen=True)
class PlantState:
    """World-frame plant state; see the module docstring for units."""

    x: float
    y: float
    psi: float
    vx: float
    vy: float = 0.0
    r: float = 0.0
    delta: float = 0.0
    t_r: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, f.name) for f in fields(self)])


@dataclass(frozen=True)
class Mismatch:
    """How the plant differs from the parameter set the NMPC uses (factors, -)."""

    mass: float = 1.06  # a passenger and luggage
    mu: float = 0.95
    stiffness: float = 0.9  # Pacejka B
    drag: float = 1.1


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the measurement noise (m, rad, m/s, rad/s)."""

    position: float = 0.02
    heading: float = 0.004
    speed: float = 0.02
    yaw_rate: float = 0.005


@dataclass
class Plant:
    """Fixed-step simulation of the vehicle `params` with `mismatch`.

    step: integration step (s); noise: measurement noise or None; seed: of the noise.
    """

    params: VehicleParams
    step: float = 0.002
    mismatch: Mismatch = field(default_factory=Mismatch)
    noise: Noise | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.step <= 0:
            raise ValueError(f"plant step must be positive seconds, got {self.step}")
        self._rng = np.random.default_rng(self.seed)
        p, m = self.params, self.mismatch
        self._mass = p.mass * m.mass
        self._inertia = p.yaw_inertia * m.mass
        self._mu = p.mu * m.mu
        self._b = p.pacejka_b * m.stiffness
        self._drag = p.drag * m.drag

    # -- physics -------------------------------------------------------------
    def _tire(self, load: float, alpha: float, fx: float) -> tuple[float, float]:
        """Axle forces (N): longitudinal clipped to friction, lateral from the ellipse."""
        p = self.params
        peak = self._mu * max(load, 0.0)
        fx = max(-peak, min(peak, fx))
        fy_peak = math.sqrt(max(peak * peak - fx * fx, 0.0))
        ba = self._b * alpha
        fy = fy_peak * math.sin(p.pacejka_c * math.atan(ba - p.pacejka_e * (ba - math.atan(ba))))
        return fx, fy

    def derivative(self, s: list[float], steer_cmd: float, throttle_cmd: float) -> list[float]:
        """d/dt of the state list (x, y, psi, vx, vy, r, delta, t_r)."""
        p = self.params
        _, _, psi, vx, vy, r, delta, t_r = s
        mass, length = self._mass, p.wheelbase
        # Actuators: first-order lag, rate-limited; range limits are applied in `advance`.
        steer_rate = (steer_cmd - delta) / p.steer_lag
        steer_rate = max(-p.max_steer_rate, min(p.max_steer_rate, steer_rate))
        throttle_rate = (throttle_cmd - t_r) / p.drive_lag
        # Longitudinal forces: rear-wheel drive, split brakes, fading at standstill.
        fade = math.tanh(vx / p.stop_speed)
        drive = p.power / math.sqrt(vx * vx + (p.power / p.drive_force) ** 2) * max(t_r, 0.0)
        brake = p.brake_force * min(t_r, 0.0) * fade
        resist = self._drag * vx * vx + p.rolling * mass * GRAVITY * fade
        ax = (drive + brake - resist) / mass
        # Loads: static, downforce, and longitudinal transfer.
        aero = p.downforce * vx * vx
        transfer = mass * ax * p.cg_height / length
        fzf = mass * GRAVITY * p.lr / length + p.downforce_front * aero - transfer
        fzr = mass * GRAVITY * p.lf / length + (1.0 - p.downforce_front) * aero + transfer
        speed = math.sqrt(vx * vx + 1.0)
        alpha_f = delta - math.atan((vy + p.lf * r) / speed)
        alpha_r = -math.atan((vy - p.lr * r) / speed)
        fxf, fyf = self._tire(fzf, alpha_f, p.brake_front * brake)
        fxr, fyr = self._tire(fzr, alpha_r, drive + (1.0 - p.brake_front) * brake)
        cd, sd = math.cos(delta), math.sin(delta)
        dynamic = 0.5 * (1.0 + math.tanh((vx - p.blend_speed) / p.blend_width))
        vx_dot = (fxf * cd - dynamic * fyf * sd + fxr - resist) / mass + vy * r
        vy_dyn = (fxf * sd + fyf * cd + fyr) / mass - vx * r
        r_dyn = (p.lf * (fxf * sd + fyf * cd) - p.lr * fyr) / self._inertia
        # Low speed: relax onto the kinematic bicycle, which slip angles cannot describe.
        r_kin = vx * math.tan(delta) / length
        vy_dot = dynamic * vy_dyn + (1.0 - dynamic) * (p.lr * r_kin - vy) / KINEMATIC_RELAX
        r_dot = dynamic * r_dyn + (1.0 - dynamic) * (r_kin - r) / KINEMATIC_RELAX
        c, sn = math.cos(psi), math.sin(psi)
        return [vx * c - vy * sn, vx * sn + vy * c, r, vx_dot, vy_dot, r_dot, steer_rate,
                throttle_rate]  # fmt: skip

    def advance(self, state: PlantState, steer_cmd, throttle_cmd) -> PlantState:
        """Integrate over len(steer_cmd) steps, holding each command for one step."""
        p = self.params
        s = [float(v) for v in state.as_array()]
        h = self.step
        for sc, tc in zip(steer_cmd, throttle_cmd, strict=True):
            sc = max(-p.max_steer, min(p.max_steer, float(sc)))
            tc = max(-1.0, min(1.0, float(tc)))
            k1 = self.derivative(s, sc, tc)
            k2 = self.derivative(_axpy(s, k1, 0.5 * h), sc, tc)
            k3 = self.derivative(_axpy(s, k2, 0.5 * h), sc, tc)
            k4 = self.derivative(_axpy(s, k3, h), sc, tc)
            slope = [
                b1 + 2.0 * b2 + 2.0 * b3 + b4 for b1, b2, b3, b4 in zip(k1, k2, k3, k4, strict=True)
            ]
            s = _axpy(s, slope, h / 6.0)
            s[6] = max(-p.max_steer, min(p.max_steer, s[6]))
            s[7] = max(-1.0, min(1.0, s[7]))
        if not all(math.isfinite(v) for v in s):
            raise FloatingPointError(f"plant state became non-finite: {s}")
        return PlantState(*s)

    def measure(self, state: PlantState) -> PlantState:
        """The state as the controller sees it: with measurement noise if configured."""
        if self.noise is None:
            return state
        n, e = self.noise, self._rng.standard_normal(6)
        return PlantState(
            x=state.x + n.position * e[0],
            y=state.y + n.position * e[1],
            psi=state.psi + n.heading * e[2],
            vx=state.vx + n.speed * e[3],
            vy=state.vy + n.speed * e[4],
            r=state.r + n.yaw_rate * e[5],
            delta=state.delta,
            t_r=state.t_r,
        )
