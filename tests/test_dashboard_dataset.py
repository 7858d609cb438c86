"""The pages' choices follow the dataset and its models, not the vehicle demos: the
lookahead's times and the solve-time budgets (pure functions of the pages)."""

from __future__ import annotations

import itertools

import pytest


@pytest.fixture(scope="module")
def pages():
    """The page modules, importable once a Dash app exists (register_page needs one)."""
    from exampc.dashboard.app import create_app

    create_app("http://127.0.0.1:9/api/v1")
    from exampc.dashboard.pages import formulas, live

    return live, formulas


@pytest.mark.parametrize("horizon", [1.0, 4.0, 7.0, 0.35])
def test_the_lookahead_asks_for_times_within_the_plans_horizon(pages, horizon):
    live, _ = pages
    times = live.lookahead_times(horizon)
    assert len(times) == live.AHEAD_POINTS
    assert 0 < times[0] and times[-1] == pytest.approx(horizon)
    assert all(b > a for a, b in itertools.pairwise(times))  # what the API takes


def test_a_solve_time_budget_starts_at_the_control_period(pages):
    _, formulas = pages
    # the cart's 0.1 s period, above every solve: the range widens to hold it
    assert formulas.budget_slider("solve_time", [0.002, 0.004, 0.03], 0.1) == (0.002, 0.1, 0.1)
    assert formulas.budget_slider("solve_time", [0.01, 0.02, 0.08], 0.05) == (0.01, 0.05, 0.08)
    assert formulas.budget_slider("solve_time", [0.01, 0.02, 0.08], None) == (0.01, 0.02, 0.08)
    assert formulas.budget_slider("cost", [1.0, 2.0, 9.0], 0.05) == (1.0, 2.0, 9.0)  # a median


def test_the_approximate_nmpc_page_says_how_the_log_gave_its_plans(pages):
    from exampc.dashboard.pages import approx

    meta = {
        "ol_sampling": {
            "p": {"samples": 11, "held": False, "step": 0.1},
            "a": {"samples": 10, "held": True, "step": 0.1},
        },
        "fit_rms_max": {"p": 0.0006, "a": 0.244},
    }
    held, fit = approx.sampling_notes(meta)
    assert held.startswith("a: held over each interval in the log")
    assert fit == "Fit of the logged samples, RMS of the worst row: p 0.0006, a 0.244."
    assert approx.sampling_notes({"kind": "avp"}) == []  # plans given as coefficients


def test_the_approx_page_hands_a_warm_started_model_the_previous_plan_only():
    from exampc.dashboard.pages import approx

    instance = {"features": {"input_vx": 1.0}, "previous_plan": {"prev_plan_vx_0_0": 0.5}}
    warm = {"params": {"feature_names": ["input_vx", "prev_plan_vx_0_0"]}}
    plain = {"params": {"feature_names": ["input_vx"]}}
    assert approx._features_of(warm, instance) == {"input_vx": 1.0, "prev_plan_vx_0_0": 0.5}
    assert approx._features_of(plain, instance) == {"input_vx": 1.0}
    first = {**instance, "previous_plan": None}  # a run's first step: the model's mean
    assert approx._features_of(warm, first) == {"input_vx": 1.0}
