"""The dashboard's pure figure functions, without a browser.

Inputs are small arrays made here (the spline and hull ones come from the real
core functions), and the assertions read back what a person would see.
"""

import numpy as np
import plotly.graph_objects as go
import pytest
from exampc.dashboard import figures
from exampc.dashboard.figures import look

from exampc.hull import envelope, region_times
from exampc.spline import SplineLayout, decode

UNVALIDATED = look.figure  # what the dashboard sends, before the fixture below


def test_what_the_browser_gets_is_what_plotly_would_validate(monkeypatch):
    """Unvalidated figures send what validation would have made of them: no name only
    plotly.py knows (a reversed colorscale, say) reaches plotly.js."""
    import json

    monkeypatch.setattr(look, "figure", UNVALIDATED)  # as the dashboard builds them
    rng = np.random.default_rng(3)
    X = rng.normal(size=(50, 3))
    built = [
        figures.shap_beeswarm(["input_a", "input_b", "input_c"], X, X, output="cost"),
        figures.shap_dependence("input_a", X[:, 0], X[:, 1], output="cost", color=X[:, 2]),
        figures.approximation_comparison({"net-mse": {"violating": 1, "instances": 9}}),
    ]
    grid = X[:6, 0].reshape(2, 3)
    axes = {"a": [0.0, 1.0], "b": [0.0, 1.0, 2.0]}
    built.append(figures.operating_region(axes, grid, grid > 0, kpi="cost", budget=0.5))
    t = np.linspace(0.0, 1.0, 5)
    built += [
        figures.kpi_timeseries(t, t, t + 0.1, kpi="cost", budget=0.5, in_domain=t < 0.5,
                               lookahead_t=t + 1, lookahead=t, instance_ids=np.arange(5)),
        figures.shap_waterfall(["input_a", "input_b"], [0.1, -0.2], 1.0, [3.0, 4.0], output="c"),
        figures.pareto_front([1, 3], [0.1, 0.01], kpi="cost", chosen=1),
        figures.vehicle_on_path({"x": [0, 1], "y": [0, 0]}, (0.0, 0.0, 0.1),
                                obstacles=[{"x": 1, "y": 1, "r": 0.5}]),
        figures.ol_trajectories(t, ["vx"], {"NMPC": t[None]}, bounds={"vx": (0.0, 1.0)}),
        figures.message_figure("nothing"),
    ]  # fmt: skip
    for fig in built:
        sent = json.loads(fig.to_json())
        assert sent == json.loads(go.Figure(fig.to_plotly_json()).to_json())


@pytest.fixture(autouse=True)
def validated(monkeypatch):
    """Every figure built here is validated by plotly: the dashboard skips it for speed, so
    a misspelt property would otherwise reach the browser unseen."""

    def checked(data=None, layout=None):
        return go.Figure(data=data, layout=layout)  # raises on an unknown property

    monkeypatch.setattr(look, "figure", checked)


def test_figures_are_checked_here():
    with pytest.raises(ValueError, match="colour"):
        look.base("t", colour="red")


def _trace(fig, name):
    found = [tr for tr in fig.data if tr.name == name]
    assert found, f"no trace {name!r}; traces are {[tr.name for tr in fig.data]}"
    return found[0]


def test_kpi_timeseries_flags_peaks_out_of_domain_and_budget():
    t = np.arange(10) * 0.1
    measured = np.linspace(0.01, 0.02, 10)
    forecast = np.array([0.01, 0.012, 0.031, 0.011, 0.013, 0.04, 0.012, 0.01, 0.01, 0.011])
    in_domain = np.ones(10, dtype=bool)
    in_domain[[3, 7]] = False
    fig = figures.kpi_timeseries(
        t,
        measured,
        forecast,
        kpi="solve time",
        unit="ms",
        scale=1000.0,
        budget=0.03,
        in_domain=in_domain,
        lookahead_t=[1.1, 1.5, 2.0],
        lookahead=[0.02, 0.035, 0.01],
        instance_ids=np.arange(100, 110),
    )
    np.testing.assert_allclose(_trace(fig, "measured").y, measured * 1000)
    np.testing.assert_allclose(_trace(fig, "forecast (before the solve)").y, forecast * 1000)
    peaks = _trace(fig, "predicted peak")
    np.testing.assert_allclose(peaks.x, [0.2, 0.5])
    assert list(peaks.customdata) == [102, 105]
    np.testing.assert_allclose(_trace(fig, "outside training domain").x, [0.3, 0.7])
    np.testing.assert_allclose(_trace(fig, "peak ahead").x, [1.5])
    assert list(_trace(fig, "measured").customdata) == list(range(100, 110))
    lines = [s for s in fig.layout.shapes if s.type == "line"]
    assert [s.y0 for s in lines] == [pytest.approx(30.0)]


def test_kpi_timeseries_without_forecasts_draws_only_the_measurement():
    fig = figures.kpi_timeseries([0.0, 0.1], [1.0, 2.0], kpi="cost")
    assert [tr.name for tr in fig.data] == ["measured"]
    assert not fig.layout.shapes


def test_predicted_peaks_need_a_budget():
    assert not figures.predicted_peaks([1.0, 5.0], None).any()
    assert list(figures.predicted_peaks([1.0, 5.0], 2.0)) == [False, True]


def test_ol_trajectories_shade_each_hull_region_around_the_decoded_plan():
    layout = SplineLayout(horizon=3.0, sections=3, order=4, regions=2)
    rng = np.random.default_rng(0)
    coefs = rng.normal(size=(2, 3, 5))  # two variables
    t = np.linspace(0, 3.0, 61)
    plan = decode(layout, coefs, t)
    lo, hi = envelope(layout, coefs)
    fig = figures.ol_trajectories(
        t,
        ["vx", "delta"],
        {"NMPC": plan, "forest": plan + 0.1},
        region_t=region_times(layout),
        envelopes={"NMPC": (lo, hi)},
        bounds={"delta": (-0.5, 0.5), "vx": (0.0, np.inf)},
    )
    hulls = [tr for tr in fig.data if tr.name == "NMPC hull"]
    assert len(hulls) == 2  # one band per variable, only the NMPC's given
    # each variable's band: 3 sections x 2 regions rectangles, each 5 points + a gap
    band_y = np.array([v for v in hulls[1].y if v is not None], dtype=float).reshape(6, 5)
    np.testing.assert_allclose(band_y.min(axis=1), lo[1].ravel())
    np.testing.assert_allclose(band_y.max(axis=1), hi[1].ravel())
    # the hull encloses the decoded plan on every region (the property the shading shows)
    times = region_times(layout).reshape(-1, 2)
    for (t0, t1), a, b in zip(times, lo[1].ravel(), hi[1].ravel(), strict=True):
        inside = (t >= t0) & (t <= t1)
        assert np.all(plan[1, inside] >= a - 1e-9) and np.all(plan[1, inside] <= b + 1e-9)
    bound_traces = [tr for tr in fig.data if tr.name == "bound"]
    assert [tr.xaxis for tr in bound_traces] == ["x", "x2"]  # one trace a panel
    bound_lines = sorted(y for tr in bound_traces for y in tr.y if y is not None)
    assert bound_lines == [-0.5, -0.5, 0.0, 0.0, 0.5, 0.5]  # infinite bounds are not drawn
    plans = [tr for tr in fig.data if tr.name in ("NMPC", "forest")]
    assert len(plans) == 4


def test_waterfall_starts_at_the_base_value_and_adds_up_to_the_prediction():
    shap_values = np.array([0.5, -0.2, 0.05, 0.01, -0.3])
    names = [f"input_f{i}" for i in range(5)]
    fig = figures.shap_waterfall(
        names, shap_values, 1.0, np.arange(5.0), output="cost", max_display=3
    )
    wf = fig.data[0]
    assert wf.base == 1.0
    labels = list(wf.y)  # drawn top-down: the y axis is reversed
    assert fig.layout.yaxis.autorange == "reversed"
    assert labels[0].startswith("f0 =") and labels[1].startswith("f4 =")
    assert labels[3] == "2 other features" and labels[-1] == "prediction"
    deltas = list(wf.x)
    assert deltas[3] == pytest.approx(0.06)
    assert sum(deltas[:-1]) == pytest.approx(deltas[-1])  # the total bar spans all effects
    assert wf.base + deltas[-1] == pytest.approx(1.0 + shap_values.sum())
    # every bar and the value written beside it lie inside the plot, clear of the labels
    ends = 1.0 + np.cumsum([0.0, *deltas[:-1]])
    low, high = fig.layout.xaxis.range
    assert low < ends.min() - 0.2 * np.ptp(ends) and high > ends.max() + 0.2 * np.ptp(ends)
    assert [s.x0 for s in fig.layout.shapes] == [1.0]  # the base value is marked


def test_beeswarm_orders_features_by_mean_absolute_shap():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(200, 3))
    S = X * np.array([0.1, 2.0, 0.5])
    fig = figures.shap_beeswarm(
        ["input_a", "input_b", "input_c"], S, X, output="cost", max_points=600
    )
    assert list(fig.layout.yaxis.ticktext) == ["a", "c", "b"]  # bottom to top
    pts = fig.data[0]
    assert len(pts.x) == 600
    assert "blue low, red high" in fig.layout.title.subtitle.text  # the colour key
    # points of a feature stay on its row (jitter below half a row)
    row_of_b = np.asarray(pts.y)[400:]
    assert np.all(np.abs(row_of_b - 2) < 0.5)
    # color follows the feature value within each row
    colors = np.asarray(pts.marker.color)[400:]
    assert np.corrcoef(colors, X[:, 1])[0, 1] > 0.99
    # a point's hover shows its feature value (numbers, not a string a point)
    np.testing.assert_allclose(np.asarray(pts.customdata)[400:], X[:, 1], rtol=1e-6)
    assert pts.text is None and "%{customdata" in pts.hovertemplate


def test_a_large_beeswarm_draws_a_subset_but_ranks_on_every_instance():
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, size=(1000, 3))
    S = X * np.array([0.1, 2.0, 0.5])
    S[:10, 0] = 1000.0  # only the first instances make input_a the most important
    fig = figures.shap_beeswarm(["input_a", "input_b", "input_c"], S, X, output="cost",
                                max_points=300)  # fmt: skip
    assert list(fig.layout.yaxis.ticktext)[-1] == "a"  # ranked over all 1000
    assert len(fig.data[0].x) == 300  # 100 instances x 3 rows drawn
    assert "100 of 1000 instances drawn" in fig.layout.title.text


def test_dependence_plots_shap_against_value_with_color():
    fig = figures.shap_dependence(
        "input_vx", [1, 2, 3], [0.1, 0.2, 0.3], output="cost", color=[3, 2, 1], color_name="w"
    )
    assert list(fig.data[0].x) == [1, 2, 3]
    assert list(fig.data[0].marker.color) == [3, 2, 1]
    assert fig.layout.title.subtitle.text == "colour: w, blue 1 to red 3"  # the colour key


def test_a_large_dependence_plot_draws_evenly_spaced_instances():
    x = np.arange(1000.0)
    fig = figures.shap_dependence(
        "input_vx", x, 0.1 * x, output="cost", color=-x, color_name="w", max_points=250
    )
    drawn = fig.data[0]
    assert len(drawn.x) == 250 and drawn.x[0] == 0.0 and drawn.x[-1] == 999.0
    np.testing.assert_allclose(drawn.y, 0.1 * np.asarray(drawn.x), rtol=1e-6)
    np.testing.assert_allclose(drawn.marker.color, -np.asarray(drawn.x))  # colors follow
    assert "250 of 1000 instances drawn" in fig.layout.title.text


def test_pareto_front_marks_the_chosen_formula_and_uses_log_loss():
    fig = figures.pareto_front([5, 1, 3], [0.01, 1.0, 0.1], kpi="solve_time", chosen=2)
    np.testing.assert_allclose(fig.data[0].x, [1, 3, 5])
    assert list(_trace(fig, "chosen").x) == [3]
    assert fig.layout.yaxis.type == "log"


def test_operating_region_in_two_features_transposes_the_grid_for_the_heatmap():
    a = np.linspace(0, 1, 4)
    b = np.linspace(0, 2, 3)
    kpi = a[:, None] + b[None, :]
    fig = figures.operating_region(
        {"input_vx": a, "input_w": b}, kpi, kpi <= 1.5, kpi="solve_time", budget=1.5
    )
    heat = fig.data[0]
    assert np.asarray(heat.z).shape == (3, 4)
    assert np.asarray(heat.z)[2, 3] == pytest.approx(a[3] + b[2])
    assert fig.layout.xaxis.title.text == "vx"


def test_operating_region_in_one_feature_marks_points_within_budget():
    x = np.linspace(0, 1, 11)
    fig = figures.operating_region({"input_vx": x}, x**2, x**2 <= 0.25, kpi="cost", budget=0.25)
    np.testing.assert_allclose(_trace(fig, "within budget").x, x[:6])


def test_vehicle_outline_is_rotated_to_its_heading_on_the_track():
    track = {
        "x": [0, 10, 10, 0],
        "y": [0, 0, 10, 10],
        "left_x": [1, 9],
        "left_y": [1, 1],
        "right_x": [-1, 11],
        "right_y": [-1, -1],
    }
    fig = figures.vehicle_on_path(
        track, (5.0, 2.0, np.pi / 2), trace_x=[0, 5], trace_y=[0, 2], obstacles=[{"x": 3, "y": 3}]
    )
    car = _trace(fig, "vehicle")
    # heading north: the car's long side (4.5 m) lies along y
    assert np.ptp(car.x) == pytest.approx(1.9) and np.ptp(car.y) == pytest.approx(4.5)
    assert np.mean(car.x[:4]) == pytest.approx(5.0)
    assert [tr.name for tr in fig.data].count("track edge") == 2
    assert len(fig.layout.shapes) == 1


def test_approximation_comparison_shows_counts_of_total():
    fig = figures.approximation_comparison(
        {
            "net-mse": {"violating": 80, "instances": 400, "coef_mse": 0.01},
            "net-resafe": {"violating": 6, "instances": 400, "coef_mse": 0.011},
        }
    )
    assert list(fig.data[0].text) == ["80 of 400", "6 of 400"]
    assert list(fig.data[1].x) == ["net-mse", "net-resafe"]
    assert (fig.data[0].xaxis, fig.data[1].xaxis) == ("x", "x2")  # a panel each
    assert fig.layout.yaxis.range[0] == 0 and fig.layout.yaxis.range[1] > 80  # room for text
    assert fig.layout.xaxis2.type == "category"


def test_message_figure_says_why_it_is_empty():
    fig = figures.message_figure("the API at http://x is down")
    assert fig.layout.annotations[0].text == "the API at http://x is down"
    assert not fig.data
