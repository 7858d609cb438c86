"""Race tracks: a closed centerline path with left and right widths.

Track files use the layout of the public race-track databases (for example
TUM's racetrack-database): one centerline point per row,
`x_m, y_m, w_tr_right_m, w_tr_left_m`, distances in m, optionally a header line
starting with `#`. The track is implicitly closed: the last point lies near
the first and the centerline runs on from the last point back to the first.
Closed means the gap between last and first point is at most
CLOSURE_SPACINGS times the median spacing of the points (a public file's gap
is one ordinary spacing), or an explicit tolerance in m.

A built-in track comes from a seed: straights and constant-radius corners joined
by linear curvature ramps, one straight of about a kilometre, a few kilometres
around, closed exactly and checked for self-intersection.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, replace
from pathlib import Path as FilePath
from typing import Any

import numpy as np
from scipy.optimize import linprog

from exampc.path import Path, PathError
from exampc.vehicle.params import GRAVITY, VehicleParams

COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
# m: the curvature a car drives by is the centerline's averaged over this much track.
# Points traced from maps move by +-0.2 m; 5 m apart, that makes the spline's
# curvature wiggle by up to 0.014 1/m on straights (a 70 m corner, 40 m/s at the
# limit); averaged over 20 m the error left is 0.0007 1/m RMS.
CURVATURE_WINDOW = 20.0
MIN_POINTS = 10
CLOSURE_SPACINGS = 3.0


class TrackError(ValueError):
    """A track file or track description that cannot be used; the message names the place."""


@dataclass(frozen=True)
class Track:
    """A closed track.

    name: where it came from (file name or `builtin-<seed>`). centerline: the
    closed arc-length path (m). width_s: arc lengths (m) at which width_left and
    width_right (m, distance from the centerline to each edge) are given;
    between them the widths are linear in s and periodic.
    curvature_window: length (m) over which `curvature` averages the centerline's.
    """

    name: str
    centerline: Path
    width_s: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray
    curvature_window: float = CURVATURE_WINDOW

    def __post_init__(self) -> None:
        # The averaged curvature, every metre round the lap: a moving mean over the window.
        n = max(int(np.ceil(self.length)), MIN_POINTS)
        s = np.linspace(0.0, self.length, n, endpoint=False)
        kappa = self.centerline.curvature(s)
        half = max(round(0.5 * self.curvature_window * n / self.length), 0)
        cumulative = np.cumsum(np.concatenate([kappa[-half - 1 :], kappa, kappa[:half]]))
        mean = (cumulative[2 * half + 1 :] - cumulative[: -2 * half - 1]) / (2 * half + 1)
        object.__setattr__(self, "_kappa", (s, mean))

    @property
    def length(self) -> float:
        """Lap length along the centerline (m)."""
        return self.centerline.length

    def curvature(self, s) -> np.ndarray:
        """Curvature (1/m, positive left) of the centerline at arc length s (m), averaged
        over curvature_window m of track around s: what the car's plans and the QSS lap
        drive by, free of the wiggles of digitizing noise."""
        grid, mean = self._kappa
        return np.interp(s, grid, mean, period=self.length)

    def left(self, s) -> np.ndarray:
        """Distance from the centerline to the left edge at arc length s (m)."""
        return np.interp(s, self.width_s, self.width_left, period=self.length)

    def right(self, s) -> np.ndarray:
        """Distance from the centerline to the right edge at arc length s (m)."""
        return np.interp(s, self.width_s, self.width_right, period=self.length)

    def min_widths(self, s0, s1, samples: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """Smallest left and right widths (m) over each arc-length interval [s0, s1] (m)."""
        frac = np.linspace(0.0, 1.0, samples + 1)
        s0, s1 = np.asarray(s0, dtype=float), np.asarray(s1, dtype=float)
        ss = s0[..., None] + (s1 - s0)[..., None] * frac
        return self.left(ss).min(axis=-1), self.right(ss).min(axis=-1)

    def edges(self, step: float = 5.0) -> dict[str, np.ndarray]:
        """Centerline and edges sampled every `step` m: s, x, y, left_x/y, right_x/y."""
        s = np.linspace(0.0, self.length, max(int(self.length / step), 10) + 1)
        x, y = self.centerline.position(s)
        lx, ly = self.centerline.from_frenet(s, self.left(s))
        rx, ry = self.centerline.from_frenet(s, -self.right(s))
        return {"s": s, "x": x, "y": y, "left_x": lx, "left_y": ly, "right_x": rx, "right_y": ry}

    def to_meta(self, step: float = 10.0) -> dict[str, Any]:
        """JSON-able drawing of the track for log metadata (m, rounded to cm)."""
        edges = self.edges(step)
        return {
            "name": self.name,
            "length": round(self.length, 3),
            **{k: np.round(v, 2).tolist() for k, v in edges.items()},
        }

    def to_csv(self, step: float = 5.0) -> str:
        """The track in the public file layout, one row every `step` m."""
        e = self.edges(step)
        n = len(e["s"]) - 1  # the last sample repeats the first
        rows = np.column_stack([e["x"], e["y"], self.right(e["s"]), self.left(e["s"])])[:n]
        out = io.StringIO()
        out.write("# " + ",".join(COLUMNS) + "\n")
        np.savetxt(out, rows, delimiter=",", fmt="%.4f")
        return out.getvalue()


def from_points(
    name: str,
    x: np.ndarray,
    y: np.ndarray,
    width_right: np.ndarray,
    width_left: np.ndarray,
    smoothing: float = 0.1,
) -> Track:
    """A track through centerline points (m) with widths (m) at each point.

    smoothing: allowed RMS distance of the smoothed centerline from the points (m).
    """
    try:
        centerline = Path.from_points(x, y, closed=True, smoothing=smoothing)
    except PathError as err:
        raise TrackError(f"{name}: {err}") from err
    # Arc length of each given point: project it, starting from its chord-length guess.
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    guess = chord / (chord[-1] + np.hypot(x[0] - x[-1], y[0] - y[-1])) * centerline.length
    s, _, _ = centerline.to_frenet(x, y, 0.0, s_guess=guess)
    order = np.argsort(s)
    return Track(
        name=name,
        centerline=centerline,
        width_s=s[order],
        width_left=np.asarray(width_left, dtype=float)[order],
        width_right=np.asarray(width_right, dtype=float)[order],
    )


def _parse_rows(name: str, text: str) -> tuple[np.ndarray, np.ndarray]:
    """Numeric table and file line numbers (1-based) of the data rows."""
    rows, lines = [], []
    # one record per line whatever the line ends (\n, \r\n or a lone \r); a quoted cell
    # never spans lines in this layout
    try:
        records = [next(csv.reader([line]), []) for line in text.splitlines()]
    except csv.Error as err:
        raise TrackError(f"{name}: not a CSV table ({err})") from err
    for lineno, cells in enumerate(records, start=1):
        if not cells or all(not c.strip() for c in cells) or cells[0].lstrip().startswith("#"):
            continue
        if len(cells) != len(COLUMNS):
            raise TrackError(
                f"{name}, row {lineno}: {len(cells)} columns, expected {len(COLUMNS)} "
                f"({', '.join(COLUMNS)})"
            )
        values = []
        for col, cell in zip(COLUMNS, cells, strict=True):
            try:
                value = float(cell)
            except ValueError:
                value = np.nan
            if not np.isfinite(value):
                raise TrackError(
                    f"{name}, row {lineno}, column {col}: {cell.strip()!r} is not a finite number"
                )
            values.append(value)
        rows.append(values)
        lines.append(lineno)
    return np.array(rows, dtype=float).reshape(-1, len(COLUMNS)), np.array(lines)


def parse_track(
    name: str,
    text: str,
    smoothing: float = 0.1,
    closure_tolerance: float | None = None,
) -> Track:
    """A track from the text of a file in the public layout (see the module docstring).

    closure_tolerance: largest allowed gap between last and first point (m); by
    default CLOSURE_SPACINGS times the median point spacing.
    """
    table, lines = _parse_rows(name, text)
    if len(table) < MIN_POINTS:
        raise TrackError(
            f"{name}: {len(table)} centerline points, a track needs at least {MIN_POINTS}"
        )
    for j in (2, 3):
        bad = np.flatnonzero(table[:, j] < 0.0)
        if bad.size:
            i = bad[0]
            raise TrackError(
                f"{name}, row {lines[i]}, column {COLUMNS[j]}: width {table[i, j]} m is negative"
            )
    x, y = table[:, 0], table[:, 1]
    steps = np.hypot(np.diff(x), np.diff(y))
    repeated = np.flatnonzero(steps < 1e-6)
    if repeated.size:
        i = repeated[0]
        raise TrackError(f"{name}, rows {lines[i]} and {lines[i + 1]}: the same point twice")
    gap = float(np.hypot(x[-1] - x[0], y[-1] - y[0]))
    tolerance = (
        CLOSURE_SPACINGS * np.median(steps) if closure_tolerance is None else closure_tolerance
    )
    if gap > tolerance:
        raise TrackError(
            f"{name}: not closed, the last point (row {lines[-1]}) is {gap:.1f} m from the first "
            f"(row {lines[0]}); allowed {tolerance:.1f} m"
        )
    if gap < 1e-6:  # the first point repeated at the end
        table = table[:-1]
    return from_points(name, *table.T, smoothing=smoothing)


def load_track(file, smoothing: float = 0.1, closure_tolerance: float | None = None) -> Track:
    """A track from a CSV file in the public layout (see the module docstring)."""
    file = FilePath(file)
    try:
        text = file.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise TrackError(f"{file}: cannot read the track file ({err})") from err
    return parse_track(str(file), text, smoothing=smoothing, closure_tolerance=closure_tolerance)


# -- built-in track --------------------------------------------------------------
LONG_STRAIGHT = 1100.0  # m, enough to pass 300 km/h out of a fast corner
BUILTIN_WIDTH = 6.0  # m each side of the centerline
_STEP = 1.0  # m between samples of the generated centerline


def _corner(radius: float, angle: float) -> list[tuple[float, float, float]]:
    """Curvature segments (length m, kappa start, kappa end 1/m) of one corner."""
    kappa = np.sign(angle) / radius
    ramp = min(0.3 * radius * abs(angle), 60.0)  # a clothoid entry and exit
    arc = radius * abs(angle) - ramp  # the two half-ramps turn by ramp * kappa together
    return [(ramp, 0.0, kappa), (arc, kappa, kappa), (ramp, kappa, 0.0)]


def _integrate(segments: list[tuple[float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Centerline points (m) about _STEP apart along curvature segments, from (0, 0) heading +x."""
    ds, kappa = [], []
    for length, k0, k1 in segments:
        n = max(int(np.ceil(length / _STEP)), 1)
        ds.append(np.full(n, length / n))
        kappa.append(np.linspace(k0, k1, n + 1))
    # Trapezoids integrate the piecewise-linear curvature exactly: the turns add up to 2 pi.
    turn = np.concatenate([0.5 * (k[:-1] + k[1:]) * d for k, d in zip(kappa, ds, strict=True)])
    heading = np.concatenate([[0.0], np.cumsum(turn)])
    ds = np.concatenate(ds)
    mid = heading[:-1] + 0.5 * np.diff(heading)
    x = np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
    return x, y


def _self_clearance(x: np.ndarray, y: np.ndarray, skip: float) -> float:
    """Closest approach (m) of centerline points more than `skip` m apart along it."""
    sub = slice(None, None, 5)
    px, py = x[sub], y[sub]
    s = np.arange(len(x))[sub] * _STEP
    lap = len(x) * _STEP
    along = np.abs(s[:, None] - s[None, :])
    along = np.minimum(along, lap - along)
    dist = np.hypot(px[:, None] - px[None, :], py[:, None] - py[None, :])
    return float(np.min(np.where(along > skip, dist, np.inf)))


def builtin_track(
    seed: int = 0,
    corners: int = 10,
    length: tuple[float, float] = (3500.0, 5000.0),
    attempts: int = 200,
) -> Track:
    """A closed circuit generated from `seed` (widths BUILTIN_WIDTH m), `length` m around.

    `corners` corners of radius 25 to 250 m and mostly left-handed, so the sum
    of turns is one full turn; straights of 60 to 400 m between them, the first
    one LONG_STRAIGHT m. The straights are lengthened as little as possible to
    close the loop. Fewer corners and a shorter length (say 4 and 1.8 to 2.8 km)
    give a short circuit that keeps the long straight.
    """
    if corners < 3 or not 0.0 < length[0] < length[1]:
        raise TrackError(f"a built-in track needs 3 corners or more and a length range, got "
                         f"{corners} corners and {length} m")  # fmt: skip
    rng = np.random.default_rng(seed)
    for _ in range(attempts):
        angles = rng.uniform(np.radians(30.0), np.radians(150.0), corners)
        angles[rng.random(corners) < 0.25] *= -1.0
        left = angles > 0
        if not left.any():
            continue
        angles[left] *= (2 * np.pi - angles[~left].sum()) / angles[left].sum()
        if np.max(np.abs(angles)) > np.radians(175.0):
            continue
        radii = np.exp(rng.uniform(np.log(25.0), np.log(200.0), corners))
        straights = rng.uniform(50.0, 300.0, corners)
        straights[0] = LONG_STRAIGHT
        # Direction of each straight: straight i follows corners 0..i-1.
        headings = np.concatenate([[0.0], np.cumsum(angles)[:-1]])
        segments = []
        for straight, radius, angle in zip(straights, radii, angles, strict=True):
            segments += [(straight, 0.0, 0.0), *_corner(radius, angle)]
        x, y = _integrate(segments)
        gap = np.array([x[-1] - x[0], y[-1] - y[0]])
        # Close the loop with the least added straight length (straights only grow).
        directions = np.vstack([np.cos(headings), np.sin(headings)])
        closure = linprog(np.ones(corners), A_eq=directions, b_eq=-gap, bounds=(0.0, None))
        if closure.status != 0:
            continue
        straights += closure.x
        segments = []
        for straight, radius, angle in zip(straights, radii, angles, strict=True):
            segments += [(straight, 0.0, 0.0), *_corner(radius, angle)]
        x, y = _integrate(segments)
        lap = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
        if not length[0] <= lap <= length[1] or straights[0] > 1.5 * LONG_STRAIGHT:
            continue
        if _self_clearance(x[:-1], y[:-1], skip=150.0) < 4.0 * BUILTIN_WIDTH:
            continue
        keep = slice(0, len(x) - 1, 5)  # every 5 m, like a public track file
        width = np.full(len(x[keep]), BUILTIN_WIDTH)
        return from_points(f"builtin-{seed}", x[keep], y[keep], width, width, smoothing=0.0)
    raise TrackError(f"no valid built-in track for seed {seed} in {attempts} attempts")


# -- generated circuits with the features of real ones ----------------------------
NARROW_WIDTH = 3.5  # m each side of the centerline on a narrow stretch
CHICANE_LENGTH = 100.0  # m, longest left-right (or right-left) of a chicane


@dataclass(frozen=True)
class _Corner:
    """One corner of a generated circuit: the straight before it (m), radius (m), turn (rad).

    fixed: the straight keeps its length when the loop is closed (inside a chicane);
    free: a left-hander's turn is scaled so that the turns add up to one full turn;
    narrow: the second half of the straight before it and the corner are a narrow
    stretch.
    """

    straight: float
    radius: float
    angle: float
    fixed: bool = False
    free: bool = False
    narrow: bool = False


def _chicane(rng: np.random.Generator, straight: float, narrow: bool) -> list[_Corner]:
    """A chicane after `straight` m: two corners of opposite hand within CHICANE_LENGTH m."""
    radius = rng.uniform(20.0, 40.0)
    angle = np.radians(rng.uniform(35.0, 60.0)) * rng.choice([-1.0, 1.0])
    gap = rng.uniform(0.0, 10.0)
    if 2.0 * radius * abs(angle) + gap > CHICANE_LENGTH:  # stay within the chicane's length
        radius = (CHICANE_LENGTH - gap) / (2.0 * abs(angle))
    return [_Corner(straight, radius, angle, narrow=narrow),
            _Corner(gap, radius, -angle, fixed=True, narrow=narrow)]  # fmt: skip


def _circuit_corners(rng: np.random.Generator, short: bool) -> list[_Corner] | None:
    """The layout of a generated circuit: its corners and the straights before them; None
    when the draw cannot make one full turn with corners of at most 175 degrees."""
    n, straight = (4, 150.0) if short else (8, 250.0)
    corners = [
        _Corner(rng.uniform(50.0, straight), np.exp(rng.uniform(np.log(40.0), np.log(150.0))),
                np.radians(rng.uniform(30.0, 120.0)) * (-1.0 if rng.random() < 0.25 else 1.0),
                free=True)
        for _ in range(n)
    ]  # fmt: skip
    hairpin = _Corner(rng.uniform(150.0, 250.0), rng.uniform(12.0, 20.0),
                      np.radians(rng.uniform(150.0, 175.0)), narrow=True)  # fmt: skip
    corners.insert(int(rng.integers(1, n)), hairpin)
    narrow_chicane = bool(rng.random() < 0.5)
    long_straight = rng.uniform(400.0, 600.0) if short else rng.uniform(800.0, 1100.0)
    corners[:0] = _chicane(rng, long_straight, narrow=narrow_chicane)
    if not short:
        sweepers = [
            _Corner(rng.uniform(100.0, 250.0), rng.uniform(150.0, 300.0),
                    np.radians(rng.uniform(30.0, 60.0))),
            _Corner(rng.uniform(50.0, 150.0), rng.uniform(150.0, 300.0),
                    -np.radians(rng.uniform(20.0, 45.0))),  # and back the other way
        ]  # fmt: skip
        at = int(rng.integers(3, len(corners)))
        corners[at:at] = sweepers
        at = int(rng.integers(at + 3, len(corners) + 1))
        corners[at:at] = _chicane(rng, rng.uniform(400.0, 700.0), narrow=not narrow_chicane)
    # The free left-handers take what makes one full turn.
    left = sum(c.angle for c in corners if c.free and c.angle > 0)
    rest = sum(c.angle for c in corners if not (c.free and c.angle > 0))
    if left <= 0.0:
        return None
    scale = (2.0 * np.pi - rest) / left
    corners = [replace(c, angle=c.angle * scale) if c.free and c.angle > 0 else c for c in corners]
    if max(abs(c.angle) for c in corners) > np.radians(175.0):
        return None
    return corners


def circuit_track(
    seed: int = 0, short: bool = False, noise: float = 0.0, attempts: int = 1000
) -> Track:
    """A closed circuit generated from `seed`, with the features of real ones.

    A long straight into a chicane (two corners of opposite hand, 20-40 m radius,
    within CHICANE_LENGTH m), a hairpin of 12-20 m radius, corners of 40-150 m
    radius; unless `short`, also a fast sweeper pair (150-300 m radius) and a
    second straight into a second chicane. The hairpin and one of the chicanes
    lie on narrow stretches (NARROW_WIDTH m each side, BUILTIN_WIDTH elsewhere).
    Short circuits are 1.4-2.4 km around (a straight of 400-600 m, four more
    corners), the others 3.5-5.5 km (a straight of 800-1100 m, eight more corners).
    noise: digitizing noise (m): the centerline points, every 5 m as in a public
    track file, move by up to +-noise in x and y, and the track is read from
    them as a file would be (`parse_track`'s default smoothing).
    attempts: random layouts tried before a TrackError; of seeds 0-59 of both kinds,
    long seed 14 alone needed more than 200 (`--track circuit:14` was refused).
    """
    rng = np.random.default_rng(seed)
    length = (1400.0, 2400.0) if short else (3500.0, 5500.0)
    for _ in range(attempts):
        corners = _circuit_corners(rng, short)
        if corners is None:
            continue
        straights = np.array([c.straight for c in corners])
        angles = np.array([c.angle for c in corners])
        headings = np.concatenate([[0.0], np.cumsum(angles)[:-1]])
        x, y = _integrate(_segments(corners, straights))
        gap = np.array([x[-1] - x[0], y[-1] - y[0]])
        # Close the loop with the least added straight length (not inside a chicane).
        directions = np.vstack([np.cos(headings), np.sin(headings)])
        bounds = [(0.0, 0.0) if c.fixed else (0.0, None) for c in corners]
        closure = linprog(np.ones(len(corners)), A_eq=directions, b_eq=-gap, bounds=bounds)
        if closure.status != 0:
            continue
        straights = straights + closure.x
        x, y = _integrate(_segments(corners, straights))
        lap = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
        if not length[0] <= lap <= length[1]:
            continue
        if _self_clearance(x[:-1], y[:-1], skip=150.0) < 3.0 * BUILTIN_WIDTH:
            continue
        width = _circuit_widths(corners, straights, len(x) - 1)
        keep = slice(0, len(x) - 1, 5)  # every 5 m, like a public track file
        px, py, pw = x[keep], y[keep], width[keep]
        name = f"circuit-{seed}" + ("-short" if short else "")
        if noise > 0.0:
            px = px + rng.uniform(-noise, noise, len(px))
            py = py + rng.uniform(-noise, noise, len(py))
            return from_points(f"{name}-noisy", px, py, pw, pw)
        return from_points(name, px, py, pw, pw, smoothing=0.0)
    raise TrackError(f"no valid circuit for seed {seed} in {attempts} attempts")


def _segments(corners: list[_Corner], straights: np.ndarray) -> list[tuple[float, float, float]]:
    """Curvature segments (see `_corner`) of the corners after their straights (m)."""
    segments = []
    for corner, straight in zip(corners, straights, strict=True):
        segments += [(straight, 0.0, 0.0), *_corner(corner.radius, corner.angle)]
    return segments


def _circuit_widths(corners: list[_Corner], straights: np.ndarray, n: int) -> np.ndarray:
    """Half widths (m) at the n centerline samples _STEP apart: narrow stretches from
    the middle of the straight before a narrow corner to 50 m past its end."""
    s = np.arange(n) * _STEP
    width = np.full(n, BUILTIN_WIDTH)
    start = 0.0
    for corner, straight in zip(corners, straights, strict=True):
        turn = sum(length for length, _, _ in _corner(corner.radius, corner.angle))
        if corner.narrow:
            width[(s >= start + 0.5 * straight) & (s <= start + straight + turn + 50.0)] = (
                NARROW_WIDTH
            )
        start += straight + turn
    return width


# -- quasi-steady-state lap ---------------------------------------------------------
QSS_STEP = 1.0  # m between the points of a QSS lap


def cornering_speed(car: VehicleParams, kappa) -> np.ndarray:
    """Steady cornering speed limit (m/s) of a point mass at curvature kappa (1/m).

    v^2 |kappa| = mu (g + downforce v^2 / m), capped at the top speed.
    """
    excess = np.abs(np.asarray(kappa, dtype=float)) - car.mu * car.downforce / car.mass
    with np.errstate(divide="ignore"):
        v = np.sqrt(car.mu * GRAVITY / np.maximum(excess, 0.0))
    return np.minimum(v, car.max_speed)


@dataclass(frozen=True)
class QssLap:
    """A quasi-steady-state lap: speed (m/s) at arc lengths s (m), and its time (s)."""

    s: np.ndarray
    speed: np.ndarray
    time: float


def _accelerate(car: VehicleParams, kappa: np.ndarray, v_cap: np.ndarray, step: float, brake: bool):
    """Speeds (m/s) one pass reaches, point after point, from v_cap[0] at the first point.

    Each step the tires give what the friction circle mu (m g + D v^2) leaves beside
    the lateral force m v^2 |kappa|, at most the drive force (power-limited) or the
    brake force; drag and rolling resistance slow the car either way. brake: the
    backward pass (the points given in reverse, deceleration counted as gain).
    """
    v = v_cap.copy()
    resistance_rolling = car.rolling * GRAVITY
    for i in range(len(v) - 1):
        speed = v[i]
        grip = car.mu * (GRAVITY + car.downforce * speed * speed / car.mass)
        lateral = speed * speed * abs(kappa[i])
        tire = np.sqrt(max(grip * grip - lateral * lateral, 0.0))
        resistance = car.drag * speed * speed / car.mass + resistance_rolling
        if brake:
            gain = min(car.brake_force / car.mass, tire) + resistance
        else:
            drive = car.power / np.sqrt(speed * speed + (car.power / car.drive_force) ** 2)
            gain = min(drive / car.mass, tire) - resistance
        v[i + 1] = min(np.sqrt(max(speed * speed + 2.0 * gain * step, 0.0)), v_cap[i + 1])
    return v


def qss_lap(
    track: Track,
    car: VehicleParams,
    step: float = QSS_STEP,
    keep: float | None = None,
    start_speed: float | None = None,
) -> QssLap:
    """The quasi-steady-state lap of a point mass `car` on the centerline of `track`.

    The speed at each point is the lowest of the cornering limit there
    (`cornering_speed`), what the car can accelerate to from behind (forward
    pass) and what it can brake down from ahead (backward pass). The lap is a
    flying one: both passes start and end at the slowest corner, at its limit.
    keep: if given (m), the centerline's radius is widened by the room the track
    leaves beside the car, its narrower side's width minus keep: a bound on what
    a car that uses the width can drive (`exampc.scenarios.racing.speed_caps`).
    start_speed: if given (m/s), the lap is the first one from s = 0 at that speed (a
    rolling start, as `exampc.scenarios.racing.race` drives it): the forward pass starts
    there, and nothing past the line slows the car before it.
    """
    n = max(int(np.ceil(track.length / step)), MIN_POINTS)
    s = np.linspace(0.0, track.length, n + 1)
    kappa = track.curvature(s)
    if keep is not None:
        room = np.maximum(np.minimum(track.left(s), track.right(s)) - keep, 0.0)
        kappa = np.abs(kappa) / (1.0 + np.abs(kappa) * room)
    cap = cornering_speed(car, kappa)
    reach = cap.copy()  # what the forward pass may reach at each point
    if start_speed is None:  # flying: from the slowest corner round, back to it
        first = int(np.argmin(cap[:-1]))
        order = np.append(np.arange(first, first + n) % n, first)
    else:  # from the line, at the start's speed
        if not start_speed >= 0.0:
            raise ValueError(f"a start speed must be >= 0 m/s, got {start_speed}")
        order = np.arange(n + 1)
        reach[0] = min(start_speed, cap[0])
    ds = track.length / n  # the points' spacing (`step` rounded to n per lap)
    forward = _accelerate(car, kappa[order], reach[order], ds, brake=False)
    backward = _accelerate(car, kappa[order][::-1], cap[order][::-1], ds, brake=True)
    speed = np.empty(n + 1)
    speed[order] = np.minimum(forward, backward[::-1])
    if start_speed is None:
        speed[-1] = speed[0]
    time = float(np.sum(2.0 * np.diff(s) / (speed[:-1] + speed[1:])))
    return QssLap(s=s, speed=speed, time=time)


def lap_lines(lap_times, qss: float, qss_start: float | None = None) -> list[str]:
    """One line a lap against the QSS centerline lap (`qss_lap`, s), as `exampc simulate
    racing` prints them and the dashboard shows them; the first lap, driven from a rolling
    start, also against the QSS lap from that start (`qss_lap(start_speed=...)`) if given."""
    lines = []
    for i, lap in enumerate(lap_times, start=1):
        line = f"lap {i}: {lap:.2f} s (QSS centerline {qss:.2f} s, {lap / qss:.2f}x"
        if i == 1 and qss_start:
            line += f"; from the start {qss_start:.2f} s, {lap / qss_start:.2f}x"
        lines.append(line + ")")
    return lines


GENERATED = {"builtin": builtin_track, "circuit": circuit_track}  # track kind -> generator


def generated_track(arg: str) -> tuple[str, int | None] | None:
    """The kind and seed that `arg` names as a generated track: "builtin" or "circuit"
    (seed None: the caller's), "builtin:<seed>" or "circuit:<seed>"; None when it names
    no kind of GENERATED. A seed that is no whole number is a TrackError."""
    name, colon, value = arg.partition(":")
    if name not in GENERATED:
        return None
    if colon and not value.strip().isdigit():
        raise TrackError(f"track {arg!r}: use '{name}' or '{name}:<seed>' (a whole number)")
    return name, int(value) if colon else None


def track_from_arg(arg: str, seed: int = 0) -> Track:
    """A generated track (`generated_track`; "builtin" and "circuit" from `seed`) or the
    path of a track file."""
    generated = generated_track(arg)
    if generated is None:
        return load_track(arg)
    kind, own = generated
    return GENERATED[kind](seed if own is None else own)
