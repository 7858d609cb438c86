"""Legendre splines: decode, fit and layout, checked against numpy and identities."""

import itertools

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from exampc.spline import (
    LayoutError,
    SplineLayout,
    coef_names,
    continuity_matrix,
    decode,
    dimensionality,
    fit,
    shift_operator,
)

RNG = np.random.default_rng(20261214)


def test_single_section_matches_numpy_legval_and_legder():
    layout = SplineLayout(horizon=2.0, sections=1, order=6)
    coefs = RNG.normal(size=(50, 1, 7))
    t = np.linspace(0, 2.0, 101)
    tau = t - 1.0  # horizon 2 s: tau = 2 t / T - 1
    for d in range(3):
        got = decode(layout, coefs, t, derivative=d)
        want = np.stack([npleg.legval(tau, npleg.legder(c[0], d)) for c in coefs])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("sections", [3, (-1.0, -0.5, 0.2, 1.0)])
def test_each_section_matches_numpy_on_its_local_time(sections):
    layout = SplineLayout(horizon=7.0, sections=sections, order=4)
    coefs = RNG.normal(size=(20, 2, 3, 5))
    edges = layout.section_times
    for i in range(3):
        t = np.linspace(edges[i], edges[i + 1], 17)[:-1]
        tau = 2 * (t - edges[i]) / (edges[i + 1] - edges[i]) - 1
        got = decode(layout, coefs, t)
        want = npleg.legval(tau, np.moveaxis(coefs[:, :, i, :], -1, 0))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        # d/dt = d/dtau * 2 / h
        h = edges[i + 1] - edges[i]
        dwant = npleg.legval(tau, npleg.legder(np.moveaxis(coefs[:, :, i, :], -1, 0))) * 2 / h
        np.testing.assert_allclose(decode(layout, coefs, t, 1), dwant, rtol=1e-10, atol=1e-10)


def test_decode_keeps_leading_batch_shape():
    layout = SplineLayout(horizon=3.0, sections=2, order=3)
    coefs = RNG.normal(size=(4, 5, 6, 2, 4))
    assert decode(layout, coefs, np.linspace(0, 3, 9)).shape == (4, 5, 6, 9)


def test_fit_of_exact_spline_samples_returns_its_coefficients():
    layout = SplineLayout(horizon=7.0, sections=3, order=4)
    coefs = RNG.normal(size=(200, 3, 3, 5))
    t = np.sort(RNG.uniform(0, 7, size=120))  # any grid, not only the uniform one
    result = fit(layout, t, decode(layout, coefs, t), continuity=None)
    np.testing.assert_allclose(result.coefs, coefs, atol=1e-9)
    assert result.residual.shape == (200, 3)
    assert result.residual.max() < 1e-10


def test_fit_of_continuous_spline_with_continuity_is_exact():
    layout = SplineLayout(horizon=7.0, sections=3, order=4)
    # A C0 spline: build coefficients in the null space of the continuity rows.
    e = continuity_matrix(layout, 0)
    null = np.linalg.svd(e)[2][e.shape[0] :].T
    coefs = (RNG.normal(size=(100, null.shape[1])) @ null.T).reshape(100, 3, 5)
    t = layout.grid(0.02)
    result = fit(layout, t, decode(layout, coefs, t), continuity=0)
    np.testing.assert_allclose(result.coefs, coefs, atol=1e-9)


@pytest.mark.parametrize("continuity", [0, 1])
def test_fit_with_continuity_joins_sections_exactly(continuity):
    layout = SplineLayout(horizon=7.0, sections=3, order=4)
    t = layout.grid(0.02)
    noisy = np.sin(1.3 * t)[None] + 0.05 * RNG.normal(size=(30, t.size))
    coefs = fit(layout, t, noisy, continuity=continuity).coefs
    for d in range(continuity + 1):
        for edge in layout.section_times[1:-1]:
            left = decode(layout, coefs, np.array([edge - 1e-12]), d)
            right = decode(layout, coefs, np.array([edge + 1e-12]), d)
            np.testing.assert_allclose(left, right, atol=1e-8)
    free = fit(layout, t, noisy, continuity=None).coefs
    edge = layout.section_times[1]
    gap = decode(layout, free, np.array([edge - 1e-12])) - decode(layout, free, [edge + 1e-12])
    assert np.abs(gap).max() > 1e-6  # without the constraint, noise leaves jumps


def test_fit_of_smooth_function_reaches_stated_accuracy():
    # A 7 s speed-like profile on 3 sections of order 4: RMS error below 2 % of its range.
    layout = SplineLayout(horizon=7.0, sections=3, order=4)
    t = layout.grid(0.02)
    x = 20 + 8 * np.tanh(t - 1.5) - 12 * np.exp(-((t - 5.0) ** 2) / 0.8)
    result = fit(layout, t, x, continuity=1)
    assert result.residual < 0.02 * np.ptp(x)
    # sin(t) to 2e-3 at order 4, and spectrally better as the order grows: 2e-5 at order 6
    assert fit(layout, t, np.sin(t), continuity=1).residual < 2e-3
    sixth = SplineLayout(horizon=7.0, sections=3, order=6)
    assert fit(sixth, t, np.sin(t), continuity=1).residual < 2e-5


def test_fit_rejects_too_few_samples_in_a_section():
    layout = SplineLayout(horizon=7.0, sections=3, order=4)
    t = np.concatenate([np.linspace(0, 2, 10), [3.0, 4.0], np.linspace(5, 7, 10)])
    with pytest.raises(LayoutError, match="section 1 holds 2 samples"):
        fit(layout, t, np.zeros(t.size))


def test_dimensionality_report_of_the_paper_layout():
    report = dimensionality(SplineLayout(horizon=7, sections=3, order=4), step=0.02)
    assert (report.coefficients, report.samples) == (15, 350)
    assert round(100 * report.reduction, 2) == 95.71
    assert "15 coefficients instead of 350 samples per variable (95.71 % fewer)" in str(report)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"horizon": -1.0}, "horizon must be a positive"),
        ({"horizon": 7.0, "sections": 0}, "sections must be at least 1"),
        ({"horizon": 7.0, "sections": (-1.0, 0.5, 0.2, 1.0)}, "strictly increasing"),
        ({"horizon": 7.0, "regions": (0.0, 1.0)}, "start at -1 and end at 1"),
        ({"horizon": 7.0, "order": 2.5}, "order must be a whole number"),
    ],
)
def test_bad_layouts_are_refused_with_a_clear_message(kwargs, message):
    with pytest.raises(LayoutError, match=message):
        SplineLayout(**kwargs)


def test_layout_round_trips_through_metadata_and_names_coefficients():
    layout = SplineLayout(horizon=4.0, sections=(-1.0, -0.2, 1.0), order=3, regions=3)
    assert SplineLayout.from_dict(layout.to_dict()) == layout
    names = coef_names(layout, ["vx", "delta"])
    assert len(names) == 2 * layout.n_coef
    assert names[:2] == ["coef_vx_0_0", "coef_vx_0_1"] and names[-1] == "coef_delta_1_3"


def test_times_outside_the_horizon_are_refused():
    layout = SplineLayout(horizon=7.0)
    with pytest.raises(LayoutError, match=r"times must lie in \[0, 7"):
        decode(layout, np.zeros((1, 3, 5)), np.array([7.5]))


def test_a_held_signal_is_fitted_exactly_in_continuous_time():
    from exampc.spline import fit_steps

    layout = SplineLayout(horizon=1.0, sections=2, order=3)
    edges = np.linspace(0.0, 1.0, 11)
    held = np.random.default_rng(4).normal(size=(3, 10))
    exact = fit_steps(layout, edges, held)
    # the same least squares on a dense grid of the step function converges to it
    t = (np.arange(100_000) + 0.5) / 100_000
    dense = fit(layout, t, held[:, np.minimum((t * 10).astype(int), 9)])
    np.testing.assert_allclose(exact.coefs, dense.coefs, atol=1e-4)
    np.testing.assert_allclose(exact.residual, dense.residual, rtol=1e-3)
    joints = layout.section_times[1:-1]
    np.testing.assert_allclose(
        decode(layout, exact.coefs, joints - 1e-12), decode(layout, exact.coefs, joints + 1e-12)
    )
    # a value held all along is a polynomial: fitted without error
    constant = fit_steps(layout, edges, np.full(10, 2.5))
    np.testing.assert_allclose(decode(layout, constant.coefs, t[::997]), 2.5)
    assert constant.residual < 1e-12


def test_held_values_must_cover_the_horizon():
    from exampc.spline import fit_steps

    layout = SplineLayout(horizon=1.0, sections=2, order=3)
    with pytest.raises(LayoutError, match=r"cover \[0, 1\] s"):
        fit_steps(layout, np.linspace(0.0, 0.9, 10), np.ones(9))


def test_the_supported_layout_leaves_a_sample_to_spare_per_section():
    from exampc.spline import samples_per_section, supported_layout

    ten = np.arange(10) * 0.1  # 0 ... 0.9 s of a 1 s horizon
    chosen = supported_layout(1.0, [ten])
    assert (chosen.sections, chosen.order) == (2, 3)
    assert samples_per_section(chosen, ten).min() >= chosen.order + 2
    long = np.arange(350) * 0.02  # the paper's 7 s at 20 ms: the default fits
    assert (supported_layout(7.0, [long]).sections, supported_layout(7.0, [long]).order) == (3, 4)
    assert supported_layout(1.0, [ten], sections=1).order == 4  # a given part is kept
    assert supported_layout(1.0, [np.array([0.0])]).n_coef == 1  # one sample: a constant


def test_the_carried_shift_moves_each_section_s_own_polynomial():
    """A plan whose sections are one polynomial is moved exactly, past the horizon too;
    a collocated plan's rate jumps at the joints stay there instead of being spread over
    the sections, as fitting the plan across its joints does."""
    layout = SplineLayout(horizon=7.0, sections=(-1.0, -0.8, -0.3, 1.0), order=4)
    dt, t = 0.02, np.linspace(0.0, 7.0, 400)
    poly = np.polynomial.Polynomial([0.3, -1.2, 0.5, 0.08, -0.01])
    coefs = fit(layout, t, poly(t), continuity=0).coefs
    carried = coefs.ravel() @ shift_operator(layout, dt).T
    np.testing.assert_allclose(decode(layout, carried.reshape(coefs.shape), t), poly(t + dt),
                               atol=1e-9)  # fmt: skip
    # Sections of their own polynomials, joined in value, not in rate.
    m1, edges = layout.order + 1, layout.section_times
    rng = np.random.default_rng(0)
    pieces = [np.polynomial.Polynomial(rng.normal(0, 1, m1)) for _ in range(layout.n_sections)]
    for i in range(1, layout.n_sections):  # C0 at the joint
        pieces[i] = pieces[i] + (pieces[i - 1](edges[i]) - pieces[i](edges[i]))
    sec, _ = layout.locate(t)
    values = np.choose(sec, [p(t) for p in pieces])
    coefs = fit(layout, t, values, continuity=0).coefs
    inner = np.concatenate(
        [np.linspace(a + 0.1, b - 0.1, 30) for a, b in itertools.pairwise(edges)]
    )
    want = np.choose(layout.locate(inner)[0], [p.deriv()(inner + dt) for p in pieces])
    errors = {}
    for carry in (True, False):
        moved = (coefs.ravel() @ shift_operator(layout, dt, carry=carry).T).reshape(coefs.shape)
        errors[carry] = np.max(np.abs(decode(layout, moved, inner, derivative=1) - want))
    jump = max(abs(pieces[i].deriv()(edges[i]) - pieces[i - 1].deriv()(edges[i]))
               for i in range(1, layout.n_sections))  # fmt: skip
    # carried: the joints' value mismatch (a rate jump times dt) spread by the C0 fit (6 %)
    assert errors[True] < 0.1 * jump and errors[False] > 0.5 * jump, (errors, jump)
