"""Regional convex hulls: the continuous-time guarantee, checked on dense samples."""

import itertools

import numpy as np
import pytest

from exampc.hull import (
    certify,
    dense_violation,
    envelope,
    hull_matrices,
    hull_points,
    region_times,
    resafe_penalty,
)
from exampc.spline import SplineLayout, decode

RNG = np.random.default_rng(7)
CASES = [(2, 1), (3, 2), (4, 2), (4, 4), (6, 3), (8, (-1.0, -0.8, 0.0, 0.3, 1.0))]


def _dense(layout, coefs, per_region=60):
    """Dense samples of every region: times (S, K, n) and values (..., S, K, n)."""
    spans = region_times(layout)
    frac = np.linspace(0.0, 1.0 - 1e-12, per_region)  # a section end belongs to the next
    t = spans[..., :1] + frac * (spans[..., 1:] - spans[..., :1])
    x = decode(layout, coefs, t.ravel()).reshape(*coefs.shape[:-2], *t.shape)
    return t, x


@pytest.mark.parametrize(("order", "regions"), CASES)
def test_dense_samples_never_leave_the_hull_envelope(order, regions):
    layout = SplineLayout(horizon=7.0, sections=3, order=order, regions=regions)
    coefs = RNG.normal(size=(3000, 3, order + 1)) / (1 + np.arange(order + 1))
    lo, hi = envelope(layout, coefs)
    _, x = _dense(layout, coefs)
    assert (x <= hi[..., None] + 1e-12).all()
    assert (x >= lo[..., None] - 1e-12).all()


@pytest.mark.parametrize(("order", "regions"), CASES)
def test_end_points_are_the_first_and_last_hull_points(order, regions):
    layout = SplineLayout(horizon=7.0, sections=3, order=order, regions=regions)
    coefs = RNG.normal(size=(2000, 3, order + 1))
    p = hull_points(layout, coefs)
    spans = region_times(layout)
    start = decode(layout, coefs, spans[..., 0].ravel()).reshape(p.shape[:-1])
    # the end of the last region of the last section is the horizon end: same section
    end_t = np.minimum(spans[..., 1], np.nextafter(spans[..., 1], -np.inf)).ravel()
    end = decode(layout, coefs, end_t).reshape(p.shape[:-1])
    np.testing.assert_allclose(p[..., 0], start, atol=1e-10)
    np.testing.assert_allclose(p[..., -1], end, atol=1e-9)


def test_hull_of_a_constant_is_the_constant():
    # partition of unity: alpha = (c, 0, ..., 0) maps to hull points all equal to c
    layout = SplineLayout(horizon=1.0, sections=2, order=5, regions=3)
    for c in hull_matrices(layout):
        np.testing.assert_allclose(c[:, 0], 1.0, atol=1e-13)
    level = RNG.normal(size=(40, layout.n_sections))
    coefs = np.zeros((*level.shape, layout.order + 1))
    coefs[..., 0] = level
    points = hull_points(layout, coefs)  # (40, sections, regions, M + 1)
    assert points.shape == (*level.shape, layout.regions, layout.order + 1)
    np.testing.assert_allclose(
        points, np.broadcast_to(level[..., None, None], points.shape), atol=1e-12
    )


@pytest.mark.parametrize("order", [3, 4, 6])
def test_envelope_tightens_as_regions_grow(order):
    coefs = RNG.normal(size=(2000, 3, order + 1))
    widths = []
    prev = None
    for k in (1, 2, 4, 8):
        layout = SplineLayout(horizon=7.0, sections=3, order=order, regions=k)
        lo, hi = envelope(layout, coefs)
        if prev is not None:
            # each region is half of a region of the coarser split: its hull lies inside
            plo, phi = (np.repeat(b, 2, axis=-1) for b in prev)
            assert (hi <= phi + 1e-12).all() and (lo >= plo - 1e-12).all()
        widths.append(((hi - lo).mean(axis=-1)).mean())
        prev = (lo, hi)
    assert all(b < a for a, b in itertools.pairwise(widths))
    # and it converges to the true range: the K = 8 envelope overshoots the dense range little
    layout = SplineLayout(horizon=7.0, sections=3, order=order, regions=8)
    _, x = _dense(layout, coefs)
    true_width = (x.max(axis=(-2, -1)) - x.min(axis=(-2, -1))).mean()
    lo, hi = envelope(layout, coefs)
    assert (hi.max(-1) - lo.min(-1)).mean() < 1.1 * true_width


@pytest.mark.parametrize(("order", "regions"), CASES)
def test_certificate_never_says_safe_for_a_violating_trajectory(order, regions):
    layout = SplineLayout(horizon=7.0, sections=3, order=order, regions=regions)
    # coefficients decay with the order, as those of smooth trajectories do
    decay = 1.0 / (1 + np.arange(order + 1)) ** 1.5
    coefs = RNG.normal(size=(4000, 2, 3, order + 1)) * decay * np.array([1.0, 0.3])[:, None, None]
    lower, upper = np.array([-1.5, -0.5]), np.array([1.5, 0.5])
    safe = certify(layout, coefs, lower, upper)
    found = dense_violation(layout, coefs, lower, upper, samples_per_section=400)
    assert not (safe & found.violated).any()
    # the test is not vacuous: some sets are proven safe, some violate
    assert safe.sum() > 100 and found.violated.sum() > 100
    # and the hulls are not too conservative: most truly safe sets are proven safe
    assert safe.sum() > 0.5 * (~found.violated).sum()


def test_resafe_penalty_is_zero_when_certified_and_measures_excess():
    layout = SplineLayout(horizon=7.0, sections=3, order=4, regions=2)
    coefs = np.zeros((2, 1, 3, 5))
    coefs[0, 0, :, 0] = 0.5  # inside [-1, 1]
    coefs[1, 0, :, 0] = 1.25  # 0.25 over the upper bound everywhere
    pen = resafe_penalty(layout, coefs, -1.0, 1.0)
    assert pen[0] == 0.0
    assert pen[1] == pytest.approx(3 * 2 * 0.25)  # sections * regions * excess
    assert resafe_penalty(layout, coefs, -1.0, 1.0, eps_tol=0.3)[1] == 0.0
    many = np.random.default_rng(3).normal(size=(500, 2, 3, 5)) * 0.2
    safe = certify(layout, many, -1.0, 1.0).all(axis=-1)
    pens = resafe_penalty(layout, many, -1.0, 1.0)
    assert pens.shape == (500,)
    np.testing.assert_array_equal(pens == 0.0, safe)  # zero penalty exactly when certified
    assert 100 < safe.sum() < 400


def test_dense_violation_counts_instances_and_magnitude():
    layout = SplineLayout(horizon=2.0, sections=1, order=2, regions=1)
    coefs = np.zeros((3, 2, 1, 3))
    coefs[1, 0, 0, 1] = 2.0  # x = 2 tau: reaches 2, 1 over the bound
    coefs[2, 1, 0, 0] = -1.5  # 0.5 under
    v = dense_violation(layout, coefs, [-1.0, -1.0], [1.0, 1.0])
    assert v.count == 2
    np.testing.assert_allclose(v.magnitude, [[0, 0], [1.0, 0], [0, 0.5]], atol=1e-12)


def test_infinite_bounds_are_unconstrained_and_crossed_bounds_refused():
    layout = SplineLayout(horizon=7.0)
    coefs = RNG.normal(size=(10, 2, 3, 5)) * 100
    assert certify(layout, coefs, [-np.inf, -np.inf], [np.inf, np.inf]).all()
    with pytest.raises(ValueError, match=r"lower 2\.0 exceeds upper 1\.0"):
        certify(layout, coefs, [0.0, 2.0], [1.0, 1.0])
