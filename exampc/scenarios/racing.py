"""Autonomous racing: a lap-time NMPC on a track, and its closed loop.

The OCP maximizes progress s at the end of a 7 s horizon (3 sections of order
4, over 0.7, 1.75 and 4.55 s; 20 ms control period) in the path frame of the
track's centerline, with a small regularization of the control rates. Its
dynamics are the prediction model's with the plant's tire balance on top
(`combined_slip_dynamics`: friction ellipse over loads with longitudinal
transfer), without which the plan turned in braking from 300 km/h as if the car
understeered and the plant spun (the built-in tracks of seeds 1 and 2).
Constraints through the hulls (in continuous time): w within the track width
minus half the car and a margin, and the yaw rate within the friction limit at
the planned speed, both region by region from what the previous plan (shifted)
drives past; the actuator limits. At the collocation points: per-axle friction
usage with load transfer, the lateral acceleration, and front and rear slip
angles (`grip_constraints`); those the measured state already breaks are
relaxed, fading over RELAX_TIME. Width, yaw-rate and grip constraints are soft
(exact L1 penalties, `RacingTuning`): the plant, richer than the model, slides
where the model does not, and a hard constraint it already breaks made the
QP infeasible there. The progress s is relative: each plan starts at s = 0 at
the car's position. The track's curvature enters as parameters: at every
collocation point, averaged over the stretch of track that point stands for
and linearized in s about the progress the warm start reaches there
(`curvature_parameters`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np
from numpy.polynomial import legendre as npleg

from exampc.closedloop import ClosedLoop, Observation
from exampc.hull import region_times
from exampc.logformat import ClosedLoopLog
from exampc.nmpc import DEFAULT_WARM_START, Nmpc
from exampc.nmpc.problem import OcpDefinition, ProblemError
from exampc.nmpc.solvers import RTI_TOL_FEAS
from exampc.scenarios import DEFAULT_SOLVER
from exampc.spline import SplineLayout, decode, fit
from exampc.tracks import (
    GENERATED,
    Track,
    TrackError,
    cornering_speed,
    generated_track,
    parse_track,
    qss_lap,
)
from exampc.vehicle import CONTROLS, RACE_CAR, STATES, Plant, PlantState, VehicleParams
from exampc.vehicle.model import (
    axle_loads,
    drive_limit,
    pacejka,
    path_dynamics,
    slip_angles,
    smooth_pos,
)
from exampc.vehicle.params import GRAVITY
from exampc.vehicle.plant import Mismatch, Noise

# 3 sections of order 4 (15 coefficients per variable), the first 0.7 s short: equal
# sections (2.33 s) collocate the dynamics too coarsely for the yaw and slip of the car
# at the limit, and its first plan is what drives it (a spin out of the corners).
LAYOUT = SplineLayout(horizon=7.0, sections=(-1.0, -0.8, -0.3, 1.0), order=4, regions=2)
CONTROL_PERIOD = 0.02  # s
RELAX_TIME = 1.0  # s over which the plan must come back within the constraints x0 breaks
N_PATH = 8  # path constraints (see grip_constraints)
# A race team identifies its car closely: half the AVP prototype's model mismatch.
RACE_MISMATCH = Mismatch(mass=1.03, mu=0.975, stiffness=0.95, drag=1.05)
# see racing_nmpc
SQP_OPTIONS = {
    "tol_cost": 1e-4,
    "max_iter": 30,
    "damping_decay": 0.5,
    "damping_off": 1e-4,
    "project_start": RTI_TOL_FEAS,
    "row_penalties": True,
    "convexify": False,
    "frozen": False,
}
PAD_S = 5.0  # m of track either side of a hull region's guessed stretch for its width bound
_NODES, _WEIGHTS = npleg.leggauss(LAYOUT.order)
_START, _WIDTH = LAYOUT.section_times[:-1, None], np.diff(LAYOUT.section_times)[:, None]
# The transcription enforces the dynamics at the Gauss-Legendre points of every section.
COLLOCATION_TIMES = (_START + (_NODES + 1.0) * 0.5 * _WIDTH).ravel()
# The stretch of horizon each collocation point stands for: its share of the quadrature.
_SHARE = np.concatenate([[0.0], np.cumsum(_WEIGHTS) * 0.5])
CELL_TIMES = np.append((_START + _SHARE[:-1] * _WIDTH).ravel(), LAYOUT.horizon)
FIT_TIMES = np.linspace(0.0, LAYOUT.horizon, 351)  # s, 20 ms apart: samples to fit a plan to


@dataclass(frozen=True)
class RacingTuning:
    """Weights and limits of the racing OCP.

    margin: distance kept from each track edge, beyond half the car's width (m):
    the plant, richer than the model, strays past its plans, most where it slides
    through a chicane it came into at the limit (generated circuit 2: the centre 2.6 m
    past the plans' bound, 0.56 m off the track at a margin of 1 m; at 1.5 m nine of
    the ten generated circuits stayed inside, at 1.75 m all ten and the noisy
    public-format file of the tests, within 0.95-1.05x their QSS laps).
    progress: weight of -s(T) / (T v_max) (-). steer_rate, throttle_rate: weights
    of the squared control rates normalized by their limits, averaged over the
    horizon (-); the steering one damps the weave of the plant at 300 km/h.
    grip: share of the model's friction the ellipse may use (-).
    max_slip: largest front and rear slip angle (rad): 0.08 keeps the tires short
    of their peak (0.17 rad), a margin for the plant's weaker, load-sensitive tires.
    max_yaw_rate: (rad/s); at speed the lateral acceleration
    limit vx r <= grip mu (g + D vx^2 / m) is tighter.
    min_speed: lowest planned speed (m/s).
    width_penalty: weight of the L1 penalty on leaving the track width (per m
    and hull region, -), yaw_rate_penalty (per rad/s) on the yaw-rate bound,
    path_penalty on the grip constraints (per unit of `grip_constraints`): the
    constraints are soft, so the QP is always feasible; the weights are far
    above what a metre of width or a unit of grip is worth in progress (1 m of
    progress is 1 / (T v_max) = 0.0016), so the plan keeps them where it can.
    """

    margin: float = 1.75
    progress: float = 1.0
    steer_rate: float = 0.5
    throttle_rate: float = 0.01
    grip: float = 0.9
    max_slip: float = 0.08
    max_yaw_rate: float = 1.5
    min_speed: float = 5.0
    width_penalty: float = 10.0
    yaw_rate_penalty: float = 10.0
    path_penalty: float = 10.0


def collocation_index(t: float) -> int:
    """Which collocation point the prediction time t (s) is."""
    k = int(np.argmin(np.abs(COLLOCATION_TIMES - t)))
    if abs(COLLOCATION_TIMES[k] - t) > 1e-9:
        raise ProblemError(f"dynamics asked at t = {t} s, which is no collocation point")
    return k


def lateral_limit(car: VehicleParams, vx):
    """Largest steady lateral acceleration of the model at speed vx (m/s^2): mu (g + D vx^2 / m)."""
    return car.mu * (GRAVITY + car.downforce * vx * vx / car.mass)


def yaw_rate_bounds(
    car: VehicleParams, tuning: RacingTuning, plan: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on r (rad/s) per section and hull region, shape (sections, regions).

    The largest yaw rate at which the lateral acceleration vx r stays within grip
    times the model's limit at any speed between the lowest and the highest the
    guessed plan (vx coefficients, m/s) reaches in the region, capped by
    max_yaw_rate. That limit, mu (g / vx + D vx / m), is largest at one of the two
    ends. (At the highest speed alone the bound was too tight wherever a region
    brakes into a corner: a long one late in the horizon, from 64 m/s at its start
    to 25 m/s in a chicane, kept the yaw rate below what the chicane needs at any
    speed, and the plans put off accelerating, step after step, on the straight
    before it.) The collocation points bound vx r exactly (`grip_constraints`).
    """
    slow, fast = (np.maximum(v, 1.0) for v in _region_extremes(plan))
    limit = np.maximum(lateral_limit(car, slow) / slow, lateral_limit(car, fast) / fast)
    limit = np.minimum(tuning.grip * limit, tuning.max_yaw_rate)
    return -limit, limit


def throttle_bounds(
    car: VehicleParams, tuning: RacingTuning, plan: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on t_r (-) per section and hull region, shape (sections, regions).

    Straight-line braking and traction within grip times each axle's friction
    (static load plus downforce) at the lowest speed the guessed plan (vx
    coefficients, m/s) reaches in the region: the model itself would brake at
    up to 4 g, the tires cannot; the hulls keep the whole t_r trajectory inside.
    """
    vx = np.maximum(_region_extremes(plan)[0], 0.0)
    front, rear = (np.asarray(a) for a in axle_loads(car, vx))
    grip = tuning.grip * car.mu
    brake = np.minimum(
        grip * front / (car.brake_front * car.brake_force),
        grip * rear / ((1.0 - car.brake_front) * car.brake_force),
    )
    drive_force = car.power / np.sqrt(vx * vx + (car.power / car.drive_force) ** 2)
    return -np.minimum(brake, 1.0), np.minimum(grip * rear / drive_force, 1.0)


def _region_extremes(plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest value of a planned variable (coefficients) per hull region."""
    span = region_times(LAYOUT)
    t = span[..., :1] + (span[..., 1:] - span[..., :1]) * np.linspace(0.0, 1.0, 5)
    values = decode(LAYOUT, plan, t.ravel()).reshape(t.shape)
    return values.min(axis=-1), values.max(axis=-1)


def axle_forces(car: VehicleParams, x):
    """Longitudinal tire force (N) and load (N) of the front and rear axle, CasADi.

    Rear-wheel drive, the plant's brake split, and the longitudinal load transfer
    of drive, brake and drag (as the plant has it; the model's longitudinal force
    with its fades made the OCP's second derivatives twice as slow to evaluate) on
    top of the static loads and downforce, none of which the prediction model has.
    """
    vx, t_r = x[3], x[7]
    static_front, static_rear = axle_loads(car, vx)
    drive = smooth_pos(t_r)  # as the model blends drive and brake (a sharper kink slows the SQP)
    drive_force = drive_limit(car, vx) * drive
    brake_force = car.brake_force * (t_r - drive)
    transfer = (drive_force + brake_force - car.drag * vx * vx) * car.cg_height / car.wheelbase
    fx_f = car.brake_front * brake_force
    fx_r = drive_force + (1.0 - car.brake_front) * brake_force
    return fx_f, fx_r, static_front - transfer, static_rear + transfer


def tire_usage(car: VehicleParams, x):
    """Friction usage of the front and rear axle (-) and their slip angles (rad).

    Usage is (Fx^2 + Fy^2) / (mu Fz)^2 per axle, with the longitudinal load
    transfer the prediction model leaves out, the plant's brake split and
    rear-wheel drive: under braking into a corner the rear axle saturates first,
    which the model's lateral-only tires would not see.
    """
    static_front, static_rear = axle_loads(car, x[3])
    fx_f, fx_r, front, rear = axle_forces(car, x)
    alpha_f, alpha_r = slip_angles(car, x)
    fy_f = pacejka(car.pacejka_b, car.pacejka_c, car.mu * static_front, alpha_f)
    fy_r = pacejka(car.pacejka_b, car.pacejka_c, car.mu * static_rear, alpha_r)
    usage_f = (fx_f**2 + fy_f**2) / (car.mu * front) ** 2
    usage_r = (fx_r**2 + fy_r**2) / (car.mu * rear) ** 2
    return usage_f, usage_r, alpha_f, alpha_r


def combined_slip_dynamics(car: VehicleParams, x, u, kappa):
    """The path dynamics with the plant's tire balance: lateral peak forces from the
    friction ellipse over loads with longitudinal transfer (`axle_forces`).

    Under braking the front gains load and the rear loses it and spends grip on
    its brake share: the car the model would see as understeering at 300 km/h
    oversteers, and a plan that turns in braking hard spins the plant.
    """
    fx_f, fx_r, front, rear = axle_forces(car, x)
    floor = (0.05 * car.mu * axle_loads(car, x[3])[0]) ** 2  # the ellipse never takes it all
    peak_f = ca.sqrt(ca.fmax((car.mu * front) ** 2 - fx_f**2, floor))
    peak_r = ca.sqrt(ca.fmax((car.mu * rear) ** 2 - fx_r**2, floor))
    return path_dynamics(car, x, u, kappa, peaks=(peak_f, peak_r))


def grip_constraints(car: VehicleParams, tuning: RacingTuning, x):
    """The racing path constraints g(x) >= 0 (N_PATH of them, CasADi), each of order 1.

    Per-axle friction usage within grip^2; lateral acceleration vx r within grip
    times the model's limit; front and rear slip angles within max_slip. The
    acceleration and slip rows are relative to their limits, so that one
    penalty weight (`RacingTuning.path_penalty`) fits them all.
    """
    usage_f, usage_r, alpha_f, alpha_r = tire_usage(car, x)
    slip = tuning.max_slip
    lateral = x[3] * x[5] / (tuning.grip * lateral_limit(car, x[3]))
    return ca.vertcat(
        tuning.grip**2 - usage_f,
        tuning.grip**2 - usage_r,
        1.0 - lateral,
        1.0 + lateral,
        1.0 - alpha_f / slip,
        1.0 + alpha_f / slip,
        1.0 - alpha_r / slip,
        1.0 + alpha_r / slip,
    )


def relaxation(car: VehicleParams, tuning: RacingTuning) -> ca.Function:
    """x0 -> how far the estimate breaks each path constraint (>= 0, plus a small margin)."""
    x = ca.SX.sym("x", len(STATES))
    return ca.Function("relax", [x], [ca.fmax(0.0, -grip_constraints(car, tuning, x)) * 1.2])


def racing_ocp(
    car: VehicleParams = RACE_CAR,
    tuning: RacingTuning = RacingTuning(),
    width: tuple[float, float] = (6.0, 6.0),
) -> OcpDefinition:
    """The lap-time OCP for `car`.

    width: (right, left) distance from the centerline to the edges (m), giving
    the default w bounds; a closed loop tightens them region by region (see
    `width_bounds`). Parameters: see `curvature_parameters`, `relaxation` and `speed_caps`.
    """
    horizon = LAYOUT.horizon
    n = len(COLLOCATION_TIMES)

    def dynamics(x, u, p, t):
        # Curvature linearized in s about the guessed progress at this collocation point.
        k = collocation_index(float(t))
        kappa = p[n + k] + p[2 * n + k] * (x[0] - p[k])
        return combined_slip_dynamics(car, x, u, kappa)

    def stage_cost(x, u, p, t):
        steer = u[0] / car.max_steer_rate
        throttle = u[1] / car.max_throttle_rate
        return (tuning.steer_rate * steer**2 + tuning.throttle_rate * throttle**2) / horizon

    def terminal_cost(x, p):
        return -tuning.progress * x[0] / (horizon * car.max_speed)

    def path_constraints(x, u, p, t):
        # What the estimate already breaks is relaxed, the relaxation fading over RELAX_TIME.
        fade = max(0.0, 1.0 - float(t) / RELAX_TIME)
        # The cap of the collocation point nearest (path constraints have points of their
        # own), linearized in s about the guessed progress there at the collocation points.
        k = int(np.argmin(np.abs(COLLOCATION_TIMES - float(t))))
        at_guess = cap = p[3 * n + N_PATH + k]
        if abs(COLLOCATION_TIMES[k] - float(t)) < 1e-9:
            cap = at_guess + p[4 * n + N_PATH + k] * (x[0] - p[k])
        grip = grip_constraints(car, tuning, x) + fade * p[3 * n : 3 * n + N_PATH]
        return ca.vertcat(grip, (cap - x[3]) / at_guess)

    keep = 0.5 * car.width + tuning.margin
    return OcpDefinition(
        states=STATES,
        controls=CONTROLS,
        parameters=(
            *(f"{name}_{k}" for name in ("s_guess", "kappa", "dkappa") for k in range(n)),
            *(f"relax_{k}" for k in range(N_PATH)),
            *(f"vcap_{k}" for k in range(n)),
            *(f"dvcap_{k}" for k in range(n)),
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
            **car.actuator_bounds(),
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
        soft_bounds={"w": tuning.width_penalty, "r": tuning.yaw_rate_penalty},
        path_penalty=tuning.path_penalty,
    )  # the rates keep the layout's order: README "Racing" has what one order lower did


def curvature_parameters(track: Track, s: float, s_plan: np.ndarray) -> np.ndarray:
    """The curvature parameters of the OCP for the car at arc length s (m) and a guessed plan.

    s_plan: (sections, order + 1) coefficients of the relative progress (m), the
    warm start. Returns the guessed progress at the collocation times (m), and
    the curvature (1/m) averaged over the stretch of track each collocation
    point stands for, with the slope of that average as the stretch moves
    (1/m^2). Averaging is what lets a few collocation points per section see
    corners shorter than their spacing (50 m and more at speed).
    """
    s_mid, lo, hi = _stretches(s_plan)
    kappa = track.curvature(s + lo[:, None] + (hi - lo)[:, None] * _FRAC)
    mean = np.trapezoid(kappa, _FRAC, axis=1)
    slope = (kappa[:, -1] - kappa[:, 0]) / (hi - lo)
    return np.concatenate([s_mid, mean, slope])


_FRAC = np.linspace(0.0, 1.0, 17)  # samples across a collocation point's stretch of track
_LAST_SECTION = COLLOCATION_TIMES >= LAYOUT.section_times[-2]


def _stretches(s_plan: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Guessed progress (m) at the collocation points and the stretch [lo, hi] (m) of
    track each stands for, at least a metre."""
    s_mid = decode(LAYOUT, s_plan, COLLOCATION_TIMES)
    edges = decode(LAYOUT, s_plan, CELL_TIMES)
    return s_mid, np.minimum(edges[:-1], s_mid - 0.5), np.maximum(edges[1:], s_mid + 0.5)


def speed_caps(
    envelope: tuple[np.ndarray, np.ndarray], car: VehicleParams, s: float, s_plan: np.ndarray
) -> np.ndarray:
    """Highest speed (m/s) at each collocation point for the car at arc length s (m), and
    its slope in the point's progress (1/s): the OCP's cap, linearized in s about the
    guessed plan s_plan (relative progress coefficients, m).

    envelope: (arc lengths, speeds) round the lap, the car's QSS lap on the
    centerline's radius widened by the room beside the car (`qss_lap` with keep,
    `RacingTask.envelope`). In the horizon's last section a collocation point stands
    for a second or more of driving, 30 to 90 m of track, and the curvature averaged
    over it all but hides a chicane (left and right within 100 m) or a hairpin's apex:
    the plans saw them only once they were a few seconds ahead and braked too late
    into them. There the cap is the lowest of the envelope over the stretch; elsewhere
    the top speed (no cap). The envelope changes along the track no faster than the car
    brakes and accelerates, so the cap moves continuously with the plan, and with its
    slope the OCP sees that going further means braking sooner. The cap was the
    cornering speed of the tightest curvature over the stretch, which jumps from the
    top speed to a corner's as the stretch reaches the corner, held fixed at the
    guess: the plans flipped between two solutions every step (capped, the plan fell
    short of the corner, and the next step's stretch no longer reached it; 150 m of
    progress apart on circuit 0). Continuous but fixed at the guess, the caps still
    flipped, by 10-30 m/s, the flips growing.
    """
    _, lo, hi = _stretches(s_plan)
    grid, speed = envelope
    where = s + lo[:, None] + (hi - lo)[:, None] * _FRAC
    caps = [np.interp(where + d, grid, speed, period=grid[-1]).min(axis=1) for d in _NUDGE]
    slope = (caps[2] - caps[0]) / (_NUDGE[2] - _NUDGE[0])
    return np.concatenate([np.where(_LAST_SECTION, caps[1], car.max_speed),
                           np.where(_LAST_SECTION, slope, 0.0)])  # fmt: skip


_NUDGE = (-2.0, 0.0, 2.0)  # m: the stretches moved by, for the caps' slope


def width_bounds(
    track: Track, s: float, s_plan: np.ndarray, keep: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (m) on w for every section and hull region, shape (sections, regions).

    Each region gets the narrowest track (minus `keep`, m) over the stretch the
    guessed plan s_plan (relative progress coefficients, m) covers in it and in
    the region before (their shared hull point), padded by PAD_S m each way.
    """
    lo, hi = (a.ravel() for a in _region_extremes(s_plan))
    lo = np.minimum(lo, np.concatenate([[lo[0]], lo[:-1]])) - PAD_S
    left, right = track.min_widths(s + lo, s + hi + PAD_S)
    shape = (LAYOUT.n_sections, LAYOUT.n_regions)
    upper = np.maximum(left - keep, 0.0).reshape(shape)
    return np.minimum(keep - right, 0.0).reshape(shape), upper


def speed_reference(car: VehicleParams, kappa) -> np.ndarray:
    """Steady cornering speed limit (m/s) of the model at curvature kappa (1/m), as the
    QSS lap has it (`exampc.tracks.cornering_speed`): what input_refv_error compares
    the speed with."""
    return cornering_speed(car, kappa)


# The features the paper names; a racing task logs them, then all else the NMPC sees.
PAPER_FEATURES = (
    "input_vx",
    "input_yawrate",
    "input_w",
    "input_theta",
    "input_steer",
    "input_throttle",
    "input_refv_error",
)
REGION_BOUNDED = ("w", "r", "t_r")  # variables bounded region by region at every solve


def seen_feature_names(parameters: tuple[str, ...]) -> tuple[str, ...]:
    """Feature names of what a racing NMPC with these parameters sees (`seen_features`)."""
    regions = [(i, k) for i in range(LAYOUT.n_sections) for k in range(LAYOUT.n_regions)]
    return (
        *PAPER_FEATURES,
        *(f"input_{p}" for p in parameters),
        *(f"input_{v}_{side}_{i}_{k}" for v in REGION_BOUNDED for side in ("lower", "upper")
          for i, k in regions),
    )  # fmt: skip


def seen_features(named: np.ndarray, params: np.ndarray, bounds) -> np.ndarray:
    """The paper's named features, then the NMPC's parameter vector (progress relative to
    the car) and its region bounds (lower, upper per variable of REGION_BOUNDED, in the
    layout's section and region order): all that the plan depends on."""
    limits = [np.concatenate([bounds[v][0].ravel(), bounds[v][1].ravel()]) for v in REGION_BOUNDED]
    return np.concatenate([named, params, *limits])


@dataclass
class RacingTask:
    """The track side of a racing closed loop (an `exampc.closedloop.Task`).

    Keeps the car's unwrapped progress (m) along the centerline, hands the NMPC
    the path-frame state, the curvature parameters and the width bounds from
    the shifted previous plan, and ends the run after `laps` laps.
    progress(fraction): called every step with the share of the laps done.
    """

    track: Track
    nmpc: Nmpc
    car: VehicleParams
    tuning: RacingTuning
    laps: float
    progress: Callable[[float], None] | None = None

    def __post_init__(self) -> None:
        self.s = 0.0
        self.feature_names = seen_feature_names(self.nmpc.ocp.parameters)
        self._relax = relaxation(self.car, self.tuning)
        self._keep = 0.5 * self.car.width + self.tuning.margin  # from each edge (m)
        lap = qss_lap(self.track, self.car, keep=self._keep)  # what a car using the width drives
        self.envelope = (lap.s, lap.speed)

    def observe(self, t: float, measured: PlantState, command: np.ndarray) -> Observation:
        centerline, length = self.track.centerline, self.track.length
        s_wrapped, w, theta = centerline.to_frenet(
            measured.x, measured.y, measured.psi, s_guess=self.s % length
        )
        self.s += (float(s_wrapped) - self.s % length + 0.5 * length) % length - 0.5 * length
        w, theta = float(w), float(theta)
        x0 = np.array([0.0, w, theta, measured.vx, measured.vy, measured.r, *command])
        previous = self.nmpc.previous
        if previous is None:  # cold start: the car keeps its speed
            s_plan = fit(LAYOUT, FIT_TIMES, max(measured.vx, 1.0) * FIT_TIMES).coefs
            vx_plan = fit(LAYOUT, FIT_TIMES, np.full_like(FIT_TIMES, measured.vx)).coefs
        else:
            guess = self.nmpc.shifted(previous)
            s_plan, vx_plan = guess[0], guess[3]
        relax = np.asarray(self._relax(x0)).ravel()
        caps = speed_caps(self.envelope, self.car, self.s, s_plan)
        params = np.concatenate([curvature_parameters(self.track, self.s, s_plan), relax, caps])
        lower, upper = width_bounds(self.track, self.s, s_plan, self._keep)
        v_ref = float(speed_reference(self.car, self.track.curvature(self.s)))
        named = np.array([measured.vx, measured.r, w, theta, *command, measured.vx - v_ref])
        bounds = {
            "w": (lower, upper),
            "r": yaw_rate_bounds(self.car, self.tuning, vx_plan),
            "t_r": throttle_bounds(self.car, self.tuning, vx_plan),
        }
        if self.progress is not None:
            self.progress(min(self.s / (self.laps * length), 1.0))
        return Observation(
            x0=x0,
            params=params,
            features=seen_features(named, params, bounds),
            extra={"progress": self.s},
            bounds=bounds,
        )

    def finished(self, t: float, obs: Observation) -> str | None:
        return "laps completed" if self.s >= self.laps * self.track.length else None


def lap_times(log: ClosedLoopLog, length: float) -> np.ndarray:
    """Times (s) of the completed laps of a racing log, from its progress column."""
    s, t = log.extra["progress"], log.t
    done = int(s[-1] // length) if len(s) else 0
    crossings = np.interp(np.arange(1, done + 1) * length, s, t)
    return np.diff(np.concatenate([[0.0], crossings]))


def lift_throttle(
    coefs: np.ndarray, car: VehicleParams = RACE_CAR, tuning: RacingTuning = RacingTuning()
) -> np.ndarray:
    """The racing fallback after a failed solve: the shifted plan, its throttle cut when
    the car slides.

    When the plan starts with the rear slip angle beyond tuning.max_slip, t_r(t)
    becomes min(t_r(t), 0): planned braking stays, drive goes (drive at a sliding
    rear makes it worse). A gripping car keeps the plan's drive: cut on every
    fallback, on a straight where budgeted solves fell back step after step the
    car never got past 40 m/s, and after a hairpin it crawled.
    """
    start = [float(decode(LAYOUT, coefs[k], np.zeros(1))[0]) for k in range(len(STATES))]
    _, alpha_r = slip_angles(car, start)
    if abs(float(alpha_r)) <= tuning.max_slip:
        return coefs
    k = STATES.index("t_r")
    out = coefs.copy()
    t_r = decode(LAYOUT, coefs[k], FIT_TIMES)
    out[k] = fit(LAYOUT, FIT_TIMES, np.minimum(t_r, 0.0)).coefs
    return out


def racing_nmpc(
    track: Track,
    car: VehicleParams = RACE_CAR,
    tuning: RacingTuning = RacingTuning(),
    solver: str = DEFAULT_SOLVER,
    warm_start: str = DEFAULT_WARM_START,
    real_time: int = 0,
    budget: float | None = None,
) -> Nmpc:
    """The racing NMPC for `track`: constant w bounds from its narrowest point.

    real_time: SQP iterations per warm-started step, 0 to converge; budget: time (s)
    a warm-started solve may take (see `Nmpc`).
    """
    width = (float(track.width_right.min()), float(track.width_left.min()))
    ocp = racing_ocp(car, tuning, width=width)
    # IPOPT starts a run (cold) and rescues a failed SQP solve before the plan falls back.
    # The SQP stops where its step would gain under 1e-4 of the cost (6 cm of progress):
    # the lap-time cost is flat in many directions, where steps crawl or zig-zag. Given 30
    # iterations (it converges slowly far from a solution), IPOPT rescues less: on 600
    # recorded steps of circuit 0 (`bench/bench_racing_solver.py`) the SQP accepts 93.7 %,
    # where with 15 iterations and neither the cost test nor the multiplier reset 74.7 %.
    # The reduced Hessian's negative curvature is only mirrored (`Sqp.convexify` off; not
    # within a budget): it is not along racing's active rows, so convexifying along them
    # seldom made the Hessian positive, and the rho A'A it left held back the steps that
    # free an active row. On recorded converged steps of circuits 0, 3, 5, 8 and 17,
    # solves of >= 15 iterations 27 / 31 / 31 / 7 / 23 -> 13 / 14 / 7 / 2 / 9; converged
    # laps of the ten generated circuits stop at the limit 0-2 times instead of 1-7.
    # A solve stationary in its cost but a little off its constraints settles onto them
    # and stops (`Sqp.settle`, on by default with tol_cost): 12-16 % fewer iterations.
    # The Hessian's damping after a cut step halves after each full step instead of
    # dropping to zero (`Sqp.damping_decay`): converged laps of circuits 0, 3, 5 and 11
    # side by side stop at the iteration limit 30-40 % less often (e.g. 243 -> 182).
    # The start is moved onto the linearized equalities first (`Sqp.project_start`, past
    # RTI_TOL_FEAS): converged laps of the ten generated circuits stop at the limit 5-12
    # times instead of 14-48, IPOPT rescues 0-6 instead of 15-59; budgeted laps of
    # circuits 0, 1 and 6, alone, fell back 61 / 191 / 113 times against 476 / 785 / 490.
    # The merit's penalty is by constraint row (`Sqp.row_penalties`; not within a budget):
    # converged laps of the ten generated circuits stop at the limit 1-7 times instead of
    # 6-16, and 1.2-2.8 % of their solves take over 20 ms instead of 1.5-5.4 %.
    # No frozen iterations (`Sqp.frozen`, AVP's default): racing's multipliers move by
    # over 1 % on a fifth of its trusted steps, and most of its solves end on the cost
    # test, which a frozen iteration's model misjudges where a long walk along the flat
    # directions ends lower; on 1500 recorded steps of circuit 8 the median was 4.2
    # against 4.5 ms with them, p99 18.2 against 15.7 ms.
    return Nmpc(
        ocp, solver, CONTROL_PERIOD, warm_start, bootstrap=True, rescue=True,
        real_time=real_time, budget=budget,
        fallback=functools.partial(lift_throttle, car=car, tuning=tuning),
        solver_options=SQP_OPTIONS if solver.startswith("sqp") else None,
    )  # fmt: skip


def race(
    track: Track,
    laps: float = 1.0,
    seed: int = 0,
    car: VehicleParams = RACE_CAR,
    tuning: RacingTuning = RacingTuning(),
    solver: str = DEFAULT_SOLVER,
    warm_start: str = DEFAULT_WARM_START,
    real_time: int = 0,
    budget: float | None = None,
    start_speed: float = 40.0,
    noise: Noise | None = None,
    progress: Callable[[float], None] | None = None,
    duration: float | None = None,
    run_id: int | None = None,
) -> ClosedLoopLog:
    """Race `laps` laps of `track` from a rolling start near s = 0 (for at most duration s).

    run_id: of the log's rows (default: the seed). real_time, budget: see `racing_nmpc`.

    seed: draws the start (lateral offset within +-1 m, speed start_speed +-5
    m/s) and the plant's measurement noise, if any (`noise`; without a state
    estimator, noisy vy and r make the SQP take several times more iterations).
    The log has the racing features,
    plant_* pose columns, progress (m), and in its metadata kind "racing", the
    track drawing, the lap times (s), the QSS centerline lap time of the car
    (qss_lap_time, s: `exampc.tracks.qss_lap`, flying; qss_start_lap_time from the run's
    rolling start, what its first lap compares with) and the end reason.
    """
    nmpc = racing_nmpc(track, car, tuning, solver, warm_start, real_time, budget)
    task = RacingTask(track, nmpc, car, tuning, laps, progress)
    plant = Plant(car, mismatch=RACE_MISMATCH, noise=noise, seed=seed)
    rng = np.random.default_rng(seed)
    x, y = track.centerline.from_frenet(0.0, rng.uniform(-1.0, 1.0))
    speed = start_speed + rng.uniform(-5.0, 5.0)
    start = PlantState(float(x), float(y), float(track.centerline.heading(0.0)), speed)
    # Generous: half the speed of the slowest corner all the way round.
    duration = min(laps * track.length / 10.0, duration or np.inf)
    log = ClosedLoop(plant, nmpc).run(
        task, start, duration, run_id=seed if run_id is None else run_id
    )
    log.meta.update(
        kind="racing",
        track=track.to_meta(),
        laps=laps,
        lap_times=lap_times(log, track.length).tolist(),
        qss_lap_time=round(qss_lap(track, car).time, 3),
        qss_start_lap_time=round(qss_lap(track, car, start_speed=speed).time, 3),
        seed=seed,
        tuning=asdict(tuning),
    )
    return log


@dataclass(frozen=True)
class RacingScenario:
    """A racing run of a campaign, its start drawn from `seed`: on the generated track of
    `track_seed` (`track_kind` "builtin": `builtin_track`, or "circuit": `circuit_track`,
    a circuit with a real one's features), or on the track file whose text is `track_csv`
    (public layout, named `track_name`)."""

    id: int
    seed: int
    track_seed: int = 0
    laps: float = 1.0
    track_csv: str | None = None
    track_name: str = "track.csv"
    track_kind: str = "builtin"

    def track(self) -> Track:
        if self.track_csv is not None:
            return parse_track(self.track_name, self.track_csv)
        return GENERATED[self.track_kind](self.track_seed)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RacingScenario:
        return cls(**data)


def track_options(track: str | None, track_csv: str | None, seed: int) -> dict:
    """A campaign's track request as RacingScenario fields: `track` is "builtin" (the
    campaign seed's built-in track), "builtin:<seed>", "circuit" or "circuit:<seed>" (the
    generated circuit of that seed); `track_csv` a track file's text. TrackError names
    what is wrong (checked here, before any run starts)."""
    if track_csv is not None:
        if track not in (None, "file"):
            raise TrackError(f"give a track file or a built-in track, not both ({track!r})")
        parse_track("the track file", track_csv)  # refuse a bad file now, with its row
        return {"track_csv": track_csv, "track_name": "uploaded track"}
    generated = generated_track(track or "builtin")
    if generated is None:
        raise TrackError(
            f"track {track!r}: use 'builtin', 'builtin:<seed>', 'circuit', 'circuit:<seed>' "
            "or send the file as track_csv"
        )
    kind, own = generated
    return {"track_seed": seed if own is None else own, "track_kind": kind}


def sample_scenarios(
    n: int, seed: int, track: str | None = None, track_csv: str | None = None
) -> list[RacingScenario]:
    """n rolling starts (the campaigns' scenario sampler) on the track asked for
    (`track_options`; default the built-in track of `seed`)."""
    where = track_options(track, track_csv, seed)
    return [RacingScenario(id=i, seed=seed + i, **where) for i in range(n)]


def simulate(
    scenario: RacingScenario, tuning: str | None = None, duration: float | None = None
) -> ClosedLoopLog:
    """A campaign's pure task: race the scenario (duration s at most; tuning: "default" only)."""
    if tuning not in (None, "default"):
        raise ValueError(f"racing has one tuning, 'default'; got {tuning!r}")
    return race(
        scenario.track(), scenario.laps, scenario.seed, duration=duration, run_id=scenario.id
    )
