"""API: health, uploads, datasets, runs, instances; auth and the one error shape."""

from __future__ import annotations

import json

from exampc.backend.app import create_app
from fastapi.testclient import TestClient
from fixtures_api import (
    AUTH,
    TOKEN,
    api_settings,
    client_fixture,  # noqa: F401
    log_file_fixture,  # noqa: F401
    upload,
)

from exampc.ingest import read_log


def assert_error(response, status: int, *words: str) -> None:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and body["error"]["status"] == status
    for word in words:
        assert word in body["error"]["message"], body["error"]["message"]
    assert "Traceback" not in response.text


def test_liveness_and_readiness(client):
    assert client.get("/api/v1/health").json() == {"status": "ok"}
    ready = client.get("/api/v1/health/ready")
    assert ready.status_code == 200 and ready.json()["ready"] is True
    assert ready.json()["revision"] == ready.json()["head"] is not None


def test_upload_stores_the_log_as_read_by_ingest(client, log_file):
    dataset = upload(client, log_file, name="first")
    log = read_log(log_file)
    assert dataset["name"] == "first" and dataset["source"] == log_file.name
    assert dataset["n_runs"] == len(log.runs) and dataset["n_instances"] == len(log)
    assert dataset["feature_names"] == list(log.feature_names)
    assert dataset["bounds"] == {k: list(v) for k, v in log.bounds.items()}
    assert client.get(f"/api/v1/datasets/{dataset['id']}").json() == dataset
    listed = client.get("/api/v1/datasets").json()
    assert listed["total"] == 1 and listed["items"] == [dataset]


def test_runs_and_instances_page_and_filter_by_time(client, log_file):
    dataset = upload(client, log_file)
    log = read_log(log_file)
    runs = client.get(f"/api/v1/datasets/{dataset['id']}/runs", params={"limit": 3}).json()
    assert runs["total"] == len(log.runs) and len(runs["items"]) == 3
    run = runs["items"][1]
    url = f"/api/v1/datasets/{dataset['id']}/runs/{run['id']}/instances"
    first = client.get(url, params={"limit": 10}).json()
    assert first["total"] == run["n_instances"] and [i["step"] for i in first["items"]] == list(
        range(10)
    )
    second = client.get(url, params={"limit": 10, "offset": 10}).json()
    assert [i["step"] for i in second["items"]] == list(range(10, 20))
    # what is new since t: strictly later instances only
    rows = log.run == int(run["label"])
    t_run = log.t[rows]
    t_seen = first["items"][-1]["t"]
    window = {"t_after": t_seen, "t_before": t_run[15]}
    new = client.get(url, params=window).json()
    assert [i["t"] for i in new["items"]] == t_run[10:15].tolist()
    item = new["items"][0]
    assert item["features"] == dict(zip(log.feature_names, log.features[rows][10], strict=True))
    assert item["coefs"] is None
    # the plant's pose at that step, for drawing the vehicle on its path
    assert item["extra"]["plant_x"] == log.extra["plant_x"][rows][10]
    assert set(item["extra"]) == set(log.extra)
    with_coefs = client.get(url, params={"limit": 1, "coefs": True}).json()["items"][0]
    assert with_coefs["coefs"]["vx"] == log.coefs[rows][0, log.variables.index("vx")].tolist()
    assert client.get(f"/api/v1/instances/{item['id']}").json()["kpis"] == item["kpis"]


def test_statistics_are_the_spread_of_every_feature_and_kpi(client, log_file):
    import numpy as np
    import pytest

    dataset = upload(client, log_file)
    log = read_log(log_file)
    url = f"/api/v1/datasets/{dataset['id']}/statistics"
    stats = client.get(url).json()
    assert stats["instances"] == len(log)
    j = log.feature_names.index("input_vx")
    vx = stats["features"]["input_vx"]
    assert vx["min"] == pytest.approx(log.features[:, j].min())
    assert vx["median"] == pytest.approx(np.median(log.features[:, j]))
    assert vx["p99"] == pytest.approx(np.percentile(log.features[:, j], 99))
    solve_times = stats["kpis"][next(k for k in stats["kpis"] if k.endswith("solve_time"))]
    assert solve_times["max"] == pytest.approx(max(log.kpis["solve_time"]))
    assert set(stats["features"]) == set(log.feature_names)
    assert client.get(url).json() == stats  # the second answer is the cached one
    assert_error(client.get("/api/v1/datasets/987654/statistics"), 404, "dataset 987654")


def test_unknown_ids_are_404(client, log_file):
    dataset = upload(client, log_file)
    assert_error(client.get("/api/v1/datasets/999"), 404, "dataset 999")
    assert_error(client.get(f"/api/v1/datasets/{dataset['id']}/runs/999"), 404, "run 999")
    assert_error(client.get("/api/v1/datasets/999/runs"), 404, "dataset 999")
    assert_error(client.get("/api/v1/instances/123456"), 404, "instance 123456")
    assert_error(client.get("/api/v1/jobs/77"), 404, "job 77")
    assert_error(client.get("/api/v1/models/5"), 404, "model 5")
    assert_error(client.get("/api/v1/nowhere"), 404)


def test_bad_parameters_are_422(client):
    assert_error(client.get("/api/v1/datasets", params={"limit": 0}), 422, "limit")
    assert_error(client.get("/api/v1/datasets/abc"), 422, "dataset_id")


def test_bad_upload_is_refused_with_row_and_column_and_the_store_is_unchanged(client, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text(
        "run,t,input_vx,kpi_cost,kpi_solve_time\n0,0.0,1.0,2.0,0.01\n0,0.1,fast,2.0,0.01\n"
    )
    with bad.open("rb") as fh:
        response = client.post("/api/v1/uploads", files={"file": ("bad.csv", fh)}, headers=AUTH)
    assert_error(response, 422, "bad.csv", "row 2", "input_vx", "fast")
    assert client.get("/api/v1/datasets").json()["total"] == 0


def test_upload_form_fields_override_and_are_validated(client, tmp_path):
    good = tmp_path / "good.csv"
    good.write_text("t,input_vx,kpi_cost,kpi_solve_time,ol_vx_0,ol_vx_1\n0,1,2,0.01,1,1.1\n")
    fields = {"ol_step": "0.5", "sections": "1", "order": "1", "regions": "1"}
    dataset = upload(client, good, bounds=json.dumps({"vx": [0, 6]}), **fields)
    assert dataset["layout"]["horizon"] == 1.0 and dataset["bounds"] == {"vx": [0.0, 6.0]}
    with good.open("rb") as fh:
        response = client.post(
            "/api/v1/uploads",
            files={"file": ("good.csv", fh)},
            data={"order": "many"},
            headers=AUTH,
        )
    assert_error(response, 422, "order")
    assert_error(client.post("/api/v1/uploads", json={"file": "x"}, headers=AUTH), 422, "multipart")


def test_upload_over_the_limit_is_413(tmp_path, log_file):
    limit = log_file.stat().st_size // 2
    settings = api_settings(tmp_path, upload_max_bytes=limit)
    with TestClient(create_app(settings)) as small:
        with log_file.open("rb") as fh:
            response = small.post(
                "/api/v1/uploads", files={"file": (log_file.name, fh)}, headers=AUTH
            )
        assert_error(response, 413, str(limit))
        # streamed without a declared length: counted as it arrives
        body = b"--b\r\nContent-Disposition: form-data; name=file; filename=x.csv\r\n\r\n"
        chunks = iter([body, b"t" * (limit + 70_000), b"\r\n--b--\r\n"])
        response = small.post(
            "/api/v1/uploads",
            content=chunks,
            headers={**AUTH, "Content-Type": "multipart/form-data; boundary=b"},
        )
        assert_error(response, 413, str(limit))
        assert small.get("/api/v1/datasets").json()["total"] == 0


def test_writes_need_the_token(client, log_file):
    def post(headers):
        with log_file.open("rb") as fh:
            files = {"file": (log_file.name, fh)}
            return client.post("/api/v1/uploads", files=files, headers=headers)

    response = post({})
    assert_error(response, 401, "bearer token")
    assert response.headers["www-authenticate"] == "Bearer"
    assert_error(post({"Authorization": "Bearer wrong"}), 403, "not valid")
    assert_error(client.post("/api/v1/jobs/1/cancel"), 401)
    assert_error(client.post("/api/v1/simulations", json={"scenario": "avp"}), 401)
    assert_error(client.post("/api/v1/models", json={}), 401)
    assert client.get("/api/v1/datasets").json()["total"] == 0


def test_without_a_configured_token_writes_are_disabled(tmp_path, log_file):
    with TestClient(create_app(api_settings(tmp_path).model_copy(update={"api_token": None}))) as c:
        with log_file.open("rb") as fh:
            response = c.post("/api/v1/uploads", files={"file": ("a.parquet", fh)}, headers=AUTH)
        assert_error(response, 403, "EXAMPC_API_TOKEN")


def test_private_reads_need_the_token_and_the_token_is_never_logged(tmp_path, caplog):
    settings = api_settings(tmp_path, api_private_reads=True)
    assert TOKEN not in repr(settings)
    with TestClient(create_app(settings)) as c:
        assert_error(c.get("/api/v1/datasets"), 401)
        assert_error(c.get("/api/v1/datasets", headers={"Authorization": "Bearer x"}), 403)
        assert c.get("/api/v1/datasets", headers=AUTH).status_code == 200
        assert c.get("/api/v1/health").status_code == 200  # liveness stays open
    assert TOKEN not in caplog.text


def test_an_unexpected_failure_is_500_without_a_trace(tmp_path, caplog):
    app = create_app(api_settings(tmp_path))

    @app.get("/api/v1/explode")
    def explode():
        raise RuntimeError("secret internals")

    with TestClient(app, raise_server_exceptions=False) as c:
        response = c.get("/api/v1/explode")
    assert_error(response, 500, "internal error")
    assert "secret internals" not in response.text
    assert "secret internals" in caplog.text  # logged on the server side
