"""The bearer token guards what it must, and only the client knows it.

The endpoints are enumerated from the app's routes (its OpenAPI document), so one added
later is held to the same rules without a change here: every operation other than a GET
and the compute endpoints (COMPUTE_PATHS: POSTs that answer without writing) is a write,
and refuses a missing token (401) and a wrong one (403); with EXAMPC_API_PRIVATE_READS
every operation but health does.
"""

from __future__ import annotations

import logging
import re

import pytest
from exampc.backend.app import create_app
from fastapi.testclient import TestClient
from fixtures_api import (
    AUTH,
    COMPUTE_PATHS,
    TOKEN,
    api_settings,
    log_file_fixture,  # noqa: F401
    run_jobs,
    upload,
)

WRONG = {"Authorization": f"Bearer {TOKEN}x"}  # the real token as a prefix: a log of it shows
HEALTH = "/api/v1/health"


def operations(app) -> list[tuple[str, str]]:
    """(method, path with every {id} set to 1) of every API operation of app: its route
    table as the app publishes it (FastAPI keeps included routers unexpanded in app.routes)."""
    return [
        (method.upper(), re.sub(r"\{[^}]+\}", "1", path))
        for path, methods in app.openapi()["paths"].items()
        for method in methods
    ]


def _is_write(method: str, path: str) -> bool:
    compute = {re.sub(r"\{[^}]+\}", "1", p) for p in COMPUTE_PATHS}
    return method != "GET" and path not in compute


def _assert_refused(client, method: str, path: str) -> None:
    missing = client.request(method, path)
    assert missing.status_code == 401, (method, path, missing.text)
    assert missing.headers["WWW-Authenticate"] == "Bearer"
    wrong = client.request(method, path, headers=WRONG)
    assert wrong.status_code == 403, (method, path, wrong.text)
    assert TOKEN not in wrong.text
    # with the token the request gets past the check (to a 404, 422 or an answer)
    right = client.request(method, path, headers=AUTH)
    assert right.status_code not in (401, 403), (method, path, right.text)


@pytest.fixture(scope="module", name="client")
def client_fixture(tmp_path_factory):
    """The API on one store for the module: nothing here depends on what another test wrote."""
    with TestClient(create_app(api_settings(tmp_path_factory.mktemp("store")))) as client:
        yield client


@pytest.fixture(name="private")
def private_fixture(tmp_path):
    with TestClient(create_app(api_settings(tmp_path, api_private_reads=True))) as client:
        yield client


def test_the_routes_hold_writes_reads_and_compute_endpoints(client):
    ops = operations(client.app)
    writes = [op for op in ops if _is_write(*op)]
    assert ("POST", "/api/v1/uploads") in writes and ("POST", "/api/v1/models") in writes
    assert ("POST", "/api/v1/models/1/predictions") not in writes
    compute = {re.sub(r"\{[^}]+\}", "1", p) for p in COMPUTE_PATHS}
    assert compute <= {path for method, path in ops if method == "POST"}  # none stale


def test_every_write_refuses_a_missing_or_wrong_token(client):
    writes = [op for op in operations(client.app) if _is_write(*op)]
    for method, path in writes:
        _assert_refused(client, method, path)


def test_reads_and_compute_endpoints_are_open_by_default(client):
    for method, path in operations(client.app):
        if not _is_write(method, path):
            answer = client.request(method, path)
            assert answer.status_code not in (401, 403), (method, path, answer.text)


def test_private_reads_need_the_token_everywhere_but_health(private):
    for method, path in operations(private.app):
        if path.startswith(HEALTH):
            assert private.request(method, path).status_code in (200, 503)
        else:
            _assert_refused(private, method, path)


@pytest.mark.parametrize(
    ("name", "stored"),
    [
        ("../../x.parquet", "x.parquet"),
        ("..\\..\\x.parquet", "x.parquet"),
        ("/etc/x.parquet", "x.parquet"),
        ("../../x", "x"),  # no format in the name: refused, under the safe name
        ("../..", "upload"),
    ],
)
def test_an_upload_named_with_a_path_is_stored_under_a_safe_name(client, log_file, name, stored):
    with log_file.open("rb") as fh:
        answer = client.post("/api/v1/uploads", files={"file": (name, fh)}, headers=AUTH)
    if "." in stored:
        assert answer.status_code == 201, answer.text
        dataset = answer.json()
        assert dataset["source"] == stored
        assert "/" not in dataset["name"] and ".." not in dataset["name"]
    else:
        assert answer.status_code == 422, answer.text
        assert answer.json()["error"]["message"].startswith(f"{stored}: unknown format")


def test_the_token_never_reaches_a_log(client, log_file, caplog):
    caplog.set_level(logging.DEBUG)  # every logger, every level
    dataset_id = upload(client, log_file)["id"]
    client.post("/api/v1/uploads", files={"file": ("a.csv", b"t\n1\n")}, headers=WRONG)
    body = {"dataset_id": dataset_id, "target": "kpi", "algo": "forest", "trees": 2}
    job = client.post("/api/v1/models", json=body, headers=AUTH).json()
    client.post("/api/v1/models", json=body, headers=WRONG)
    client.post("/api/v1/models", json={"dataset_id": "not a number"}, headers=AUTH)
    client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=WRONG)
    run_jobs(client.app.state.settings)
    assert client.get(f"/api/v1/jobs/{job['id']}").json()["status"] == "done"
    assert caplog.records  # the levels asked for were logged at all
    assert TOKEN not in caplog.text
