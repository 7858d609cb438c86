"""Request limits: a JSON body over `json_max_bytes` gets 413 (declared or streamed), a
prediction or lookahead asking for more than `max_instance_times` instances x times 422;
both name the limit. Uploads keep their own limit."""

from __future__ import annotations

import pytest
from exampc.backend.app import create_app
from fastapi.testclient import TestClient
from fixtures_api import AUTH, api_settings, log_file_fixture, upload  # noqa: F401
from test_api_datasets import assert_error

JSON_LIMIT = 2000  # bytes
CAP = 12  # instances x times
JSON = {**AUTH, "Content-Type": "application/json"}


@pytest.fixture(name="small")
def small_fixture(tmp_path):
    """The API with small limits on an empty store."""
    settings = api_settings(tmp_path, json_max_bytes=JSON_LIMIT, max_instance_times=CAP)
    with TestClient(create_app(settings)) as client:
        yield client


def _training(size: int) -> bytes:
    """A valid training request padded with blanks to more than size bytes."""
    return b'{"dataset_id": 1, "target": "kpi", "algo": "forest"' + b" " * size + b"}"


def test_a_json_body_over_the_limit_is_refused_before_it_is_read(small):
    answer = small.post("/api/v1/models", content=_training(JSON_LIMIT), headers=JSON)
    assert_error(answer, 413, f"limit of {JSON_LIMIT} bytes", "EXAMPC_JSON_MAX_BYTES")


def test_a_streamed_body_is_counted_as_it_comes(small):
    body = _training(JSON_LIMIT)
    chunks = (body[i : i + 500] for i in range(0, len(body), 500))  # no Content-Length
    answer = small.post("/api/v1/models", content=chunks, headers=JSON)
    assert_error(answer, 413, f"limit of {JSON_LIMIT} bytes")


def test_a_body_within_the_limit_reaches_the_endpoint(small):
    body = _training(JSON_LIMIT // 2)
    answer = small.post("/api/v1/models", content=body, headers=JSON)
    assert_error(answer, 404, "dataset 1")


def test_uploads_keep_their_own_limit(small, log_file):
    assert log_file.stat().st_size > JSON_LIMIT
    assert upload(small, log_file)["n_instances"] > 0


@pytest.mark.parametrize(
    ("instances", "times", "allowed"),
    [(3, 4, True), (1, CAP, True), (3, 5, False), (CAP + 1, 1, False)],
)
def test_predictions_are_capped_in_instances_times_times(small, instances, times, allowed):
    body = {"instances": [{"a": 1.0}] * instances, "times": [0.1 * k for k in range(times)]}
    answer = small.post("/api/v1/models/7/predictions", json=body)
    if allowed:
        assert_error(answer, 404, "model 7")  # past the cap check: no such model
    else:
        message = f"{instances} instances x {times} times = {instances * times} values"
        assert_error(answer, 422, message, f"at most {CAP}", "EXAMPC_MAX_INSTANCE_TIMES")


def test_the_default_points_count_against_the_cap(small):
    body = {"instances": [{"a": 1.0}], "points": CAP + 1}
    assert_error(small.post("/api/v1/models/7/predictions", json=body), 422, f"{CAP + 1} times")


def test_lookaheads_are_capped_in_instances_times_times(small):
    url = "/api/v1/models/7/lookahead"
    body = {"approx_id": 8, "instances": [{"a": 1.0}] * 4, "times": [0.5, 1.0, 1.5, 2.0]}
    assert_error(small.post(url, json=body), 422, "4 instances x 4 times = 16 values")
    assert_error(small.post(url, json={**body, "times": [0.5, 1.0, 1.5]}), 404, "model 7")
