"""Live runs of a user's own controller through the real API on a real store: a dataset
declared by its schema, appends validated as upload rows and idempotent by sequence number,
the monitor's answer for the next solve and its alerts, a webhook on a real HTTP server."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest
from exampc.backend.app import create_app
from exampc.store.db import open_store
from exampc.store.models import Dataset, Run
from exampc.store.repository import (
    LiveRows,
    SequenceConflict,
    append_live,
    declare_dataset,
    open_live_run,
    read_dataset,
)
from fastapi.testclient import TestClient
from fixtures_api import (
    AUTH,
    TOKEN,
    api_settings,
    client_fixture,  # noqa: F401
    log_file_fixture,  # noqa: F401
    run_jobs,
    train_via_api,
    upload,
)
from fixtures_store import empty_url_fixture, store_fixture  # noqa: F401

from exampc.client import LiveRun, LiveRunError
from exampc.ingest import RecordReader, read_log, read_records
from exampc.learning.dataset import from_log
from exampc.learning.monitor import lookahead_features, previous_kpi_features, previous_kpi_fill
from exampc.logformat import ClosedLoopLog, moved_features

DECLARATION = {
    "name": "pendulum",
    "features": ["input_angle", "input_rate"],
    "kpis": ["cost", "solve_time"],
    "variables": ["angle"],
    "layout": {"horizon": 1.0, "sections": 1, "order": 2},
    "control_period": 0.1,
}


def pendulum_row(k: int) -> dict[str, float]:
    """Instance k of a made-up controller in the upload's columns."""
    return {
        "t": 0.1 * k,
        "input_angle": np.sin(0.3 * k),
        "input_rate": np.cos(0.3 * k),
        "kpi_cost": 1.0 + 0.01 * k,
        "kpi_solve_time": 0.004,
        "coef_angle_0_0": np.sin(0.3 * k),
        "coef_angle_0_1": 0.1,
        "coef_angle_0_2": 0.0,
    }


def instances_of(c: TestClient, dataset_id: int, run_id: int) -> list[dict]:
    path = f"/api/v1/datasets/{dataset_id}/runs/{run_id}/instances"
    return c.get(path, params={"limit": 1000, "coefs": True}).json()["items"]


def error_of(response, status: int) -> str:
    assert response.status_code == status, response.text
    return response.json()["error"]["message"]


@pytest.fixture(name="pendulum")
def pendulum_fixture(client):
    """A declared dataset and a live run on it: (client, dataset id, run id, instances path)."""
    dataset = client.post("/api/v1/datasets", json=DECLARATION, headers=AUTH)
    assert dataset.status_code == 201, dataset.text
    dataset_id = dataset.json()["id"]
    run = client.post(f"/api/v1/datasets/{dataset_id}/runs", json={"label": "a"}, headers=AUTH)
    assert run.status_code == 201, run.text
    run_id = run.json()["id"]
    return client, dataset_id, run_id, f"/api/v1/datasets/{dataset_id}/runs/{run_id}/instances"


def test_appends_are_stored_once_by_sequence_number(pendulum):
    c, dataset_id, run_id, path = pendulum
    first = c.post(path, json={"first_seq": 0, "rows": [pendulum_row(0), pendulum_row(1)]})
    assert error_of(first, 401).startswith("this needs a bearer token")
    answer = c.post(
        path, json={"first_seq": 0, "rows": [pendulum_row(0), pendulum_row(1)]}, headers=AUTH
    ).json()
    assert (answer["stored"], answer["duplicates"], answer["next_seq"]) == (2, 0, 2)
    # a client that lost the answer resends, with one more: only the new one is stored
    resent = c.post(
        path, json={"first_seq": 1, "rows": [pendulum_row(1), pendulum_row(2)]}, headers=AUTH
    ).json()
    assert (resent["stored"], resent["duplicates"], resent["next_seq"]) == (1, 1, 3)
    stored = instances_of(c, dataset_id, run_id)
    assert [i["step"] for i in stored] == [0, 1, 2]
    assert [i["t"] for i in stored] == [pendulum_row(k)["t"] for k in range(3)]
    assert stored[2]["coefs"]["angle"] == [[pendulum_row(2)["coef_angle_0_0"], 0.1, 0.0]]
    assert stored[1]["features"]["input_rate"] == pendulum_row(1)["input_rate"]
    # a gap, and a resend that differs from what is stored, are refused
    gap = c.post(path, json={"first_seq": 5, "rows": [pendulum_row(5)]}, headers=AUTH)
    assert "send seq 3 next" in error_of(gap, 409)
    other = {**pendulum_row(2), "input_angle": 9.0}
    changed = c.post(path, json={"first_seq": 2, "rows": [other]}, headers=AUTH)
    assert "seq 2 of run" in error_of(changed, 409)
    # the answer has no monitor to forecast with, and says so with nulls
    expected = resent["expected"]
    assert expected["seq"] == 3 and expected["t"] == pytest.approx(0.3)
    assert expected["kpis"] is None and expected["over_budget_probability"] is None
    assert expected["budget"] == 0.1  # the declared control period
    finished = c.post(f"/api/v1/datasets/{dataset_id}/runs/{run_id}/finish", headers=AUTH)
    assert finished.json()["live"] is False and finished.json()["n_instances"] == 3
    late = c.post(path, json={"first_seq": 3, "rows": [pendulum_row(3)]}, headers=AUTH)
    assert "is finished" in error_of(late, 409)


def test_the_store_appends_each_sequence_number_once(store):
    """On SQLite and PostgreSQL: resends skipped, a gap refused, the instances read back."""
    declared = {k: DECLARATION[k] for k in ("features", "kpis", "variables", "layout")}
    with store.write() as session:
        dataset, _ = declare_dataset(session, "pendulum", **declared)
        run, _ = open_live_run(session, dataset.id, "a", {})
        rows = LiveRows(dataset)
    ids = dataset.id, run.id
    for first, ks in ((0, [0, 1]), (1, [1, 2, 3]), (0, [0])):
        log = rows.read([pendulum_row(k) for k in ks], first)
        with store.append() as connection:
            append_live(connection, run.id, first, log, rows)
    with pytest.raises(SequenceConflict, match="send seq 4 next"), store.append() as connection:
        append_live(connection, run.id, 6, rows.read([pendulum_row(6)], 6), rows)
    with store.read() as session:
        log = read_dataset(session, ids[0])
        assert session.get(Dataset, ids[0]).n_instances == session.get(Run, ids[1]).n_instances == 4
    assert np.array_equal(log.t, [pendulum_row(k)["t"] for k in range(4)])
    assert log.features[3].tolist() == [
        pendulum_row(3)["input_angle"],
        pendulum_row(3)["input_rate"],
    ]


def test_an_append_that_fails_midway_leaves_nothing_written(store, monkeypatch):
    """On SQLite and PostgreSQL: the instances are inserted, then the dataset's count fails;
    the transaction is rolled back whole, and the same append goes through afterwards."""
    from exampc.store import repository
    from sqlalchemy import text

    declared = {k: DECLARATION[k] for k in ("features", "kpis", "variables", "layout")}
    with store.write() as session:
        dataset, _ = declare_dataset(session, "pendulum", **declared)
        run, _ = open_live_run(session, dataset.id, "a", {})
        rows = LiveRows(dataset)
    log = rows.read([pendulum_row(k) for k in range(3)], 0)
    monkeypatch.setattr(repository, "_GROW_DATASET", text("UPDATE no_such_table SET n = 1"))
    with pytest.raises(Exception, match="no_such_table"), store.append() as connection:
        append_live(connection, run.id, 0, log, rows)
    with store.read() as session:
        assert session.get(Run, run.id).n_instances == 0
        assert session.get(Dataset, dataset.id).n_instances == 0
        assert len(read_dataset(session, dataset.id)) == 0  # the inserted rows are gone too
    monkeypatch.undo()
    with store.append() as connection:
        assert append_live(connection, run.id, 0, log, rows).next_seq == 3
    with store.read() as session:
        assert session.get(Dataset, dataset.id).n_instances == 3
        assert len(read_dataset(session, dataset.id)) == 3


@pytest.mark.parametrize(
    ("change", "where"),
    [
        ({"input_rate": None}, "seq 4 (row 2), column 'input_rate': is empty"),
        ({"kpi_cost": float("inf")}, "seq 4 (row 2), column 'kpi_cost': holds inf"),
        ({"t": 0.25}, "seq 4 (row 2), column 't': time 0.25 s does not increase"),
        ({"input_speed": 1.0}, "seq 4 (row 2), column 'input_speed': not a column of dataset"),
        ({"coef_angle_0_3": 1.0}, "coefficients of angle beyond the layout"),
    ],
)
def test_a_bad_row_refuses_the_whole_batch_naming_seq_and_column(pendulum, change, where):
    c, dataset_id, run_id, path = pendulum
    c.post(path, json={"first_seq": 0, "rows": [pendulum_row(k) for k in range(3)]}, headers=AUTH)
    rows = [pendulum_row(3), {**pendulum_row(4), **change}, pendulum_row(5)]
    body = json.dumps({"first_seq": 3, "rows": rows})  # json, not httpx: it writes inf as Infinity
    response = c.post(path, content=body, headers={**AUTH, "content-type": "application/json"})
    assert where in error_of(response, 422)
    assert [i["step"] for i in instances_of(c, dataset_id, run_id)] == [0, 1, 2]
    retried = c.post(path, json={"first_seq": 3, "rows": [pendulum_row(3)]}, headers=AUTH)
    assert retried.json()["stored"] == 1


def test_columns_in_any_order_are_stored_in_the_datasets(pendulum):
    c, dataset_id, run_id, path = pendulum
    rows = [dict(reversed(pendulum_row(k).items())) for k in range(2)]
    assert c.post(path, json={"first_seq": 0, "rows": rows}, headers=AUTH).json()["stored"] == 2
    stored = instances_of(c, dataset_id, run_id)[1]
    assert stored["features"] == {k: pendulum_row(1)[k] for k in ("input_angle", "input_rate")}
    assert stored["kpis"] == {"cost": pendulum_row(1)["kpi_cost"], "solve_time": 0.004}


def test_a_missing_column_is_named(pendulum):
    c, _, _, path = pendulum
    row = pendulum_row(0)
    del row["kpi_solve_time"]
    response = c.post(path, json={"first_seq": 0, "rows": [row]}, headers=AUTH)
    assert "seq 0 (row 1), column 'kpi_solve_time': the column is missing" in error_of(
        response, 422
    )


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ({"features": ["angle"]}, "no feature columns (input_*)"),
        ({"kpis": ["cost"]}, "column 'kpi_solve_time': the required column is missing"),
        ({"bounds": {"speed": [0, 1]}}, "bounds name 'speed'"),
        ({"bounds": {"angle": [1, 0]}}, "need lower < upper"),
        ({"extra": ["input_rate"]}, "column 'input_rate': the column is named twice"),
    ],
)
def test_a_declaration_is_checked_as_an_upload_header(client, change, problem):
    response = client.post("/api/v1/datasets", json={**DECLARATION, **change}, headers=AUTH)
    assert problem in error_of(response, 422)
    assert client.get("/api/v1/datasets").json()["total"] == 0


def test_declaring_and_opening_again_join_what_exists(client):
    first = client.post("/api/v1/datasets", json=DECLARATION, headers=AUTH)
    again = client.post("/api/v1/datasets", json=DECLARATION, headers=AUTH)
    assert (first.status_code, again.status_code) == (201, 200)
    assert first.json()["id"] == again.json()["id"]
    other = client.post(
        "/api/v1/datasets", json={**DECLARATION, "kpis": ["cost", "solve_time", "qp"]}, headers=AUTH
    )
    assert other.status_code == 201 and other.json()["id"] != first.json()["id"]
    dataset_id = first.json()["id"]
    runs = f"/api/v1/datasets/{dataset_id}/runs"
    opened = client.post(runs, json={"label": "b"}, headers=AUTH)
    joined = client.post(runs, json={"label": "b"}, headers=AUTH)
    assert (opened.status_code, joined.status_code) == (201, 200)
    assert opened.json()["id"] == joined.json()["id"]
    wrong = client.post(runs, json={"monitor_id": 7}, headers=AUTH)
    assert "model 7 does not exist" in error_of(wrong, 404)


def test_the_fast_path_reads_records_as_the_whole_validation_does(log_file):
    log = read_log(log_file)
    records = log.to_frame().drop(columns=["run"]).to_dict("records")
    meta = {"layout": log.layout.to_dict(), "variables": list(log.variables)}
    reader = RecordReader("instances", meta)
    reader.read(records[:2])  # the places are taken from the first batch
    fast, whole = reader.read(records[2:7]), read_records(records[2:7], "instances", meta)
    for name in ("run", "t", "features", "coefs"):
        assert np.array_equal(getattr(fast, name), getattr(whole, name)), name
    for name in ("kpis", "extra"):
        got, want = getattr(fast, name), getattr(whole, name)
        assert list(got) == list(want) and all(np.array_equal(got[k], want[k]) for k in want)
    assert (fast.feature_names, fast.variables, fast.layout, fast.meta) == (
        whole.feature_names,
        whole.variables,
        whole.layout,
        whole.meta,
    )


# -- with a trained monitor --------------------------------------------------
@pytest.fixture(scope="module", name="watched")
def watched_fixture(tmp_path_factory, log_file):
    """An uploaded AVP dataset with a forest monitor and a forest approximate NMPC."""
    settings = api_settings(tmp_path_factory.mktemp("live"))
    with TestClient(create_app(settings)) as c:
        dataset_id = upload(c, log_file)["id"]
        common = {"dataset_id": dataset_id, "algo": "forest", "trees": 5}
        (approx_id,) = train_via_api(c, settings, target="trajectory", **common)
        (monitor_id,) = train_via_api(c, settings, target="kpi", **common)
        yield c, dataset_id, approx_id, monitor_id, read_log(log_file)


def log_rows(log: ClosedLoopLog, rows) -> list[dict]:
    return log.to_frame().drop(columns=["run"]).iloc[rows].to_dict("records")


def test_each_append_answers_the_monitors_expectation_of_the_next_solve(watched):
    c, dataset_id, approx_id, monitor_id, log = watched
    run = LiveRun("", TOKEN, dataset_id, label="avp", http=c)
    assert run.run["options"]["monitor_id"] == monitor_id  # the dataset's newest forests
    first = np.flatnonzero(log.run == log.runs[0])
    answers = [run.send_rows(log_rows(log, [i]), with_plan=True) for i in first[:3]]
    assert [a["next_seq"] for a in answers] == [1, 2, 3]
    last, expected = first[2], answers[-1]["expected"]
    period = log.meta["control_period"]
    assert expected["t"] == pytest.approx(log.t[last] + period)
    # the features of the next solve: the states moved along the plan just sent
    moved = moved_features(log.feature_names, log.variables)
    assert sorted(moved) == expected["moved"] and moved
    ahead = lookahead_features(
        log.features[last : last + 1],
        log.coefs[last : last + 1],
        log.layout,
        log.variables,
        log.feature_names,
        moved,
        [period],
    )[0, 0]
    features = dict(zip(log.feature_names, ahead.tolist(), strict=True))
    forecast = c.post(f"/api/v1/models/{monitor_id}/forecasts", json={"instances": [features]})
    want = forecast.json()["forecasts"][0]
    assert expected["kpis"] == pytest.approx(
        {k.removeprefix("kpi_"): v for k, v in want["kpis"].items()}
    )
    assert expected["in_domain"] == want["in_domain"]
    plan = c.post(f"/api/v1/models/{approx_id}/predictions", json={"instances": [features]})
    assert expected["plan"] == pytest.approx(plan.json()["predictions"][0]["coefs"])
    # the forecast endpoint's own chance of a solve over the monitor's budget (none on a
    # monitor without an over-budget classifier)
    chance = want.get("over_budget_probability")
    assert expected["over_budget_probability"] == (
        None if chance is None else pytest.approx(chance)
    )


def test_alerts_are_raised_stored_once_and_posted_to_the_webhook(watched):
    c, dataset_id, _, monitor_id, log = watched
    received: list[dict] = []

    class Hook(BaseHTTPRequestHandler):
        def do_POST(self):
            received.append(json.loads(self.rfile.read(int(self.headers["content-length"]))))
            self.send_response(204)
            self.end_headers()

        def log_message(self, *_):
            pass

    server = HTTPServer(("127.0.0.1", 0), Hook)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_port}/hook"
        run = LiveRun("", TOKEN, dataset_id, budget=1e-6, webhook_url=url, label="alerts", http=c)
        rows = log_rows(log, [0, 1])
        rows[1]["kpi_cost"] = 1e6  # far from any forecast
        far = {**rows[1], "t": rows[1]["t"] + 0.01, "input_vx": 1e4}
        answer = run.send_rows(rows)
        kinds = {(a["seq"], a["kind"]) for a in answer["alerts"]}
        assert {(1, "kpi_far"), (2, "deadline")} <= kinds
        far_cost = next(a for a in answer["alerts"] if a["seq"] == 1 and a["kind"] == "kpi_far")
        assert far_cost["detail"]["cost"]["measured"] == 1e6 and "cost 1e+06" in far_cost["message"]
        deadline = next(a for a in answer["alerts"] if a["kind"] == "deadline")
        assert deadline["detail"]["budget"] == 1e-6
        assert "over its budget" in deadline["message"]
        run.next_seq = 0  # a client that resends everything raises nothing new
        again = run.send_rows(rows)
        assert again["stored"] == 0 and again["alerts"] == answer["alerts"]
        outside = run.send_rows([far])["alerts"]
        assert any(a["kind"] == "out_of_domain" and a["seq"] == 3 for a in outside)
        stored = run.alerts()
        assert len(stored) == len({(a["seq"], a["kind"]) for a in stored})
        assert {(a["seq"], a["kind"]) for a in stored} >= kinds | {(3, "out_of_domain")}
        posted = [(a["seq"], a["kind"]) for body in received for a in body["alerts"]]
        assert sorted(posted) == sorted((a["seq"], a["kind"]) for a in stored)
        assert all(body["run_id"] == run.run_id for body in received)
    finally:
        server.shutdown()
    assert monitor_id == run.run["options"]["monitor_id"]


def test_a_monitor_of_the_previous_kpis_forecasts_from_the_run_s_measured_ones(
    tmp_path_factory, log_file
):
    """A monitor trained on the previous step's KPIs (prev_kpi_*): each row's forecast takes
    its predecessor's measured KPIs, the next solve's the last row's, a run's first step the
    training fill; a batch's first row reads its predecessor from the store when another
    API process appended it."""
    settings = api_settings(tmp_path_factory.mktemp("previous"))
    log = read_log(log_file)
    data = previous_kpi_features(from_log(log, target="kpi"), log.kpis)
    fill = previous_kpi_fill(data)
    with TestClient(create_app(settings)) as c:
        dataset_id = upload(c, log_file)["id"]
        (monitor_id,) = train_via_api(
            c, settings, dataset_id=dataset_id, target="kpi", algo="forest", trees=5,
            previous_kpis=True,
        )  # fmt: skip
        takes = c.get(f"/api/v1/models/{monitor_id}").json()["params"]["feature_names"]
        assert takes == list(data.feature_names) and len(takes) > len(log.feature_names)

        def forecast(features: np.ndarray, previous: dict[str, float]) -> dict[str, float]:
            instance = dict(zip(log.feature_names, features.tolist(), strict=True))
            instance |= {f"prev_kpi_{k}": v for k, v in previous.items()}
            answer = c.post(
                f"/api/v1/models/{monitor_id}/forecasts", json={"instances": [instance]}
            )
            assert answer.status_code == 200, answer.text
            return {
                k.removeprefix("kpi_"): v for k, v in answer.json()["forecasts"][0]["kpis"].items()
            }

        def measured(i: int) -> dict[str, float]:
            return {k: float(v[i]) for k, v in log.kpis.items() if k in fill}

        run = LiveRun("", TOKEN, dataset_id, monitor_id=monitor_id, label="prev", http=c)
        first = np.flatnonzero(log.run == log.runs[0])
        rows = log_rows(log, first[:6])
        for row in rows:
            row["kpi_cost"] += 1e6  # every row far from its forecast: the alerts show them
        answer = run.send_rows(rows[:2])
        far = {
            a["seq"]: a["detail"]["cost"]["forecast"]
            for a in answer["alerts"]
            if a["kind"] == "kpi_far"
        }
        assert far[0] == pytest.approx(forecast(log.features[first[0]], fill)["cost"])
        cost_0 = {**measured(first[0]), "cost": rows[0]["kpi_cost"]}
        assert far[1] == pytest.approx(forecast(log.features[first[1]], cost_0)["cost"])
        # the next solve: the states moved along the last plan, and the last row's KPIs
        moved = moved_features(log.feature_names, log.variables)
        period = log.meta["control_period"]
        ahead = lookahead_features(
            log.features[first[1] : first[1] + 1], log.coefs[first[1] : first[1] + 1],
            log.layout, log.variables, log.feature_names, moved, [period],
        )[0, 0]  # fmt: skip
        cost_1 = {**measured(first[1]), "cost": rows[1]["kpi_cost"]}
        assert answer["expected"]["kpis"] == pytest.approx(forecast(ahead, cost_1))
        # the next batch sent through another API process: its first row's predecessor is
        # read from the store
        with TestClient(create_app(settings)) as other:
            again = LiveRun("", TOKEN, dataset_id, monitor_id=monitor_id, label="prev", http=other)
            assert again.next_seq == 2
            alerts = again.send_rows(rows[2:4])["alerts"]
        far = {a["seq"]: a["detail"]["cost"]["forecast"] for a in alerts if a["kind"] == "kpi_far"}
        assert far[2] == pytest.approx(forecast(log.features[first[2]], cost_1)["cost"])
        # and back on the first process, whose own last append is seq 1: the store again
        run.next_seq = again.next_seq
        alerts = run.send_rows(rows[4:6])["alerts"]
        cost_3 = {**measured(first[3]), "cost": rows[3]["kpi_cost"]}
        far = {a["seq"]: a["detail"]["cost"]["forecast"] for a in alerts if a["kind"] == "kpi_far"}
        assert far[4] == pytest.approx(forecast(log.features[first[4]], cost_3)["cost"])


def test_a_model_of_other_features_is_refused_for_a_live_run(watched):
    c, dataset_id, approx_id, *_ = watched
    refused = c.post(
        f"/api/v1/datasets/{dataset_id}/runs",
        json={"label": "wrong", "monitor_id": approx_id},
        headers=AUTH,
    )
    assert "not a monitor_* one" in error_of(refused, 422)


def test_the_client_gives_up_with_the_apis_refusal(watched):
    c, dataset_id, *_ = watched
    run = LiveRun("", TOKEN, dataset_id, label="refused", http=c)
    with pytest.raises(LiveRunError, match="the column is missing") as refused:
        run.send({"input_vx": 1.0}, kpis={"cost": 1.0, "solve_time": 0.01}, t=0.0)
    assert refused.value.status == 422


# -- live simulations started from the API and the CLI -----------------------
def test_a_live_simulation_is_started_from_the_api(client):
    body = {"scenario": "avp", "live": True, "realtime": False, "duration": 0.3, "seed": 2}
    refused = client.post("/api/v1/simulations", json=body)
    assert refused.status_code == 401
    job = client.post("/api/v1/simulations", json=body, headers=AUTH)
    assert job.status_code == 202, job.text
    assert job.json()["kind"] == "live"
    assert job.json()["params"] == {
        "scenario": "avp",
        "seed": 2,
        "duration": 0.3,
        "realtime": False,
    }
    for wrong, problem in (({"count": 2}, "not count 2"), ({"track": "builtin"}, "['track']")):
        response = client.post("/api/v1/simulations", json={**body, **wrong}, headers=AUTH)
        assert problem in error_of(response, 422)
    assert client.get("/api/v1/jobs").json()["total"] == 1


def test_exampc_simulate_avp_live_follows_the_job_a_worker_runs(tmp_path):
    env = {**os.environ, "EXAMPC_DATA_DIR": str(tmp_path), "EXAMPC_API_TOKEN": TOKEN}
    command = [sys.executable, "-m", "exampc.cli", "simulate", "avp", "--live", "--fast"]
    cli = subprocess.Popen(
        [*command, "--duration", "0.3", "--seed", "1"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        store = open_store(api_settings(tmp_path).url)
        while not store_jobs(store):
            assert cli.poll() is None, cli.communicate()
            time.sleep(0.2)
        run_jobs(api_settings(tmp_path))
        out, err = cli.communicate(timeout=120)
        assert cli.returncode == 0, err
        (job,) = store_jobs(store)
        assert (job.kind, job.status, job.params["realtime"]) == ("live", "done", False)
        assert out.splitlines()[0] == str(job.id) and "live page" in err
        with store.read() as session:
            run = session.get(Run, job.result["run_id"])
            assert (run.n_instances, run.live) == (6, False)  # 0.3 s at 50 ms, then closed
        store.close()
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.communicate()


def store_jobs(store) -> list:
    from exampc.store.models import Job
    from sqlalchemy import select

    with store.read() as session:
        return list(session.scalars(select(Job)))


def test_the_overview_asks_for_one_scenario_in_real_time():
    from exampc.dashboard.campaign import FormError, live_request

    assert live_request("avp", 10, 3, " speed ") == {
        "scenario": "avp",
        "count": 1,
        "duration": 10,
        "seed": 3,
        "tuning": "speed",
        "live": True,
        "realtime": True,
    }
    with pytest.raises(FormError, match="duration"):
        live_request("avp", None, 0, None)
