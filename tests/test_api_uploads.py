"""API uploads of logs as other NMPC tools write them, and bad input refused by name with
the store unchanged: corrupt Parquet, a JSON-lines line that is not JSON, two files, a
file name holding a path, odd names, an unknown tuning."""

from __future__ import annotations

import json

import numpy as np
from fixtures_api import AUTH, client_fixture, log_file_fixture, upload  # noqa: F401
from test_api_datasets import assert_error
from test_ingest import shooting_frame


def post(client, filename: str, content: bytes, **fields):
    return client.post(
        "/api/v1/uploads", files={"file": (filename, content)}, data=fields, headers=AUTH
    )


def assert_nothing_stored(client) -> None:
    assert client.get("/api/v1/datasets").json()["total"] == 0


def test_a_multiple_shooting_log_gets_a_layout_and_says_why(client, tmp_path):
    frame, _ = shooting_frame()
    content = frame.to_csv(index=False).encode()
    dataset = upload_bytes(client, "shooting.csv", content, ol_step="0.1")
    assert dataset["layout"] == {"horizon": 1.0, "sections": 2, "order": 3, "regions": 2}
    assert dataset["meta"]["layout_choice"].startswith("sections=2, order=3")
    assert dataset["meta"]["ol_sampling"]["a"]["held"] is True
    assert dataset["meta"]["fit_rms_max"]["a"] > 0
    # the same file with the user's layout that cannot fit: refused with one that can
    refused = post(client, "shooting.csv", content, ol_step="0.1", sections="3", order="4")
    assert_error(refused, 422, "shooting.csv", "11 samples: try sections=2, order=3")
    # stated as points (held = []), the control's samples are 0 ... T_H - step
    points = upload_bytes(client, "shooting.csv", content, ol_step="0.1", held="[]", horizon="1")
    assert points["meta"]["ol_sampling"]["a"]["held"] is False
    assert points["meta"]["fit_rms_max"]["a"] < dataset["meta"]["fit_rms_max"]["a"]
    assert client.get("/api/v1/datasets").json()["total"] == 2


def upload_bytes(client, filename: str, content: bytes, **fields) -> dict:
    response = post(client, filename, content, **fields)
    assert response.status_code == 201, response.text
    return response.json()


def test_corrupt_parquet_bytes_are_refused(client, log_file):
    good = log_file.read_bytes()
    middle = len(good) // 2
    broken = (
        good[:middle] + bytes(b ^ 0xFF for b in good[middle : middle + 64]) + good[middle + 64 :]
    )
    for name, content in (
        ("cut.parquet", good[: len(good) // 3]),
        ("flipped.parquet", broken),
        ("text.parquet", b"run,t\n0,0\n"),
        ("footer.parquet", good[:-12] + bytes(8) + good[-4:]),
    ):
        assert_error(post(client, name, content), 422, f"{name}: not a readable Parquet file")
    assert_nothing_stored(client)


def test_a_json_lines_line_that_is_not_json_is_refused_with_its_row(client):
    good = '{"t": 0.0, "input_x": 1.0, "kpi_cost": 2.0, "kpi_solve_time": 0.01}\n'
    for bad, what in (('{"t": 0.1, "input_x": ', "is not a JSON object"), ("[1, 2]", "JSON")):
        response = post(client, "log.jsonl", (good + good.replace("0.0", "0.05") + bad).encode())
        assert_error(response, 422, "log.jsonl, row 3", what)
    assert_nothing_stored(client)


def test_two_files_in_one_upload_are_refused(client):
    files = [("file", ("a.csv", b"t\n0\n")), ("file", ("b.csv", b"t\n0\n"))]
    response = client.post("/api/v1/uploads", files=files, headers=AUTH)
    assert_error(response, 422, "one log file per upload")
    other_field = {"file": ("a.csv", b"t\n0\n"), "extra": ("b.csv", b"t\n0\n")}
    response = client.post("/api/v1/uploads", files=other_field, headers=AUTH)
    assert_error(response, 422, "one log file per upload")
    twice = client.post(
        "/api/v1/uploads",
        files={"file": ("a.csv", b"t\n0\n")},
        data={"sections": ["2", "3"]},
        headers=AUTH,
    )
    assert_error(twice, 422, "'sections' is given more than once")
    assert_nothing_stored(client)


def test_names_with_quotes_sql_and_unicode_are_kept_as_given(client, log_file):
    names = [
        "Robert'); DROP TABLE datasets;--",
        'réacteur "CSTR" — 反応器 ∂x/∂t',
        "x' OR '1'='1",
    ]
    stored = [upload_bytes(client, "log.parquet", log_file.read_bytes(), name=n) for n in names]
    assert [d["name"] for d in stored] == names
    listed = client.get("/api/v1/datasets").json()
    assert listed["total"] == 3 and sorted(d["name"] for d in listed["items"]) == sorted(names)
    # a file name of quotes and unicode, and a feature column named in unicode
    csv = 't,input_température,"input_a\'b",kpi_cost,kpi_solve_time\n0,1,2,3,0.01\n'
    dataset = upload_bytes(client, "journal d'été ☀.csv", csv.encode())
    assert dataset["source"] == "journal d'été ☀.csv" and dataset["name"] == "journal d'été ☀"
    assert dataset["feature_names"] == ["input_température", "input_a'b"]
    run = client.get(f"/api/v1/datasets/{dataset['id']}/runs").json()["items"][0]
    url = f"/api/v1/datasets/{dataset['id']}/runs/{run['id']}/instances"
    assert client.get(url).json()["items"][0]["features"] == {
        "input_température": 1.0,
        "input_a'b": 2.0,
    }
    # control characters are refused, the store as it was
    response = post(client, "log.parquet", log_file.read_bytes(), name="two\nlines")
    assert_error(response, 422, "the dataset name 'two\\nlines' holds control characters")
    assert client.get("/api/v1/datasets").json()["total"] == 4


def test_an_unknown_avp_tuning_is_refused_before_a_job_is_queued(client):
    response = client.post(
        "/api/v1/simulations", json={"scenario": "avp", "tuning": "fastest"}, headers=AUTH
    )
    assert_error(response, 422, "tuning", "'fastest'", "baseline", "lateral", "speed")
    assert client.get("/api/v1/jobs").json()["total"] == 0
    taken = client.post(
        "/api/v1/simulations", json={"scenario": "avp", "tuning": "speed"}, headers=AUTH
    )
    assert taken.status_code == 202, taken.text


def test_json_form_fields_are_checked(client):
    frame, _ = shooting_frame()
    content = frame.to_csv(index=False).encode()
    assert_error(
        post(client, "s.csv", content, held='{"a": 1}'), 422, 'held must be JSON such as ["u"]'
    )
    assert_error(post(client, "s.csv", content, ol_steps="[0.1]"), 422, "ol_steps must be JSON")
    response = post(client, "s.csv", content, ol_step="0.1", ol_steps=json.dumps({"q": 0.2}))
    assert_error(response, 422, "ol_steps names 'q', which is not one of ['p', 'v', 'a']")
    assert_nothing_stored(client)
    times = json.dumps({"p": np.linspace(0, 1, 11).tolist()})
    dataset = upload_bytes(client, "s.csv", content, ol_step="0.1", ol_times=times)
    assert dataset["meta"]["ol_sampling"]["p"]["times"][-1] == 1.0
