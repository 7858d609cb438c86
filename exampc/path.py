"""Reference paths: smooth planar curves parametrized by arc length.

A path is a cubic spline x(s), y(s) in the arc length s (m), so heading and
curvature are continuous (the NMPC's path-frame model needs kappa(s) without
jumps). Closed paths are periodic and every method wraps s modulo the length.
The Frenet frame: w is the lateral offset, positive to the left of the
direction of travel (m); theta is the heading error psi - heading(s) (rad).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_simpson
from scipy.interpolate import CubicSpline, splev, splprep


class PathError(ValueError):
    """Points that cannot make a path (too few, repeated, non-finite)."""


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi) (rad)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _eval_bspline(tck, u: np.ndarray, der: int = 0) -> tuple[np.ndarray, np.ndarray]:
    x, y = splev(u, tck, der=der)
    return x, y


def _eval_cubic(spline: CubicSpline, u: np.ndarray, der: int = 0) -> tuple[np.ndarray, np.ndarray]:
    p = spline(u, der)
    return p[:, 0], p[:, 1]


def _arc_length(curve, u: np.ndarray) -> np.ndarray:
    """Cumulative arc length (m) of a parametric curve at the increasing parameters u."""
    dx, dy = curve(u, 1)
    return cumulative_simpson(np.hypot(dx, dy), x=u, initial=0.0)


@dataclass(frozen=True)
class Path:
    """An arc-length-parametrized C2 curve.

    spline: the cubic spline s -> (x, y) in m, on [0, length]. closed: whether
    the curve is periodic. Build one with `Path.from_points`.
    """

    spline: CubicSpline
    closed: bool

    @property
    def length(self) -> float:
        """Arc length of the curve (m)."""
        return float(self.spline.x[-1])

    @classmethod
    def from_points(
        cls,
        x,
        y,
        closed: bool = False,
        smoothing: float = 0.0,
        spacing: float | None = None,
    ) -> Path:
        """Smooth curve through (or near) the points x, y (m), in their order.

        closed: join the last point to the first with a periodic spline (a repeated
        first point at the end is accepted and dropped). smoothing: allowed RMS
        distance (m) of the curve from the points, for noisy centerlines; 0
        interpolates. spacing: knot spacing of the arc-length spline (m); by
        default the mean spacing of the points, at most 5 m.
        """
        pts = np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])
        if not np.all(np.isfinite(pts)):
            raise PathError("path points must be finite numbers")
        if closed and len(pts) > 1 and np.allclose(pts[0], pts[-1], atol=1e-9):
            pts = pts[:-1]
        steps = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(steps <= 1e-9):
            i = int(np.argmax(steps <= 1e-9))
            raise PathError(f"path points {i} and {i + 1} coincide; remove repeated points")
        if len(pts) < (4 if closed else 2):
            raise PathError(
                f"a {'closed' if closed else 'open'} path needs at least "
                f"{4 if closed else 2} distinct points, got {len(pts)}"
            )
        if closed:
            pts = np.vstack([pts, pts[:1]])
            steps = np.hypot(*np.diff(pts, axis=0).T)
        u = np.concatenate([[0.0], np.cumsum(steps)])
        k = min(3, len(pts) - 1)
        tck, _ = splprep(pts.T, u=u, k=k, s=len(pts) * smoothing**2, per=int(closed), quiet=1)
        draft = functools.partial(_eval_bspline, tck)
        if spacing is None:
            spacing = min(5.0, u[-1] / (len(pts) - 1))
        # Resample at equal arc length; twice, so that the spline parameter is arc length.
        for _ in range(2):
            dense = np.linspace(u[0], u[-1], 20 * len(u) + 1)
            s_dense = _arc_length(draft, dense)
            n = max(int(np.ceil(s_dense[-1] / spacing)), 4 if closed else 2)
            s_knots = np.linspace(0.0, s_dense[-1], n + 1)
            knots = np.column_stack(draft(np.interp(s_knots, s_dense, dense)))
            if closed:
                knots[-1] = knots[0]
            spline = CubicSpline(s_knots, knots, bc_type="periodic" if closed else "not-a-knot")
            draft = functools.partial(_eval_cubic, spline)
            u = s_knots
        return cls(spline=spline, closed=closed)

    # -- evaluation ----------------------------------------------------------
    def _s(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if self.closed:
            return np.mod(s, self.length)
        return np.clip(s, 0.0, self.length)

    def position(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Point (x, y) in m at arc length s (m)."""
        p = self.spline(self._s(s))
        return p[..., 0], p[..., 1]

    def tangent(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Unit tangent (dx/ds, dy/ds) at arc length s (m)."""
        d = self.spline(self._s(s), 1)
        norm = np.hypot(d[..., 0], d[..., 1])
        return d[..., 0] / norm, d[..., 1] / norm

    def heading(self, s) -> np.ndarray:
        """Direction of travel at arc length s (rad, in [-pi, pi))."""
        tx, ty = self.tangent(s)
        return wrap_angle(np.arctan2(ty, tx))

    def curvature(self, s) -> np.ndarray:
        """Signed curvature at arc length s (1/m, positive turning left)."""
        ss = self._s(s)
        d1, d2 = self.spline(ss, 1), self.spline(ss, 2)
        cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
        return cross / np.hypot(d1[..., 0], d1[..., 1]) ** 3

    def from_frenet(self, s, w) -> tuple[np.ndarray, np.ndarray]:
        """Point (x, y) in m at arc length s (m) and left-positive offset w (m)."""
        px, py = self.position(s)
        tx, ty = self.tangent(s)
        w = np.asarray(w, dtype=float)
        return px - w * ty, py + w * tx

    def to_frenet(self, x, y, psi=0.0, s_guess=None, iterations: int = 8):
        """Project points onto the path: (s, w, theta).

        x, y: position (m); psi: heading (rad). s_guess: arc length(s) near the
        projection (m), e.g. the previous step's; without it the nearest of a dense
        set of path samples starts the search. Newton steps on (p - r(s)) . t(s) = 0
        then refine s. Returns s in [0, length) (m), the left-positive offset w (m)
        and the heading error theta = psi - heading(s) wrapped to [-pi, pi) (rad).
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        if s_guess is None:
            s = self._nearest_sample(x.ravel(), y.ravel()).reshape(x.shape)
        else:
            s = np.broadcast_to(np.asarray(s_guess, dtype=float), x.shape).copy()
        max_step = 2.0 * float(np.min(np.diff(self.spline.x)))  # stay near the starting knot
        for _ in range(iterations):
            ss = self._s(s)
            p, d1, d2 = self.spline(ss), self.spline(ss, 1), self.spline(ss, 2)
            ex, ey = x - p[..., 0], y - p[..., 1]
            f = ex * d1[..., 0] + ey * d1[..., 1]
            df = -(d1[..., 0] ** 2 + d1[..., 1] ** 2) + ex * d2[..., 0] + ey * d2[..., 1]
            # A non-negative slope means a distance maximum nearby: take a gradient step instead.
            step = np.where(df < 0.0, -f / np.where(df < 0.0, df, -1.0), f)
            s = ss + np.clip(step, -max_step, max_step)
            if np.all(np.abs(step) < 1e-9):
                break
        s = self._s(s)
        px, py = self.position(s)
        tx, ty = self.tangent(s)
        w = (x - px) * (-ty) + (y - py) * tx
        theta = wrap_angle(np.asarray(psi, dtype=float) - np.arctan2(ty, tx))
        return s, w, theta

    def _nearest_sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Arc length of the dense path sample nearest to each point (m)."""
        grid = np.linspace(0.0, self.length, max(int(self.length / 0.5), 50) + 1)
        px, py = self.position(grid)
        out = np.empty(x.shape)
        for i0 in range(0, len(x), 256):  # chunks bound the memory of the distance table
            d2 = (x[i0 : i0 + 256, None] - px) ** 2 + (y[i0 : i0 + 256, None] - py) ** 2
            out[i0 : i0 + 256] = grid[np.argmin(d2, axis=1)]
        return out
