"""Regional convex hulls (RESAFE/COL): continuous-time bounds from coefficients.

Each section's normalized time [-1, 1] is split into K regions. On region k the
Legendre series is re-expressed in the Bernstein basis of that region; its
Bernstein coefficients, the hull points P^k = C^k alpha, enclose the polynomial
on the region (convex-hull property) and the first and last are its end values.
So box bounds on the hull points guarantee the bounds for every t, no sampling.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.polynomial import Polynomial
from numpy.polynomial import legendre as npleg
from scipy.special import comb

from exampc.spline import LayoutError, SplineLayout, check_coefs, decode


def hull_matrix(order: int, a: float, b: float) -> np.ndarray:
    """C with P = C @ alpha: Legendre on [-1, 1] -> Bernstein on region [a, b].

    Shape (M + 1, M + 1); row i is the i-th Bernstein coefficient (hull point).
    """
    m = order
    # Monomial coefficients in u in [0, 1], tau = a + (b - a) u, of each L_j.
    to_u = np.zeros((m + 1, m + 1))
    tau_of_u = Polynomial([a, b - a])
    for j in range(m + 1):
        mono = Polynomial(npleg.leg2poly(np.eye(m + 1)[j]))(tau_of_u).coef
        to_u[: len(mono), j] = mono
    # Monomial -> Bernstein: b_i = sum_{r <= i} C(i, r) / C(m, r) c_r.
    i, r = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
    to_bern = np.where(r <= i, comb(i, r) / comb(m, r), 0.0)
    return to_bern @ to_u


@lru_cache(maxsize=64)
def _hull_matrices(order: int, region_breaks: tuple[float, ...]) -> np.ndarray:
    mats = [hull_matrix(order, a, b) for a, b in itertools.pairwise(region_breaks)]
    out = np.stack(mats)
    out.setflags(write=False)
    return out


def hull_matrices(layout: SplineLayout) -> np.ndarray:
    """The constant matrices C^k of every region, shape (K, M + 1, M + 1)."""
    return _hull_matrices(layout.order, layout.region_breaks)


def hull_points(layout: SplineLayout, coefs: np.ndarray) -> np.ndarray:
    """Hull points P^k = C^k alpha: shape (..., sections, K, M + 1)."""
    coefs = check_coefs(layout, coefs)
    c = hull_matrices(layout)
    k, m1, _ = c.shape
    flat = coefs.reshape(-1, m1) @ c.reshape(k * m1, m1).T
    return flat.reshape(*coefs.shape[:-1], k, m1)


def envelope(layout: SplineLayout, coefs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-region lower and upper envelopes, each of shape (..., sections, K)."""
    p = hull_points(layout, coefs)
    return p.min(axis=-1), p.max(axis=-1)


def region_times(layout: SplineLayout) -> np.ndarray:
    """Start and end (s) of every hull region, shape (sections, K, 2)."""
    edges = layout.section_times
    r = np.asarray(layout.region_breaks)
    lo, hi = edges[:-1, None], edges[1:, None]
    t = lo + (r[None, :] + 1.0) * 0.5 * (hi - lo)
    return np.stack([t[:, :-1], t[:, 1:]], axis=-1)


def _bounds(lower, upper, n_vars: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.broadcast_to(np.asarray(lower, dtype=float), (n_vars,))
    hi = np.broadcast_to(np.asarray(upper, dtype=float), (n_vars,))
    if np.any(lo > hi):
        bad = int(np.argmax(lo > hi))
        raise LayoutError(f"bound of variable {bad}: lower {lo[bad]} exceeds upper {hi[bad]}")
    return lo, hi


def certify(layout: SplineLayout, coefs: np.ndarray, lower, upper) -> np.ndarray:
    """True where lower <= x(t) <= upper holds for every t in the horizon, proven by the hulls.

    coefs: (..., variables, sections, M + 1); lower, upper: per variable (may be +-inf).
    Returns shape (..., variables). False means "not proven", not "violated".
    """
    lo_env, hi_env = envelope(layout, coefs)
    lo, hi = _bounds(lower, upper, lo_env.shape[-3])
    ok = (lo_env >= lo[:, None, None]) & (hi_env <= hi[:, None, None])
    return ok.all(axis=(-2, -1))


def resafe_penalty(
    layout: SplineLayout, coefs: np.ndarray, lower, upper, eps_tol: float = 0.0
) -> np.ndarray:
    """L_RESAFE = sum_k max(0, g(P^k) - eps_tol) for box bounds, per trajectory set.

    g stacks the upper (max P^k - upper) and lower (lower - min P^k) exceedance of
    every region; the sum runs over variables, sections and regions. Shape (...).
    """
    lo_env, hi_env = envelope(layout, coefs)
    lo, hi = _bounds(lower, upper, lo_env.shape[-3])
    over = np.maximum(0.0, hi_env - hi[:, None, None] - eps_tol)
    under = np.maximum(0.0, lo[:, None, None] - lo_env - eps_tol)
    return (over + under).sum(axis=(-3, -2, -1))


@dataclass(frozen=True)
class Violation:
    """Bound violations found on dense samples: the ground truth for the hulls."""

    violated: np.ndarray  # (..., variables) bool: some sample leaves the bounds
    magnitude: np.ndarray  # (..., variables) largest exceedance, in the variable's units
    count: int  # trajectory sets (leading index) with any violated variable


def dense_violation(
    layout: SplineLayout,
    coefs: np.ndarray,
    lower,
    upper,
    samples_per_section: int = 200,
    atol: float = 1e-9,
) -> Violation:
    """Check bounds on dense samples of coefs (..., variables, sections, M + 1)."""
    coefs = check_coefs(layout, coefs)
    n_vars = coefs.shape[-3]
    lo, hi = _bounds(lower, upper, n_vars)
    t = np.linspace(0.0, layout.horizon, samples_per_section * layout.n_sections + 1)
    x = decode(layout, coefs, t)
    excess = np.maximum(x - hi[:, None], lo[:, None] - x).max(axis=-1)
    magnitude = np.maximum(excess, 0.0)
    violated = magnitude > atol
    count = int(violated.reshape(-1, n_vars).any(axis=1).sum()) if violated.size else 0
    return Violation(violated=violated, magnitude=magnitude, count=count)
