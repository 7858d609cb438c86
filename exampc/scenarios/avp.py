"""Automated valet parking (AVP): randomized parking-lot scenarios and their NMPC.

A scenario is pure data (`AvpScenario`): a parking-lot path (straight aisles
joined by quarter turns, ending in the parking spot), a speed reference of at
most 20 km/h, static obstacles (badly parked cars poking into the aisle) and
pedestrians crossing at constant velocity. The car starts at rest near the
start of the path and must stop at the spot.

The NMPC (`avp_ocp`) tracks v_target(s) = v_ref * tanh(d / D_SLOW) / (1 +
(v_ref^2 kappa / A_LAT)^2)^(1/4), with d the distance to the spot (m): full
speed on straights, slower in turns, a smooth stop at the spot. It keeps |w| <=
LANE_HALF_WIDTH and avoids obstacles through control barrier functions on
ellipses around them in the path frame: with h = (ds/a)^2 + (dw/b)^2 - 1,
dh/dt + CBF_RATE h >= 0 (a, b: obstacle + car half size + CBF_MARGIN).

AVP design (documented choices): control period 50 ms, horizon 4 s (a stop
from 20 km/h takes about 3 s), 3 sections of order 4, 2 hull regions per
section; curvature seen as N_CURVATURE samples every CURVATURE_SPACING m.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import casadi as ca
import numpy as np

from exampc.closedloop import ClosedLoop, Observation
from exampc.logformat import ClosedLoopLog
from exampc.nmpc import DEFAULT_WARM_START, Nmpc, OcpDefinition
from exampc.path import Path, wrap_angle
from exampc.scenarios import DEFAULT_SOLVER
from exampc.spline import SplineLayout
from exampc.vehicle import AVP_PROTOTYPE, CONTROLS, STATES, Plant, PlantState, VehicleParams
from exampc.vehicle.model import curvature_at, path_dynamics
from exampc.vehicle.plant import Noise

CONTROL_PERIOD = 0.05  # s
LAYOUT = SplineLayout(horizon=4.0, sections=3, order=4, regions=2)
N_CURVATURE, CURVATURE_SPACING = 12, 2.5  # samples, m: a 27.5 m window
N_OBSTACLES = 3  # CBF slots: up to two static obstacles and one pedestrian
LANE_HALF_WIDTH = 1.5  # m, bound on w
D_SLOW = 5.0  # m, length scale of the stop at the spot
A_LAT = 2.0  # m/s^2, comfortable lateral acceleration in turns
CBF_RATE = 1.0  # 1/s, gamma of the barrier condition
CBF_MARGIN = 0.3  # m, clearance added to the obstacle and car half sizes
PEDESTRIAN_RADIUS = 0.4  # m
PEDESTRIAN_CLEARANCE = 15.0  # m, least distance along the path from a static obstacle
WINDOW = (-15.0, 40.0)  # m, obstacles this far behind / ahead are handed to the NMPC
PARKED_SPEED, PARKED_DISTANCE, PARKED_TIME = 0.05, 0.5, 1.0  # m/s, m, s
# Exact L1 penalties of the soft constraints (per m of w and hull region, per m/s of vx
# and hull region, per unit of barrier and section): about 10x the largest multiplier
# of the hard constraints over 1597 feasible IPOPT solves of 4 seeded runs (2.8, 55, 11),
# so where the hard OCP is feasible the soft one has its solution.
PENALTY_W, PENALTY_VX, PENALTY_CBF = 30.0, 500.0, 100.0
# s, what a warm-started solve may take: four fifths of the control period, so that a hard
# step falls back in time (20 runs of 20 s, seed 0: FAILED 0.71 % of steps and the longest
# warm step 40.4 ms CPU; at 25 ms, 1.15 % and 115 ms, when 12 fallbacks in a row ran the
# whole chain). Counted in the solving thread's CPU time: a simulated campaign then does
# not depend on what else loads the machine (at load 12 on 2 cores, a 25 ms wall-time
# budget failed 15 % of the steps, whose CPU median was 3.6 ms).
BUDGET, BUDGET_CLOCK = 0.04, "cpu"


@dataclass(frozen=True)
class Tuning:
    """Weights of the AVP stage cost (per unit of the squared quantity, per s)."""

    name: str
    speed: float = 3.1  # (vx - v_target)^2, (m/s)^-2
    lateral: float = 1.0  # w^2, m^-2
    heading: float = 2.0  # theta^2, rad^-2
    steer_rate: float = 2.0  # (rad/s)^-2
    throttle_rate: float = 3.0  # (1/s)^-2
    throttle: float = 1.0  # t_r^2, energy

    def weights(self) -> np.ndarray:
        return np.array([self.speed, self.lateral, self.heading, self.steer_rate,
                         self.throttle_rate, self.throttle])  # fmt: skip


TUNINGS = {
    "baseline": Tuning("baseline"),
    "speed": Tuning("speed", speed=20.0),
    "lateral": Tuning("lateral", lateral=12.0, heading=12.0),
}
WEIGHT_NAMES = ("speed", "lateral", "heading", "steer_rate", "throttle_rate", "throttle")


@dataclass(frozen=True)
class Obstacle:
    """An obstacle in the path frame at time 0: s (m), w (m), velocities vs, vw (m/s),
    half_length and half_width (m); kind "static" or "pedestrian"."""

    kind: str
    s: float
    w: float
    half_length: float
    half_width: float
    vs: float = 0.0
    vw: float = 0.0

    def at(self, t: float) -> tuple[float, float]:
        """Position (s, w) in m at time t (s)."""
        return self.s + self.vs * t, self.w + self.vw * t

    def axes(self, car: VehicleParams) -> tuple[float, float]:
        """Semi-axes (m) of the barrier ellipse: obstacle + car half size + margin."""
        return (self.half_length + 0.5 * car.length + CBF_MARGIN,
                self.half_width + 0.5 * car.width + CBF_MARGIN)  # fmt: skip


@dataclass(frozen=True)
class AvpScenario:
    """One valet-parking run: pure data. waypoints: path points (x, y) in m;
    spot: arc length of the parking spot (m); speed_ref (m/s); start offsets
    w0 (m), theta0 (rad); obstacles."""

    id: int
    seed: int
    waypoints: tuple[tuple[float, float], ...]
    spot: float
    speed_ref: float
    w0: float = 0.0
    theta0: float = 0.0
    obstacles: tuple[Obstacle, ...] = ()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["waypoints"] = [list(p) for p in self.waypoints]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> AvpScenario:
        return cls(
            id=int(d["id"]),
            seed=int(d["seed"]),
            waypoints=tuple((float(x), float(y)) for x, y in d["waypoints"]),
            spot=float(d["spot"]),
            speed_ref=float(d["speed_ref"]),
            w0=float(d.get("w0", 0.0)),
            theta0=float(d.get("theta0", 0.0)),
            obstacles=tuple(Obstacle(**o) for o in d.get("obstacles", ())),
        )

    @functools.cached_property
    def path(self) -> Path:
        x, y = np.array(self.waypoints).T
        return Path.from_points(x, y, spacing=1.0)


# -- scenario generation -------------------------------------------------------------
def _parking_lot_points(rng: np.random.Generator, short: bool) -> np.ndarray:
    """Aisles joined by quarter turns, the last turn into the spot; points every 0.5 m.

    short: one aisle and one turn less, and shorter aisles (about 45 m instead of 100 m).
    """
    pts, heading, pos = [np.zeros(2)], 0.0, np.zeros(2)

    def straight(length):
        nonlocal pos
        for _ in range(max(int(length / 0.5), 1)):
            pos = pos + 0.5 * np.array([math.cos(heading), math.sin(heading)])
            pts.append(pos)

    def turn(radius, side):
        nonlocal pos, heading
        n = max(int(0.5 * math.pi * radius / 0.5), 4)
        for _ in range(n):
            heading += side * 0.5 * math.pi / n
            step = 0.5 * math.pi * radius / n
            pos = pos + step * np.array([math.cos(heading), math.sin(heading)])
            pts.append(pos)

    straight(rng.uniform(12.0, 16.0) if short else rng.uniform(12.0, 30.0))
    for _ in range(1 if short else rng.integers(1, 3)):
        turn(rng.uniform(6.0, 9.0), rng.choice([-1.0, 1.0]))
        straight(rng.uniform(4.0, 8.0) if short else rng.uniform(10.0, 25.0))
    turn(rng.uniform(5.0, 7.0), rng.choice([-1.0, 1.0]))  # into the parking row
    straight(8.0)
    return np.array(pts)


def make_scenario(scenario_id: int, seed: int, short: bool = False) -> AvpScenario:
    """The scenario drawn from one seed: path, spot, speed, start offsets, obstacles."""
    rng = np.random.default_rng(seed)
    pts = _parking_lot_points(rng, short)
    length = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    spot = length - 3.0
    speed = rng.uniform(10.0, 20.0) / 3.6
    obstacles = []
    lo, hi = 10.0, spot - 12.0  # obstacles neither at the start nor at the spot
    for _ in range(rng.integers(0, 3)):
        side = rng.choice([-1.0, 1.0])
        obstacles.append(Obstacle("static", float(rng.uniform(lo, hi)),
                                  float(side * rng.uniform(2.4, 3.0)), 2.2, 0.9))  # fmt: skip
    if rng.random() < 0.6:
        # Not beside a static obstacle: two barriers active at once leave the OCP degenerate.
        s_p = float(rng.uniform(lo, hi))
        for _ in range(100):
            if all(abs(s_p - o.s) >= PEDESTRIAN_CLEARANCE for o in obstacles):
                break
            s_p = float(rng.uniform(lo, hi))
        else:
            s_p = None
        if s_p is not None:
            side, v = rng.choice([-1.0, 1.0]), rng.uniform(1.0, 1.5)
            t_cross = 2.0 + s_p / speed * rng.uniform(0.7, 1.3)  # when it is on the path
            w_start = float(-side * v * t_cross)
            size = (PEDESTRIAN_RADIUS, PEDESTRIAN_RADIUS)
            obstacles.append(Obstacle("pedestrian", s_p, w_start, *size, vw=float(side * v)))
    return AvpScenario(
        id=scenario_id,
        seed=seed,
        waypoints=tuple((float(x), float(y)) for x, y in pts[::2]),
        spot=spot,
        speed_ref=float(speed),
        w0=float(rng.uniform(-0.3, 0.3)),
        theta0=float(rng.uniform(-0.05, 0.05)),
        obstacles=tuple(obstacles),
    )


def sample_scenarios(n: int, seed: int, short: bool = False) -> list[AvpScenario]:
    """n scenarios, ids 0..n-1, each from its own child seed of `seed` (short paths: see
    `make_scenario`)."""
    children = np.random.SeedSequence(seed).generate_state(n)
    return [make_scenario(i, int(s), short) for i, s in enumerate(children)]


# -- the OCP ---------------------------------------------------------------------------
PARAMETERS = (
    *(f"kappa_{i}" for i in range(N_CURVATURE)),
    "v_ref",
    "d_spot",
    *(f"obs{k}_{q}" for k in range(N_OBSTACLES) for q in ("ds", "dw", "vs", "vw", "a", "b", "on")),
    *(f"weight_{w}" for w in WEIGHT_NAMES),
)
_OBS0 = N_CURVATURE + 2
_W0 = _OBS0 + 7 * N_OBSTACLES


def target_speed(p, s, v_ref, d_spot):
    """v_target (m/s) at relative progress s (m); CasADi or numpy via ca functions."""
    kappa = curvature_at(s, p[:N_CURVATURE], CURVATURE_SPACING)
    return v_ref * ca.tanh((d_spot - s) / D_SLOW) / (1.0 + (v_ref**2 * kappa / A_LAT) ** 2) ** 0.25


def avp_ocp(car: VehicleParams = AVP_PROTOTYPE, soft: bool = True) -> OcpDefinition:
    """The valet-parking OCP on LAYOUT; parameters named by PARAMETERS.

    soft: the lane (w), speed (vx) bounds and the barriers are soft (exact L1
    penalties on slacks, PENALTY_*), so a plan exists even from a measured state that
    already breaks one; False keeps them hard (the OCP that the soft one must match).
    """

    def dynamics(x, u, p, t):
        return path_dynamics(car, x, u, curvature_at(x[0], p[:N_CURVATURE], CURVATURE_SPACING))

    def stage_cost(x, u, p, t):
        w = p[_W0:]
        v_err = x[3] - target_speed(p, x[0], p[N_CURVATURE], p[N_CURVATURE + 1])
        return (w[0] * v_err**2 + w[1] * x[1] ** 2 + w[2] * x[2] ** 2 + w[3] * u[0] ** 2
                + w[4] * u[1] ** 2 + w[5] * x[7] ** 2)  # fmt: skip

    def barriers(x, u, p, t):
        xdot = dynamics(x, u, p, t)
        out = []
        for k in range(N_OBSTACLES):
            ds, dw, vs, vw, a, b, on = (p[_OBS0 + 7 * k + q] for q in range(7))
            es, ew = x[0] - ds - vs * t, x[1] - dw - vw * t
            h = (es / a) ** 2 + (ew / b) ** 2 - 1.0
            h_dot = 2.0 * es / a**2 * (xdot[0] - vs) + 2.0 * ew / b**2 * (xdot[1] - vw)
            out.append(on * (h_dot + CBF_RATE * h))
        return ca.vertcat(*out)

    return OcpDefinition(
        states=STATES,
        controls=CONTROLS,
        parameters=PARAMETERS,
        dynamics=dynamics,
        stage_cost=stage_cost,
        layout=LAYOUT,
        bounds={
            "w": (-LANE_HALF_WIDTH, LANE_HALF_WIDTH),
            "vx": (0.0, car.max_speed),
            **car.actuator_bounds(),
        },
        scale={
            "s": 10.0,
            "w": 1.0,
            "theta": 0.3,
            "vx": 5.0,
            "vy": 0.3,
            "r": 0.5,
            "delta": 0.3,
            "t_r": 1.0,
            "steer_rate": 0.5,
            "throttle_rate": 1.0,
        },
        path_constraints=barriers,
        relative=("s",),
        soft_bounds={"w": PENALTY_W, "vx": PENALTY_VX} if soft else {},
        path_penalty=PENALTY_CBF if soft else 0.0,
    )


# -- the task ----------------------------------------------------------------------------
STATE_NAMES = (
    "input_vx", "input_vy", "input_yawrate", "input_w", "input_theta", "input_steer",
    "input_throttle", "input_refv_error", "input_refv",
)  # fmt: skip


def parameter_feature(name: str) -> str:
    """The feature name of an OCP parameter: input_<name>, obstacles as the paper's
    input_paramCBF_<name>."""
    return f"input_paramCBF_{name}" if name.startswith("obs") else f"input_{name}"


# What the NMPC sees: its initial state in the paper's names, then its whole parameter vector.
FEATURES = (*STATE_NAMES, *map(parameter_feature, PARAMETERS))
# The features the paper names (state, speed error, obstacles): the ablation's smaller set.
PAPER_FEATURES = (
    "input_vx", "input_yawrate", "input_w", "input_theta", "input_steer", "input_throttle",
    "input_refv_error", *(f for f in FEATURES if f.startswith("input_paramCBF_")),
)  # fmt: skip
_D_SPOT = PARAMETERS.index("d_spot")


@dataclass
class AvpTask:
    """Observes the plant for the AVP NMPC: Frenet state, curvature window, obstacles.

    Its features are the state it hands the NMPC and the parameter vector itself
    (`FEATURES`), so that a learner sees all that the plan depends on.
    """

    scenario: AvpScenario
    tuning: Tuning
    car: VehicleParams = AVP_PROTOTYPE
    feature_names: tuple[str, ...] = FEATURES
    _s: float = field(default=0.0, init=False)
    _parked_since: float | None = field(default=None, init=False)

    def observe(self, t: float, measured: PlantState, command: np.ndarray) -> Observation:
        sc, path = self.scenario, self.scenario.path
        s, w, theta = path.to_frenet(measured.x, measured.y, measured.psi, s_guess=self._s)
        s, w, theta = float(s), float(w), float(theta)
        self._s = s
        kappa = path.curvature(s + CURVATURE_SPACING * np.arange(N_CURVATURE))
        x0 = np.array([0.0, w, theta, measured.vx, measured.vy, measured.r, *command])
        obs = np.tile([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0], (N_OBSTACLES, 1))  # empty slots: off
        for k, o in enumerate(sc.obstacles[:N_OBSTACLES]):
            os_, ow = o.at(t)
            if WINDOW[0] <= os_ - s <= WINDOW[1]:
                obs[k] = [os_ - s, ow, o.vs, o.vw, *o.axes(self.car), 1.0]
        d_spot = sc.spot - s
        params = np.concatenate([kappa, [sc.speed_ref, d_spot], obs.ravel(), self.tuning.weights()])
        v_target = float(target_speed(params, 0.0, sc.speed_ref, d_spot))
        state = [measured.vx, measured.vy, measured.r, w, theta, command[0], command[1],
                 measured.vx - v_target, v_target]  # fmt: skip
        features = np.concatenate([state, params])
        extra = {"plant_s": s, "plant_w": w, "plant_theta": theta}
        return Observation(x0, params, features, extra)

    def finished(self, t: float, obs: Observation) -> str | None:
        d_spot, vx = obs.params[_D_SPOT], obs.x0[STATES.index("vx")]
        if abs(d_spot) < PARKED_DISTANCE and abs(vx) < PARKED_SPEED:
            self._parked_since = t if self._parked_since is None else self._parked_since
            if t - self._parked_since >= PARKED_TIME:
                return "parked"
        else:
            self._parked_since = None
        return None


def start_state(scenario: AvpScenario) -> PlantState:
    """The car at rest at the start of the path, offset by w0 and theta0."""
    path = scenario.path
    x, y = path.from_frenet(0.0, scenario.w0)
    psi = float(wrap_angle(path.heading(0.0) + scenario.theta0))
    return PlantState(float(x), float(y), psi, 0.0)


@functools.lru_cache(maxsize=8)
def _controller(
    solver: str,
    warm_start: str = DEFAULT_WARM_START,
    rescue: bool = True,
    budget: float | None = BUDGET,
) -> Nmpc:
    """One NMPC per process and setting: building the CasADi functions takes a while."""
    return Nmpc(
        avp_ocp(),
        solver=solver,
        control_period=CONTROL_PERIOD,
        warm_start=warm_start,
        bootstrap=True,
        rescue=rescue,
        budget=budget,
        budget_clock=BUDGET_CLOCK,
    )


def simulate(
    scenario: AvpScenario,
    tuning: str | Tuning = "baseline",
    duration: float = 60.0,
    solver: str = DEFAULT_SOLVER,
    predictor: Callable[[np.ndarray], np.ndarray] | None = None,
    noise: bool = False,
    warm_start: str = DEFAULT_WARM_START,
    on_step: Callable[[ClosedLoopLog], None] | None = None,
    rescue: bool = True,
    budget: float | None = BUDGET,
) -> ClosedLoopLog:
    """Run one scenario in closed loop for duration s: scenario in, log out (run = scenario id).

    on_step: gets each control step's row as it is logged (see ClosedLoop.run).
    rescue: re-solve failed steps with IPOPT (see `Nmpc`); the log's
    solver_rescued column marks those steps. budget: s a warm-started solve may
    take (see `Nmpc`), None for no limit.
    """
    tuning = TUNINGS[tuning] if isinstance(tuning, str) else tuning
    plant = Plant(AVP_PROTOTYPE, noise=Noise() if noise else None, seed=scenario.seed)
    loop = ClosedLoop(plant, _controller(solver, warm_start, rescue, budget), predictor=predictor)
    meta = {
        "kind": "avp",
        "tuning": tuning.name,
        "scenarios": {str(scenario.id): scenario.to_dict()},
        "cbf_margin": CBF_MARGIN,
        "rescue_solver": "ipopt" if rescue else None,
        "solve_budget": budget,
        "solve_budget_clock": BUDGET_CLOCK,
    }
    task, start = AvpTask(scenario, tuning), start_state(scenario)
    return loop.run(task, start, duration, scenario.id, meta, on_step=on_step)


def run_campaign(
    n: int, duration: float, seed: int, tuning: str = "baseline", progress=None,
    solver: str = DEFAULT_SOLVER,
) -> ClosedLoopLog:  # fmt: skip
    """n seeded scenarios in closed loop, as one log; progress(done, n) after each run."""
    logs = []
    for i, scenario in enumerate(sample_scenarios(n, seed)):
        logs.append(simulate(scenario, tuning, duration, solver))
        if progress is not None:
            progress(i + 1, n)
    return merge(logs)


def merge(logs: list[ClosedLoopLog]) -> ClosedLoopLog:
    """Concatenate runs, keeping every run's scenario and end reason in the metadata."""
    out = ClosedLoopLog.concat(logs)
    meta = dict(out.meta)
    for key in ("scenarios", "end_reasons"):
        meta[key] = {k: v for g in logs for k, v in g.meta.get(key, {}).items()}
    return replace(out, meta=meta)
