"""Arc-length paths: identities on circles and lines, Frenet round trips, wrapping."""

import numpy as np
import pytest

from exampc.path import Path, PathError, wrap_angle

R = 50.0


@pytest.fixture(scope="module")
def circle() -> Path:
    t = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    return Path.from_points(R * np.cos(t), R * np.sin(t), closed=True)


def test_circle_length_curvature_heading(circle):
    assert circle.closed
    assert circle.length == pytest.approx(2.0 * np.pi * R, rel=1e-5)
    s = np.linspace(0.0, circle.length, 777)
    np.testing.assert_allclose(circle.curvature(s), 1.0 / R, rtol=2e-3)  # 40 knots, 9 deg apart
    x, y = circle.position(s)
    np.testing.assert_allclose(np.hypot(x, y), R, rtol=1e-5)
    # Counter-clockwise: heading is the polar angle plus 90 degrees.
    expected = wrap_angle(np.arctan2(y, x) + np.pi / 2)
    np.testing.assert_allclose(wrap_angle(circle.heading(s) - expected), 0.0, atol=1e-4)


def test_parameter_is_arc_length(circle):
    s = np.linspace(0.0, circle.length, 2001)
    x, y = circle.position(s)
    chords = np.hypot(np.diff(x), np.diff(y))
    np.testing.assert_allclose(chords, np.diff(s), rtol=1e-4)


def test_closed_wrap(circle):
    s = np.array([-10.0, 3.0, 123.4])
    for k in (-2, 1, 3):
        np.testing.assert_allclose(
            np.column_stack(circle.position(s + k * circle.length)),
            np.column_stack(circle.position(s)),
            atol=1e-9,
        )
        np.testing.assert_allclose(circle.curvature(s + k * circle.length), circle.curvature(s))
    # Continuity across the seam: values just before and just after s = 0 agree.
    eps = 1e-6
    for f in (lambda s: np.column_stack(circle.position(s)), circle.curvature):
        np.testing.assert_allclose(f(np.array([-eps])), f(np.array([eps])), atol=1e-5)


def test_frenet_round_trip(circle):
    rng = np.random.default_rng(3)
    s = rng.uniform(0.0, circle.length, 500)
    w = rng.uniform(-0.8 * R, 0.8 * R, 500)
    psi = rng.uniform(-np.pi, np.pi, 500)
    x, y = circle.from_frenet(s, w)
    s2, w2, theta = circle.to_frenet(x, y, psi)
    ds = (s2 - s + circle.length / 2) % circle.length - circle.length / 2
    np.testing.assert_allclose(ds, 0.0, atol=1e-6)
    np.testing.assert_allclose(w2, w, atol=1e-6)
    # Left-positive: a point inside a counter-clockwise circle is left of travel.
    inside = np.hypot(x, y) < R
    assert np.all(w2[inside] > 0) and np.all(w2[~inside] < 0)
    np.testing.assert_allclose(wrap_angle(theta - (psi - circle.heading(s))), 0.0, atol=1e-5)
    # With a nearby guess the projection is the same.
    s3, w3, _ = circle.to_frenet(x, y, psi, s_guess=s + rng.uniform(-3.0, 3.0, 500))
    np.testing.assert_allclose((s3 - s2 + 1.0) % circle.length - 1.0, 0.0, atol=1e-6)
    np.testing.assert_allclose(w3, w2, atol=1e-6)


def test_open_line_and_clipping():
    path = Path.from_points([0.0, 10.0, 20.0, 30.0], [0.0, 0.0, 0.0, 0.0])
    assert not path.closed
    assert path.length == pytest.approx(30.0)
    np.testing.assert_allclose(path.curvature(np.linspace(0, 30, 31)), 0.0, atol=1e-12)
    x, _ = path.position([-5.0, 12.5, 40.0])
    np.testing.assert_allclose(x, [0.0, 12.5, 30.0], atol=1e-9)
    s, w, theta = path.to_frenet(np.array([7.0]), np.array([-2.0]), np.array([0.3]))
    np.testing.assert_allclose([s[0], w[0], theta[0]], [7.0, -2.0, 0.3], atol=1e-9)


def test_smoothing_reduces_noise_curvature():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 2.0 * np.pi, 200, endpoint=False)
    noisy = R + rng.normal(0.0, 0.05, t.size)
    rough = Path.from_points(noisy * np.cos(t), noisy * np.sin(t), closed=True)
    smooth = Path.from_points(noisy * np.cos(t), noisy * np.sin(t), closed=True, smoothing=0.05)
    s = np.linspace(0.0, smooth.length, 3000)
    assert np.ptp(smooth.curvature(s)) < 0.2 * np.ptp(rough.curvature(s))
    np.testing.assert_allclose(smooth.curvature(s), 1.0 / R, atol=2e-3)


def test_closed_accepts_repeated_first_point(circle):
    t = np.linspace(0.0, 2.0 * np.pi, 41)
    again = Path.from_points(R * np.cos(t), R * np.sin(t), closed=True)
    assert again.length == pytest.approx(circle.length, rel=1e-9)


@pytest.mark.parametrize(
    "x, y, closed, match",
    [
        ([0.0, 1.0, 2.0], [0.0, 1.0, 0.0], True, "at least 4"),
        ([0.0], [0.0], False, "at least 2"),
        ([0.0, 1.0, 1.0, 2.0], [0.0, 0.0, 0.0, 1.0], False, "points 1 and 2 coincide"),
        ([0.0, np.nan, 2.0], [0.0, 1.0, 0.0], False, "finite"),
    ],
)
def test_bad_points(x, y, closed, match):
    with pytest.raises(PathError, match=match):
        Path.from_points(x, y, closed=closed)
