"""Legendre splines: the low-order embedding of open-loop trajectories.

A horizon [0, T_H] is split into sections; on each section every variable is a
truncated Legendre series of order M in the section's own normalized time
tau* in [-1, 1]. Coefficient arrays have the shape
(batch, variables, sections, order + 1); coefficient j carries the j-th
derivative trend (alpha_0 offset, alpha_1 rate, ...).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import legendre as npleg

DEFAULT_SECTIONS, DEFAULT_ORDER, DEFAULT_REGIONS = 3, 4, 2  # the paper's layout


class LayoutError(ValueError):
    """A spline layout, a time grid or a coefficient array that does not fit."""


def _breaks(spec: int | tuple[float, ...] | list[float], what: str) -> tuple[float, ...]:
    """Breakpoints in [-1, 1] from a count (equal parts) or from explicit points."""
    if isinstance(spec, (int, np.integer)):
        if spec < 1:
            raise LayoutError(f"{what} must be at least 1, got {spec}")
        return tuple(float(v) for v in np.linspace(-1.0, 1.0, int(spec) + 1))
    pts = tuple(float(v) for v in spec)
    if len(pts) < 2 or pts[0] != -1.0 or pts[-1] != 1.0:
        raise LayoutError(f"{what} breakpoints must start at -1 and end at 1, got {pts}")
    if any(b <= a for a, b in itertools.pairwise(pts)):
        raise LayoutError(f"{what} breakpoints must be strictly increasing, got {pts}")
    return pts


@dataclass(frozen=True)
class SplineLayout:
    """How an open-loop trajectory is embedded.

    horizon: T_H in s. sections: N_S equal sections, or breakpoints of the
    normalized horizon [-1, 1]. order: M, the Legendre order on each section.
    regions: K equal hull regions per section, or breakpoints of the section's
    normalized time [-1, 1].
    """

    horizon: float
    sections: int | tuple[float, ...] = DEFAULT_SECTIONS
    order: int = DEFAULT_ORDER
    regions: int | tuple[float, ...] = DEFAULT_REGIONS
    section_breaks: tuple[float, ...] = field(init=False, repr=False)
    region_breaks: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not np.isfinite(self.horizon) or self.horizon <= 0:
            raise LayoutError(f"horizon must be a positive number of seconds, got {self.horizon}")
        if int(self.order) != self.order or self.order < 0:
            raise LayoutError(f"order must be a whole number >= 0, got {self.order}")
        object.__setattr__(self, "order", int(self.order))
        object.__setattr__(self, "section_breaks", _breaks(self.sections, "sections"))
        object.__setattr__(self, "region_breaks", _breaks(self.regions, "regions"))
        for name in ("sections", "regions"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)):
                object.__setattr__(self, name, tuple(float(v) for v in value))

    # -- sizes ---------------------------------------------------------------
    @property
    def n_sections(self) -> int:
        return len(self.section_breaks) - 1

    @property
    def n_regions(self) -> int:
        return len(self.region_breaks) - 1

    @property
    def n_coef(self) -> int:
        """Coefficients per variable: N_S * (M + 1)."""
        return self.n_sections * (self.order + 1)

    @property
    def section_times(self) -> np.ndarray:
        """Section boundaries in s, shape (N_S + 1,)."""
        return (np.asarray(self.section_breaks) + 1.0) * 0.5 * self.horizon

    # -- metadata ------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        def plain(v):
            return v if isinstance(v, int) else list(v)

        return {
            "horizon": float(self.horizon),
            "sections": plain(self.sections),
            "order": self.order,
            "regions": plain(self.regions),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SplineLayout:
        def spec(v):
            return int(v) if isinstance(v, (int, float)) and float(v).is_integer() else tuple(v)

        try:
            return cls(
                horizon=float(data["horizon"]),
                sections=spec(data.get("sections", DEFAULT_SECTIONS)),
                order=int(data.get("order", DEFAULT_ORDER)),
                regions=spec(data.get("regions", DEFAULT_REGIONS)),
            )
        except KeyError as exc:
            raise LayoutError(f"layout needs the key {exc.args[0]!r}") from exc

    # -- time grids ----------------------------------------------------------
    def locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Section index and local normalized time tau* in [-1, 1] for times t (s)."""
        t = np.asarray(t, dtype=float)
        if t.ndim != 1:
            raise LayoutError(f"times must be a 1-d array, got shape {t.shape}")
        tol = 1e-9 * self.horizon
        if t.size and (t.min() < -tol or t.max() > self.horizon + tol):
            raise LayoutError(
                f"times must lie in [0, {self.horizon}] s, got [{t.min():g}, {t.max():g}]"
            )
        edges = self.section_times
        sec = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, self.n_sections - 1)
        h = edges[sec + 1] - edges[sec]
        tau = np.clip(2.0 * (t - edges[sec]) / h - 1.0, -1.0, 1.0)
        return sec, tau

    def grid(self, step: float) -> np.ndarray:
        """The sampled horizon 0, step, ..., T_H - step (s), as an NMPC logs it."""
        return np.arange(self.n_samples(step)) * step

    def n_samples(self, step: float) -> int:
        if step <= 0:
            raise LayoutError(f"step must be positive, got {step}")
        return round(self.horizon / step)


# -- bases -------------------------------------------------------------------
def legendre_basis(tau: np.ndarray, order: int, derivative: int = 0) -> np.ndarray:
    """d^k/dtau^k of L_0..L_M at tau, shape (len(tau), M + 1)."""
    vander = npleg.legvander(np.asarray(tau, dtype=float), order)
    if derivative == 0:
        return vander
    # Derivative of each basis polynomial, re-expanded in the Legendre basis.
    d = npleg.legder(np.eye(order + 1), m=derivative, axis=0)
    d = np.vstack([d, np.zeros((derivative, order + 1))])[: order + 1]
    return vander @ d


def basis_matrix(layout: SplineLayout, t: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Block basis A with x(t) = A @ alpha, alpha flattened as (sections, order+1).

    Shape (len(t), N_S * (M + 1)); derivatives are with respect to time (1/s^k).
    A few times are looked up (read-only), as the live monitor asks at every step.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim == 1 and len(t) <= FEW_TIMES:
        return _few_basis(layout, t.tobytes(), derivative)
    return _basis(layout, t, derivative)


FEW_TIMES = 16  # times of a basis kept: the lookahead's [0, period] and the like


@functools.lru_cache(maxsize=256)
def _few_basis(layout: SplineLayout, t: bytes, derivative: int) -> np.ndarray:
    out = _basis(layout, np.frombuffer(t), derivative)
    out.setflags(write=False)
    return out


def _basis(layout: SplineLayout, t: np.ndarray, derivative: int, carry: float = 0.0):
    """carry: s by which each time's own section's polynomial is read later (past the
    section's end too, `shift_operator`)."""
    sec, tau = layout.locate(t)
    m1 = layout.order + 1
    h = np.diff(layout.section_times)[sec]
    tau = tau + 2.0 * carry / h
    local = legendre_basis(tau, layout.order, derivative) * ((2.0 / h) ** derivative)[:, None]
    out = np.zeros((len(sec), layout.n_coef))
    cols = sec[:, None] * m1 + np.arange(m1)[None, :]
    np.put_along_axis(out, cols, local, axis=1)
    return out


def check_coefs(layout: SplineLayout, coefs: np.ndarray) -> np.ndarray:
    coefs = np.asarray(coefs, dtype=float)
    want = (layout.n_sections, layout.order + 1)
    if coefs.ndim < 2 or coefs.shape[-2:] != want:
        raise LayoutError(
            f"coefficients must end in shape (sections, order+1) = {want}, got {coefs.shape}"
        )
    return coefs


# -- decode / encode ---------------------------------------------------------
def decode(layout: SplineLayout, coefs: np.ndarray, t: np.ndarray, derivative: int = 0):
    """Evaluate coefficient arrays (..., sections, order+1) at times t (s).

    Returns shape (..., len(t)): the trajectory, or its derivative-th time derivative.
    """
    coefs = check_coefs(layout, coefs)
    lead = coefs.shape[:-2]
    flat = coefs.reshape(-1, layout.n_coef)
    return (flat @ basis_matrix(layout, t, derivative).T).reshape(*lead, len(np.asarray(t)))


def continuity_matrix(layout: SplineLayout, continuity: int) -> np.ndarray:
    """Rows E with E @ alpha = 0 iff the sections join in value (and rate, for C1)."""
    m1 = layout.order + 1
    h = np.diff(layout.section_times)
    rows = []
    for i in range(layout.n_sections - 1):
        for k in range(continuity + 1):
            row = np.zeros(layout.n_coef)
            row[i * m1 : (i + 1) * m1] = legendre_basis([1.0], layout.order, k)[0] * (2 / h[i]) ** k
            row[(i + 1) * m1 : (i + 2) * m1] = (
                -legendre_basis([-1.0], layout.order, k)[0] * (2 / h[i + 1]) ** k
            )
            rows.append(row)
    return np.array(rows).reshape(-1, layout.n_coef)


@dataclass(frozen=True)
class Fit:
    """Result of fitting samples: coefficients and the RMS residual per trajectory."""

    coefs: np.ndarray  # (..., sections, order+1)
    residual: np.ndarray  # (...,) RMS of samples - fit, in the samples' units


def samples_per_section(layout: SplineLayout, t: np.ndarray) -> np.ndarray:
    """How many of the sample times t (s) fall in each section, shape (N_S,)."""
    sec, _ = layout.locate(np.asarray(t, dtype=float))
    return np.bincount(sec, minlength=layout.n_sections)


def _joined(layout: SplineLayout, continuity: int | None) -> np.ndarray:
    """Basis Z of the coefficients whose sections join (alpha = Z @ z), (n_coef, r)."""
    if continuity not in (None, 0, 1):
        raise LayoutError(f"continuity must be None, 0 or 1, got {continuity}")
    if continuity is None or layout.n_sections == 1:
        return np.eye(layout.n_coef)
    return null_space(continuity_matrix(layout, continuity))


def fit_operator(layout: SplineLayout, t: np.ndarray, continuity: int | None = 0) -> np.ndarray:
    """Linear map G (n_coef x len(t)) from samples on grid t to least-squares coefficients.

    continuity: None (sections free), 0 (joined in value) or 1 (value and rate),
    imposed exactly through a null-space parametrization.
    """
    counts = samples_per_section(layout, t)
    m1 = layout.order + 1
    if counts.min() < m1:
        worst = int(np.argmin(counts))
        raise LayoutError(
            f"section {worst} holds {counts[worst]} samples; order {layout.order} needs at "
            f"least {m1} per section"
        )
    null = _joined(layout, continuity)
    return null @ np.linalg.pinv(basis_matrix(layout, t) @ null)


def shift_operator(layout: SplineLayout, dt: float, carry: bool = True) -> np.ndarray:
    """Linear map (n_coef x n_coef) of one variable's coefficients: its plan over [dt, T + dt].

    Least-squares fit with C0 continuity on a dense grid, so the shifted plan is again a
    valid spline. What a warm start moves the previous plan on by (dt: the control period).
    carry: each section's polynomial carried on by dt past its end (the last one past T),
    so a section's new stretch is its own polynomial moved, and only the C0 fit joins
    them; else the plan as it is over [dt, T + dt], holding its end value past T. A
    collocated plan has rate jumps at the joints, which the fit across them spreads
    over the whole section: on 1249 recorded racing solves of circuit 8 from the carried
    shift, 23 instead of 40 stopped at the SQP's iteration limit (`bench_racing_solver.py`).
    """
    t = np.linspace(0.0, layout.horizon, 40 * layout.n_coef)
    if carry:
        moved = _basis(layout, t, 0, carry=dt)
    else:
        moved = basis_matrix(layout, np.minimum(t + dt, layout.horizon))
    return fit_operator(layout, t, continuity=0) @ moved


def step_fit_operator(
    layout: SplineLayout, edges: np.ndarray, continuity: int | None = 0
) -> np.ndarray:
    """Least squares in continuous time of a spline against a piecewise-constant signal.

    The signal holds value u_k on [edges[k], edges[k+1]] (s); edges run from 0 to
    T_H. Minimizing the integral of (x(t) - u(t))^2 dt is exact with the Legendre
    Gram matrix (diagonal per section: h / (2j + 1)) and the integrals of each basis
    polynomial over each interval (by its antiderivative), so no sampling grid is
    chosen and the jumps weigh what they hold. Returns G (n_coef x N): coefs = G @ u.
    """
    edges = np.asarray(edges, dtype=float)
    tol = 1e-9 * layout.horizon
    if edges.ndim != 1 or edges.size < 2 or (np.diff(edges) <= 0).any():
        raise LayoutError(f"interval edges must increase, got {edges}")
    if abs(edges[0]) > tol or abs(edges[-1] - layout.horizon) > tol:
        raise LayoutError(
            f"held values must cover [0, {layout.horizon:g}] s, got [{edges[0]:g}, {edges[-1]:g}]"
        )
    m1, bounds = layout.order + 1, layout.section_times
    h = np.diff(bounds)
    antiderivative = npleg.legint(np.eye(m1), axis=0)  # (M + 2, M + 1)
    moments = np.zeros((layout.n_coef, edges.size - 1))
    for i in range(layout.n_sections):
        lo = np.clip(edges[:-1], bounds[i], bounds[i + 1])
        hi = np.clip(edges[1:], bounds[i], bounds[i + 1])
        tau = [2.0 * (v - bounds[i]) / h[i] - 1.0 for v in (lo, hi)]
        prim = [npleg.legvander(v, m1) @ antiderivative for v in tau]  # (N, M + 1)
        moments[i * m1 : (i + 1) * m1] = (0.5 * h[i] * (prim[1] - prim[0])).T
    gram = np.diag(np.repeat(h, m1) / np.tile(2.0 * np.arange(m1) + 1.0, layout.n_sections))
    null = _joined(layout, continuity)
    return null @ np.linalg.solve(null.T @ gram @ null, null.T @ moments)


def null_space(e: np.ndarray) -> np.ndarray:
    """Orthonormal basis N (columns) of the coefficients alpha with e @ alpha = 0."""
    _, s, vt = np.linalg.svd(e)
    rank = int((s > 1e-12 * s.max()).sum()) if s.size else 0
    return vt[rank:].T


def projection(
    layout: SplineLayout, continuity: int = 0, start: bool = False, weights=None
) -> tuple[np.ndarray, np.ndarray]:
    """The closest spline that joins (and starts at a given value): alpha -> P alpha + g x0.

    alpha: one variable's flattened coefficients (sections * (order + 1)). The
    result joins in value (continuity 0) or value and rate (1) between
    sections, and, if start, has x(0) = x0, through the null space the
    constrained fit uses. Closest in sum_k (weights_k dalpha_k)^2; default
    weights: the L2 norm of the trajectory over the horizon. Returns P
    (n_coef, n_coef) and g (n_coef,) (zeros unless start).
    """
    rows = [continuity_matrix(layout, continuity)]
    if start:
        rows.append(basis_matrix(layout, np.array([0.0])))
    a = np.vstack(rows)
    if weights is None:
        # ||x||^2 over the horizon = sum over sections of h/2 * sum_j alpha_j^2 * 2 / (2j + 1)
        h = np.repeat(np.diff(layout.section_times), layout.order + 1)
        j = np.tile(np.arange(layout.order + 1), layout.n_sections)
        d = np.sqrt(h / (2 * j + 1))
    else:
        d = np.asarray(weights, dtype=float)
    null = null_space(a)
    reduced = d[:, None] * null  # the trajectory norm of null-space directions
    keep = null @ np.linalg.pinv(reduced) @ np.diag(d)  # alpha -> its part in the null space
    rhs = np.zeros(len(a))
    rhs[-1] = 1.0 if start else 0.0
    particular = np.linalg.pinv(a) @ rhs  # a spline that joins and starts at 1
    eye = np.eye(layout.n_coef)
    return keep, (eye - keep) @ particular


def fit(
    layout: SplineLayout, t: np.ndarray, samples: np.ndarray, continuity: int | None = 0
) -> Fit:
    """Least-squares Legendre spline through samples (..., len(t)) taken at times t (s)."""
    t = np.asarray(t, dtype=float)
    samples = np.asarray(samples, dtype=float)
    if samples.shape[-1:] != t.shape:
        raise LayoutError(f"samples end in {samples.shape[-1:]} points but the grid has {t.size}")
    g = fit_operator(layout, t, continuity)
    lead = samples.shape[:-1]
    flat = samples.reshape(-1, t.size)
    coefs = flat @ g.T
    err = flat - coefs @ basis_matrix(layout, t).T
    residual = np.sqrt(np.mean(err**2, axis=1))
    shape = (*lead, layout.n_sections, layout.order + 1)
    return Fit(coefs=coefs.reshape(shape), residual=residual.reshape(lead))


def fit_steps(
    layout: SplineLayout, edges: np.ndarray, values: np.ndarray, continuity: int | None = 0
) -> Fit:
    """Spline nearest (in continuous-time least squares) to values (..., N) held over the
    intervals [edges[k], edges[k+1]] (s), a zero-order hold; the residual is the RMS over
    the horizon of the spline minus the held signal, in the values' units."""
    values = np.asarray(values, dtype=float)
    edges = np.asarray(edges, dtype=float)
    if values.shape[-1:] != (edges.size - 1,):
        raise LayoutError(
            f"held values end in {values.shape[-1:]} intervals but the edges make {edges.size - 1}"
        )
    g = step_fit_operator(layout, edges, continuity)
    lead = values.shape[:-1]
    flat = values.reshape(-1, edges.size - 1)
    coefs = flat @ g.T
    # (x - u)^2 is a polynomial of degree 2M on each piece between an edge and a section
    # boundary: Gauss-Legendre with M + 1 nodes per piece integrates it exactly.
    cuts = np.union1d(edges, layout.section_times)
    nodes, weights = npleg.leggauss(layout.order + 1)
    mid, half = (cuts[1:] + cuts[:-1]) / 2, np.diff(cuts) / 2
    t = (mid[:, None] + half[:, None] * nodes).ravel()
    w = (half[:, None] * weights).ravel()
    interval = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, edges.size - 2)
    error = coefs @ basis_matrix(layout, t).T - flat[:, interval]
    residual = np.sqrt((error**2) @ w / layout.horizon)
    shape = (*lead, layout.n_sections, layout.order + 1)
    return Fit(coefs=coefs.reshape(shape), residual=residual.reshape(lead))


def supported_layout(
    horizon: float,
    grids: list[np.ndarray],
    sections: int | None = None,
    order: int | None = None,
    regions: int | tuple[float, ...] = DEFAULT_REGIONS,
) -> SplineLayout | None:
    """The layout with the most coefficients, within the default's sections and order,
    that every grid of sample times (s) supports, or None if none does.

    A section must hold at least order + 2 samples (a least-squares fit, not an
    interpolation that follows every wiggle); only where nothing meets that, order +
    1. Ties go to fewer sections. sections or order, where given, are kept.
    """
    candidates = [
        SplineLayout(horizon, s, m, regions)
        for s in ([sections] if sections else range(1, DEFAULT_SECTIONS + 1))
        for m in ([order] if order is not None else range(DEFAULT_ORDER + 1))
    ]
    candidates.sort(key=lambda c: (-c.n_coef, c.n_sections))
    for spare in (1, 0):
        for layout in candidates:
            need = layout.order + 1 + spare
            if all(samples_per_section(layout, t).min() >= need for t in grids):
                return layout
    return None


# -- naming and the dimensionality report ------------------------------------
def coef_names(layout: SplineLayout, variables: list[str] | tuple[str, ...]) -> list[str]:
    """Column names coef_<var>_<section>_<order>, in the order of a flattened array."""
    return [
        f"coef_{v}_{i}_{j}"
        for v in variables
        for i in range(layout.n_sections)
        for j in range(layout.order + 1)
    ]


@dataclass(frozen=True)
class Dimensionality:
    coefficients: int  # per variable
    samples: int  # per variable on the sampled grid
    step: float  # s

    @property
    def reduction(self) -> float:
        """Fraction of numbers saved by the embedding."""
        return 1.0 - self.coefficients / self.samples

    def __str__(self) -> str:
        return (
            f"{self.coefficients} coefficients instead of {self.samples} samples per variable "
            f"({100 * self.reduction:.2f} % fewer) at a {self.step * 1000:g} ms step"
        )


def dimensionality(layout: SplineLayout, step: float) -> Dimensionality:
    """How many numbers the embedding saves against sampling the horizon every step s."""
    return Dimensionality(layout.n_coef, layout.n_samples(step), float(step))
