"""API: training jobs, models with metrics, predictions, forecasts, explanations, formulas."""

from __future__ import annotations

import numpy as np
import pytest
from exampc.backend.app import create_app
from exampc.store.db import open_store
from exampc.store.models import Model
from fastapi.testclient import TestClient
from fixtures_api import (
    AUTH,
    api_settings,
    log_file_fixture,  # noqa: F401
    train_via_api,
    trained_fixture,  # noqa: F401
    upload,
)
from test_api_datasets import assert_error

from exampc.hull import certify
from exampc.ingest import read_log
from exampc.learning.dataset import DEFAULT_KPIS
from exampc.learning.metrics import LOG_KPIS
from exampc.learning.monitor import LOOKAHEAD_SWEEPS
from exampc.learning.serialize import load_model
from exampc.spline import decode


def estimator(trained, model_id: int):
    with open_store(trained.settings.url).read() as session:
        return load_model(session.get(Model, model_id).artifact)[0]


@pytest.fixture(scope="module", name="log")
def log_fixture(log_file):
    return read_log(log_file)


def named(log, row: int) -> dict[str, float]:
    return dict(zip(log.feature_names, log.features[row].tolist(), strict=True))


def test_training_stores_models_with_test_metrics(trained, log):
    c = trained.client
    models = c.get("/api/v1/models", params={"dataset_id": trained.dataset_id}).json()
    kinds = sorted(m["kind"] for m in models["items"])
    assert kinds == ["approx_forest", *["domain"] * 3, "monitor_forest", "monitor_symbolic"]
    assert models["total"] == 6
    approx = c.get(f"/api/v1/models/{trained.approx_id}").json()
    test, baseline = approx["metrics"]["test"], approx["metrics"]["baseline"]
    # what the learning core measured on the test runs, next to predicting the mean
    assert set(test["rmse"]) == set(baseline["rmse"]) == set(log.variables)
    assert 0 < test["instances"] == baseline["instances"] < len(log)
    assert approx["params"]["domain_id"] in {m["id"] for m in models["items"]}
    assert "artifact" not in approx
    page = c.get("/api/v1/models", params={"kind": "domain", "limit": 2}).json()
    assert page["total"] == 3 and len(page["items"]) == 2


def test_prediction_decodes_the_plan_and_certifies_its_bounds(trained, log):
    c = trained.client
    train_runs = c.get(f"/api/v1/models/{trained.approx_id}").json()["params"]["runs"]["train"]
    rows = np.flatnonzero(log.run == int(train_runs[0]))[[0, 20, -1]]  # seen in training
    times = [0.0, 1.5, log.layout.horizon]
    body = {"instances": [named(log, r) for r in rows], "times": times}
    out = c.post(f"/api/v1/models/{trained.approx_id}/predictions", json=body).json()
    forest = estimator(trained, trained.approx_id)
    shape = (len(rows), len(log.variables), log.layout.n_sections, log.layout.order + 1)
    coefs = forest.predict(log.features[rows]).reshape(shape)
    lower = np.array([log.bounds.get(v, (-np.inf, np.inf))[0] for v in log.variables])
    upper = np.array([log.bounds.get(v, (-np.inf, np.inf))[1] for v in log.variables])
    assert out["times"] == times
    assert {v: b for v, b in out["bounds"].items() if None not in b} == {
        v: list(b) for v, b in log.bounds.items()
    }
    proven = certify(log.layout, coefs, lower, upper)
    d = log.variables.index("delta")
    for i, p in enumerate(out["predictions"]):
        assert np.allclose(p["coefs"]["delta"], coefs[i, d])
        plan = decode(log.layout, coefs[i], np.array(times))
        assert np.allclose(p["trajectories"]["delta"], plan[d])
        lo = np.array(p["envelope"]["delta"]["lower"])
        assert lo.shape == (log.layout.n_sections, log.layout.n_regions)
        assert np.all(lo <= np.array(p["envelope"]["delta"]["upper"]))
        assert p["certified"] == {
            v: bool(proven[i, j]) for j, v in enumerate(log.variables) if v in log.bounds
        }
        assert p["not_certified"] == [v for v, ok in p["certified"].items() if not ok]
        assert p["in_domain"] is True and p["domain_ratio"] <= 1.0
    assert np.array(out["region_times"]).shape == (log.layout.n_sections, log.layout.n_regions, 2)


def test_prediction_flags_features_far_from_the_training_data(trained, log):
    far = {name: 50.0 for name in log.feature_names}
    body = {"instances": [far], "points": 3}
    p = trained.client.post(f"/api/v1/models/{trained.approx_id}/predictions", json=body).json()
    assert p["predictions"][0]["in_domain"] is False
    assert p["predictions"][0]["domain_ratio"] > 1.0
    assert p["times"] == [0.0, log.layout.horizon / 2, log.layout.horizon]


def test_forecast_is_the_monitors_prediction(trained, log):
    rows = [5, 150]
    body = {"instances": [named(log, r) for r in rows]}
    out = trained.client.post(f"/api/v1/models/{trained.monitor_id}/forecasts", json=body).json()
    monitor = estimator(trained, trained.monitor_id)
    expected = monitor.predict(log.features[rows])
    got = [[f["kpis"][k] for k in monitor.output_names] for f in out["forecasts"]]
    assert np.allclose(got, expected)
    # solve time is among the outputs: the chance of missing the control period comes along
    assert out["budget"] == pytest.approx(np.median(np.diff(log.t[log.run == log.run[0]])))
    chances = [f["over_budget_probability"] for f in out["forecasts"]]
    assert np.allclose(chances, monitor.over_budget_.predict_proba(log.features[rows])[:, 1])
    symbolic = trained.client.post(
        f"/api/v1/models/{trained.symbolic_id}/forecasts", json=body
    ).json()
    formula = estimator(trained, trained.symbolic_id)
    assert np.allclose(
        [f["kpis"]["kpi_solve_time"] for f in symbolic["forecasts"]],
        formula.predict(log.features[rows]),
    )
    clipped = [f["inputs_clipped"] for f in symbolic["forecasts"]]
    assert clipped == formula.out_of_range(log.features[rows]).tolist()
    assert (symbolic["rejected"] is not None) is formula.rejected_


def test_prediction_errors(trained, log):
    c = trained.client
    x = named(log, 0)
    url = f"/api/v1/models/{trained.approx_id}/predictions"
    assert_error(c.post("/api/v1/models/999/predictions", json={"instances": [x]}), 404, "999")
    missing = {k: v for k, v in x.items() if k != "input_w"}
    assert_error(c.post(url, json={"instances": [missing]}), 422, "input_w")
    assert_error(c.post(url, json={"instances": [{**x, "input_zzz": 1.0}]}), 422, "input_zzz")
    assert_error(c.post(url, json={"instances": [x], "times": [5.0]}), 422, "times")
    assert_error(c.post(url, json={"instances": []}), 422, "instances")
    assert_error(c.post(url, json={"instances": [{**x, "input_w": "wide"}]}), 422, "input_w")
    forecast = f"/api/v1/models/{trained.approx_id}/forecasts"
    assert_error(c.post(forecast, json={"instances": [x]}), 422, "predictions")
    plans = f"/api/v1/models/{trained.monitor_id}/predictions"
    assert_error(c.post(plans, json={"instances": [x]}), 422, "forecasts")


def test_lookahead_feeds_the_monitor_the_features_along_the_approximate_plan(trained, log):
    c = trained.client
    rows = [10, 120]
    times = [0.5, 1.0, 2.0]
    body = {"approx_id": trained.approx_id, "instances": [named(log, r) for r in rows]}
    out = c.post(
        f"/api/v1/models/{trained.monitor_id}/lookahead", json={**body, "times": times}
    ).json()
    assert out["times"] == times and out["approx_id"] == trained.approx_id
    assert out["moved"]["input_vx"] == ["vx", 1.0] and "input_refv_error" in out["moved"]
    forest, monitor = estimator(trained, trained.approx_id), estimator(trained, trained.monitor_id)
    shape = (len(rows), len(log.variables), log.layout.n_sections, log.layout.order + 1)
    plans = decode(log.layout, forest.predict(log.features[rows]).reshape(shape), [0.0, *times])
    vx, f_vx = log.variables.index("vx"), log.feature_names.index("input_vx")
    for i, ahead in enumerate(out["lookaheads"]):
        # the speed feature moves with the planned speed; a scenario parameter is held
        moved = log.features[rows[i], f_vx] + plans[i, vx, 1:] - plans[i, vx, 0]
        assert ahead["features"]["input_vx"] == pytest.approx(moved.tolist())
        X = np.tile(log.features[rows[i]], (len(times), 1))
        for f, (variable, gain) in out["moved"].items():
            j, v = log.feature_names.index(f), log.variables.index(variable)
            X[:, j] += gain * (plans[i, v, 1:] - plans[i, v, 0])
        expected = monitor.predict(X)
        assert ahead["kpis"]["kpi_cost"] == pytest.approx(expected[:, 0].tolist())
        assert len(ahead["in_domain"]) == len(times)
    url = f"/api/v1/models/{trained.monitor_id}/lookahead"
    assert_error(c.post(url, json={**body, "times": [1.0, 0.5]}), 422, "increase")
    assert_error(c.post(url, json={**body, "times": [log.layout.horizon + 1]}), 422, "horizon")
    wrong = {**body, "approx_id": trained.monitor_id}
    assert_error(c.post(url, json=wrong), 422, "forecasts")
    assert_error(c.post(url, json={**body, "approx_id": 999999}), 404, "999999")


def test_a_monitor_of_the_previous_kpis_looks_ahead_on_its_own_forecasts(
    tmp_path_factory, log_file, log
):
    """Ahead, the step before is not measured: a monitor of the previous step's KPIs is fed
    its own forecast there, LOOKAHEAD_SWEEPS times at each time from the one before (at the
    first time from the measured KPIs the instance carries)."""
    settings = api_settings(tmp_path_factory.mktemp("previous-lookahead"))
    with TestClient(create_app(settings)) as c:
        dataset_id = upload(c, log_file)["id"]
        common = {"dataset_id": dataset_id, "algo": "forest", "trees": 5}
        (approx_id,) = train_via_api(c, settings, target="trajectory", **common)
        (monitor_id,) = train_via_api(c, settings, target="kpi", previous_kpis=True, **common)
        takes = c.get(f"/api/v1/models/{monitor_id}").json()["params"]["feature_names"]
        previous = [n.removeprefix("prev_kpi_") for n in takes[len(log.feature_names) :]]
        assert previous and takes[: len(log.feature_names)] == list(log.feature_names)
        rows, times = [40, 200], [0.5, 1.5, 3.0]
        instances = [
            named(log, r) | {f"prev_kpi_{k}": float(log.kpis[k][r - 1]) for k in previous}
            for r in rows
        ]
        url = f"/api/v1/models/{monitor_id}/lookahead"
        answer = c.post(url, json={"approx_id": approx_id, "instances": instances, "times": times})
        assert answer.status_code == 200, answer.text
        out = answer.json()

        forest = load_model(_artifact(settings, approx_id))[0]
        monitor = load_model(_artifact(settings, monitor_id))[0]
        outputs = c.get(f"/api/v1/models/{monitor_id}").json()["params"]["output_names"]
        shape = (len(rows), len(log.variables), log.layout.n_sections, log.layout.order + 1)
        plans = decode(log.layout, forest.predict(log.features[rows]).reshape(shape), [0, *times])
        for i, ahead in enumerate(out["lookaheads"]):
            X = np.tile(log.features[rows[i]], (len(times), 1))
            for f, (variable, gain) in out["moved"].items():
                j, v = log.feature_names.index(f), log.variables.index(variable)
                X[:, j] += gain * (plans[i, v, 1:] - plans[i, v, 0])
            prev = np.array([log.kpis[k][rows[i] - 1] for k in previous], dtype=float)
            for step in range(len(times)):
                for _ in range(LOOKAHEAD_SWEEPS):
                    y = monitor.predict(np.hstack([X[step], prev])[None])[0]
                    for j, k in enumerate(previous):
                        if f"kpi_{k}" in outputs:
                            prev[j] = y[outputs.index(f"kpi_{k}")]
                for o, name in enumerate(outputs):
                    assert ahead["kpis"][name][step] == pytest.approx(y[o])
        # without the measured KPIs it cannot start
        bare = {"approx_id": approx_id, "instances": [named(log, 40)], "times": times}
        assert_error(c.post(url, json=bare), 422, f"missing features ['prev_kpi_{previous[0]}'")


def _artifact(settings, model_id: int) -> bytes:
    with open_store(settings.url).read() as session:
        return session.get(Model, model_id).artifact


def test_a_repeated_explanation_is_served_from_the_models_cache(trained, log):
    c = trained.client
    run = c.get(f"/api/v1/datasets/{trained.dataset_id}/runs").json()["items"][0]
    instance = c.get(
        f"/api/v1/datasets/{trained.dataset_id}/runs/{run['id']}/instances",
        params={"limit": 1, "offset": 3},
    ).json()["items"][0]
    url = f"/api/v1/models/{trained.monitor_id}/explanations/instances/{instance['id']}"
    first = c.get(url).json()
    served = c.app.state.models.cached(trained.monitor_id)
    assert served.instances.get(instance["id"]) is not None
    again = c.get(url, params={"output": "kpi_cost"}).json()
    assert again["outputs"] == [first["outputs"][0]] and again["features"] == first["features"]


def test_instance_explanation_adds_up_to_the_prediction(trained, log):
    c = trained.client
    run = c.get(f"/api/v1/datasets/{trained.dataset_id}/runs").json()["items"][0]
    instance = c.get(
        f"/api/v1/datasets/{trained.dataset_id}/runs/{run['id']}/instances", params={"limit": 1}
    ).json()["items"][0]
    by_id = c.get(
        f"/api/v1/models/{trained.monitor_id}/explanations/instances/{instance['id']}"
    ).json()
    by_vector = c.post(
        f"/api/v1/models/{trained.monitor_id}/explanations",
        json={"features": instance["features"]},
    ).json()
    assert by_id["outputs"] == by_vector["outputs"] and by_id["instance_id"] == instance["id"]
    monitor = estimator(trained, trained.monitor_id)
    x = np.array([list(instance["features"].values())])
    # solve time and iterations are learned, and explained, as log(kpi + s)
    learned = monitor.y_norm_.inverse_transform(monitor.predict_normalized(x))[0]
    for j, out in enumerate(by_id["outputs"]):
        assert out["base_value"] + sum(out["shap"].values()) == pytest.approx(out["prediction"])
        assert out["prediction"] == pytest.approx(learned[j])
        assert out["space"] == ("log" if out["output"] in LOG_KPIS else "units")
    logged = monitor.logged_
    assert np.allclose(np.exp(learned[logged]) - monitor.shift_, monitor.predict(x)[0, logged])
    one = c.get(
        f"/api/v1/models/{trained.approx_id}/explanations/instances/{instance['id']}",
        params={"output": "coef_delta_0_0"},
    ).json()
    assert [o["output"] for o in one["outputs"]] == ["coef_delta_0_0"]


def test_global_explanations_rank_features_per_output(trained, log):
    c = trained.client
    url = f"/api/v1/models/{trained.monitor_id}/explanations/global"
    summary = c.get(url).json()
    kpis = [f"kpi_{k}" for k in DEFAULT_KPIS if k in log.kpis]
    assert [s["output"] for s in summary["items"]] == kpis and summary["total"] == len(kpis)
    cost = summary["items"][0]
    shares = [i["share"] for i in cost["importance"]]
    means = [i["mean_abs_shap"] for i in cost["importance"]]
    assert means == sorted(means, reverse=True) and sum(shares) == pytest.approx(1.0)
    assert cost["beeswarm"] is None
    one = c.get(url, params={"output": "kpi_solve_time", "beeswarm": True}).json()["items"][0]
    assert np.array(one["beeswarm"]["shap"]).shape == (one["instances"], len(log.feature_names))
    assert_error(c.get(url, params={"output": "kpi_nothing"}), 404, "kpi_nothing")
    assert_error(c.get("/api/v1/models/999/explanations/global"), 404, "999")


def test_explanation_errors(trained, log):
    c = trained.client
    x = named(log, 0)
    symbolic = f"/api/v1/models/{trained.symbolic_id}/explanations"
    assert_error(c.post(symbolic, json={"features": x}), 422, "forests")
    url = f"/api/v1/models/{trained.monitor_id}/explanations"
    assert_error(c.post(url, json={"features": x}, params={"output": "nope"}), 422, "nope")
    assert_error(c.get(f"{url}/instances/99999999"), 404, "instance 99999999")


def test_formulas_are_the_pareto_front_of_the_symbolic_model(trained):
    c = trained.client
    front = c.get("/api/v1/formulas", params={"model_id": trained.symbolic_id}).json()
    assert front["total"] >= 1
    complexities = [f["complexity"] for f in front["items"]]
    assert complexities == sorted(complexities)
    chosen = [f for f in front["items"] if f["chosen"]]
    assert len(chosen) == 1 and chosen[0]["kpi"] == "kpi_solve_time"
    assert chosen[0]["latex"] and chosen[0]["test_rmse"] is not None
    formula = estimator(trained, trained.symbolic_id).formula_
    assert chosen[0]["expression"] == str(formula.expression)
    assert c.get(f"/api/v1/formulas/{chosen[0]['id']}").json() == chosen[0]
    assert_error(c.get("/api/v1/formulas/999999"), 404, "formula 999999")


def test_operating_region_of_a_formula(trained, log):
    c = trained.client
    chosen = next(
        f
        for f in c.get("/api/v1/formulas", params={"model_id": trained.symbolic_id}).json()["items"]
        if f["chosen"]
    )
    held = {k: v for k, v in named(log, 0).items() if k != "input_refv_error"}
    model = estimator(trained, trained.symbolic_id)
    budget = float(np.median(model.predict(log.features)))
    body = {"budget": budget, "ranges": {"input_refv_error": [-3, 3]}, "held": held, "points": 7}
    region = c.post(f"/api/v1/formulas/{chosen['id']}/region", json=body).json()
    axis = np.linspace(-3, 3, 7)
    X = np.tile(log.features[0], (7, 1))
    X[:, log.feature_names.index("input_refv_error")] = axis
    kpi = model.predict(X)
    assert region["axes"]["input_refv_error"] == pytest.approx(axis.tolist())
    assert region["kpi_values"] == pytest.approx(kpi.tolist())
    assert region["within"] == (kpi <= budget).tolist()
    # the formula is served inside its training range: clipped there, flagged beyond
    assert region["out_of_domain"] == model.out_of_range(X).tolist()
    assert region["rejected"] is model.rejected_
    url = f"/api/v1/formulas/{chosen['id']}/region"
    assert_error(c.post(url, json={**body, "held": {}}), 422, "held")
    assert_error(c.post(url, json={**body, "ranges": {"input_refv_error": [3, -3]}}), 422, "low")


def test_training_requests_are_checked_before_queueing(trained):
    c = trained.client
    jobs_before = c.get("/api/v1/jobs").json()["total"]
    base = {"dataset_id": trained.dataset_id}
    assert_error(
        c.post("/api/v1/models", json={**base, "target": "kpi", "algo": "net-mse"}, headers=AUTH),
        422,
        "trajectory",
    )
    assert_error(
        c.post(
            "/api/v1/models",
            json={**base, "target": "kpi", "algo": "forest", "kpis": ["lap_time"]},
            headers=AUTH,
        ),
        422,
        "lap_time",
    )
    assert_error(
        c.post(
            "/api/v1/models",
            json={"dataset_id": 999, "target": "kpi", "algo": "forest"},
            headers=AUTH,
        ),
        404,
        "dataset 999",
    )
    assert_error(c.post("/api/v1/models", json={**base, "target": "kpi"}, headers=AUTH), 422)
    warm = {**base, "target": "kpi", "algo": "forest", "previous_plan": True}
    assert_error(c.post("/api/v1/models", json=warm, headers=AUTH), 422, "previous plans")
    assert c.get("/api/v1/jobs").json()["total"] == jobs_before


def test_posted_vectors_evict_their_least_recently_used_explanation_only(trained, log):
    kept = 3
    settings = trained.settings.model_copy(update={"explanations_kept": kept})
    with TestClient(create_app(settings)) as c:
        base = f"/api/v1/models/{trained.monitor_id}/explanations"
        run = c.get(f"/api/v1/datasets/{trained.dataset_id}/runs").json()["items"][0]
        instance = c.get(
            f"/api/v1/datasets/{trained.dataset_id}/runs/{run['id']}/instances",
            params={"limit": 1},
        ).json()["items"][0]
        assert c.get(f"{base}/instances/{instance['id']}").status_code == 200
        vectors = [named(log, row) for row in range(kept + 2)]
        served = c.app.state.models.cached(trained.monitor_id)
        keys = [served.matrix([v])[0].tobytes() for v in vectors]
        assert len(set(keys)) == len(keys)
        answers = []
        for v in vectors[:kept]:
            answers.append(c.post(base, json={"features": v}).json())
        assert c.post(base, json={"features": vectors[0]}).json() == answers[0]  # a use
        for v in vectors[kept:]:
            assert c.post(base, json={"features": v}).status_code == 200
        # the two least recently used (vectors 1 and 2) made room for vectors 3 and 4
        assert len(served.posted) == kept
        assert [k in served.posted for k in keys] == [True, False, False, True, True]
        assert instance["id"] in served.instances  # stored instances are kept apart
        # an evicted vector is explained again, to the same values
        assert c.post(base, json={"features": vectors[1]}).json() == answers[1]


def test_a_run_s_instances_come_with_a_monitor_s_forecasts_when_asked(trained):
    c, dataset_id = trained.client, trained.dataset_id
    run = c.get(f"/api/v1/datasets/{dataset_id}/runs").json()["items"][0]
    path = f"/api/v1/datasets/{dataset_id}/runs/{run['id']}/instances"
    plain = c.get(path, params={"limit": 7}).json()["items"]
    assert all(item["forecast"] is None for item in plain)
    items = c.get(path, params={"limit": 7, "monitor_id": trained.monitor_id}).json()["items"]
    posted = c.post(
        f"/api/v1/models/{trained.monitor_id}/forecasts",
        json={"instances": [item["features"] for item in plain]},
    ).json()["forecasts"]
    assert [item["forecast"] for item in items] == posted  # the same as sent back and forth
    assert [item["id"] for item in items] == [item["id"] for item in plain]
    assert_error(c.get(path, params={"monitor_id": trained.approx_id}), 422, "not a KPI monitor")
    assert_error(c.get(path, params={"monitor_id": 999999}), 404, "999999")


def test_a_warm_started_approximation_takes_the_previous_step_s_plan(trained, log):
    """An approximate NMPC trained with previous_plan learns the correction to the previous
    plan moved on: the API hands out each stored step's previous plan, predicts and explains
    with it, and says where an instance gave none (the training mean, as at a run's start)."""
    from exampc.learning.plan import previous_plan_names, previous_plan_values

    c, settings = trained.client, trained.settings
    (warm_id,) = train_via_api(c, settings, dataset_id=trained.dataset_id, target="trajectory",
                               algo="forest", previous_plan=True, trees=5)  # fmt: skip
    model = c.get(f"/api/v1/models/{warm_id}").json()
    names = previous_plan_names(log.layout, log.variables)
    assert model["params"]["feature_names"] == [*log.feature_names, *names]
    run = c.get(f"/api/v1/datasets/{trained.dataset_id}/runs").json()["items"][0]
    path = f"/api/v1/datasets/{trained.dataset_id}/runs/{run['id']}/instances"
    items = c.get(path, params={"limit": 6, "coefs": True, "previous_plan": True}).json()["items"]
    assert items[0]["previous_plan"] is None  # a run's first step has none
    before = np.array([items[4]["coefs"][v] for v in log.variables])
    expected = previous_plan_values(log.layout, log.variables, before)
    assert list(items[5]["previous_plan"]) == list(names)
    np.testing.assert_allclose(list(items[5]["previous_plan"].values()), expected, atol=1e-12)
    one = c.get(f"/api/v1/instances/{items[5]['id']}", params={"previous_plan": True}).json()
    assert one["previous_plan"] == items[5]["previous_plan"]
    assert c.get(path, params={"limit": 2}).json()["items"][1]["previous_plan"] is None

    url = f"/api/v1/models/{warm_id}/predictions"
    given = {**items[5]["features"], **items[5]["previous_plan"]}
    answer = c.post(url, json={"instances": [given, items[5]["features"]]}).json()["predictions"]
    assert [p["warm_start"] for p in answer] == ["previous_plan", "training_mean"]
    forest = estimator(trained, warm_id)
    x = np.array([[*items[5]["features"].values(), *expected]])
    coefs = forest.predict(x).reshape(len(log.variables), log.layout.n_sections, -1)
    np.testing.assert_allclose(answer[0]["coefs"]["vx"], coefs[log.variables.index("vx")])
    assert answer[0]["coefs"] != answer[1]["coefs"]
    plain = c.post(f"/api/v1/models/{trained.approx_id}/predictions",
                   json={"instances": [items[5]["features"]]}).json()  # fmt: skip
    assert plain["predictions"][0]["warm_start"] is None
    partial = dict(list(given.items())[:-1])
    assert_error(c.post(url, json={"instances": [partial]}), 422, names[-1])

    # SHAP of a stored instance sees its previous step's plan, and adds up to the prediction
    output = "coef_vx_0_0"
    by_id = c.get(f"/api/v1/models/{warm_id}/explanations/instances/{items[5]['id']}",
                  params={"output": output}).json()["outputs"][0]  # fmt: skip
    by_vector = c.post(f"/api/v1/models/{warm_id}/explanations",
                       json={"features": given}).json()  # fmt: skip
    assert by_id == next(o for o in by_vector["outputs"] if o["output"] == output)
    assert by_id["base_value"] + sum(by_id["shap"].values()) == pytest.approx(by_id["prediction"])
    assert by_id["prediction"] == pytest.approx(answer[0]["coefs"]["vx"][0][0])
