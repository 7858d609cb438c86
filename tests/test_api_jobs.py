"""API: simulation campaigns and trainings become jobs; jobs are listed, read and cancelled."""

from __future__ import annotations

import pytest
from exampc.workers.jobs import JobLost, claim, heartbeat
from fixtures_api import (
    AUTH,
    client_fixture,  # noqa: F401
    log_file_fixture,  # noqa: F401
    upload,
)
from test_api_datasets import assert_error


def test_a_campaign_request_queues_a_campaign_job(client):
    body = {"scenario": "avp", "count": 3, "duration": 4.0, "seed": 7, "name": "laps"}
    response = client.post("/api/v1/simulations", json=body, headers=AUTH)
    assert response.status_code == 202, response.text
    job = response.json()
    assert job["kind"] == "campaign" and job["status"] == "queued"
    assert job["params"] == {
        "scenario": "avp",
        "n": 3,
        "duration": 4.0,
        "seed": 7,
        "name": "laps",
    }
    assert client.get(f"/api/v1/jobs/{job['id']}").json() == job


def test_bad_campaign_requests_are_422(client):
    def post(body):
        return client.post("/api/v1/simulations", json=body, headers=AUTH)

    assert_error(post({"scenario": "boat"}), 422, "scenario")
    assert_error(post({"scenario": "avp", "count": 0}), 422, "count")
    assert_error(post({"scenario": "avp", "duration": -1}), 422, "duration")
    assert_error(post({"scenario": "avp", "colour": "red"}), 422, "colour")
    assert client.get("/api/v1/jobs").json()["total"] == 0


def oval_csv(radius: float = 150.0, straight: float = 400.0, width: float = 6.0) -> str:
    """A closed track in the public layout: two straights joined by half circles."""
    import numpy as np

    rows = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"]
    for x in np.arange(0.0, straight, 10.0):
        rows.append(f"{x:.3f},{-radius:.3f},{width},{width}")
    for a in np.linspace(-np.pi / 2, np.pi / 2, 48, endpoint=False):
        rows.append(f"{straight + radius * np.cos(a):.3f},{radius * np.sin(a):.3f},{width},{width}")
    for x in np.arange(straight, 0.0, -10.0):
        rows.append(f"{x:.3f},{radius:.3f},{width},{width}")
    for a in np.linspace(np.pi / 2, 3 * np.pi / 2, 48, endpoint=False):
        rows.append(f"{radius * np.cos(a):.3f},{radius * np.sin(a):.3f},{width},{width}")
    return "\n".join(rows) + "\n"


def test_a_racing_campaign_takes_a_built_in_track_or_a_track_file(client):
    def post(body):
        return client.post("/api/v1/simulations", json=body, headers=AUTH)

    builtin = post({"scenario": "racing", "count": 2, "track": "builtin:4"})
    assert builtin.status_code == 202, builtin.text
    assert builtin.json()["params"]["track"] == "builtin:4"
    circuit = post({"scenario": "racing", "count": 2, "track": "circuit:3"})
    assert circuit.status_code == 202, circuit.text
    assert circuit.json()["params"]["track"] == "circuit:3"
    text = oval_csv()
    on_file = post({"scenario": "racing", "track_csv": text, "duration": 2.0})
    assert on_file.status_code == 202, on_file.text
    assert on_file.json()["params"]["track_csv"] == text
    jobs = client.get("/api/v1/jobs").json()["total"]
    negative = text.replace("6.0,6.0\n", "6.0,-2.0\n", 1)
    assert_error(post({"scenario": "racing", "track_csv": negative}), 422, "negative", "row")
    assert_error(post({"scenario": "racing", "track": "monza"}), 422, "builtin:<seed>")
    assert_error(post({"scenario": "racing", "track": "circuit:x"}), 422, "circuit:<seed>")
    assert_error(post({"scenario": "avp", "track": "builtin"}), 422, "avp", "track")
    assert client.get("/api/v1/jobs").json()["total"] == jobs  # nothing queued for those


def test_jobs_are_listed_newest_first_and_filtered(client, log_file):
    dataset = upload(client, log_file)
    for _ in range(3):
        client.post("/api/v1/simulations", json={"scenario": "avp"}, headers=AUTH)
    train = {"dataset_id": dataset["id"], "target": "kpi", "algo": "forest"}
    assert client.post("/api/v1/models", json=train, headers=AUTH).status_code == 202
    jobs = client.get("/api/v1/jobs", params={"limit": 2}).json()
    assert jobs["total"] == 4 and [j["kind"] for j in jobs["items"]] == ["train", "campaign"]
    ids = [j["id"] for j in jobs["items"]]
    assert ids == sorted(ids, reverse=True)
    assert client.get("/api/v1/jobs", params={"kind": "campaign"}).json()["total"] == 3
    assert client.get("/api/v1/jobs", params={"status": "done"}).json()["total"] == 0


def test_cancel_stops_a_queued_job_and_takes_a_running_one_from_its_worker(client):
    store = client.app.state.store
    running = client.post("/api/v1/simulations", json={"scenario": "avp"}, headers=AUTH).json()
    queued = client.post("/api/v1/simulations", json={"scenario": "avp"}, headers=AUTH).json()
    ctx = claim(store, "test-worker", stale_after_s=60)
    assert ctx.job_id == running["id"]
    assert client.get(f"/api/v1/jobs/{running['id']}").json()["status"] == "running"

    for job in (queued, running):
        stopped = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=AUTH).json()
        assert stopped["status"] == "cancelled" and stopped["finished_at"] is not None
    with pytest.raises(JobLost):
        heartbeat(ctx)  # the worker learns it no longer holds the job
    assert claim(store, "another", stale_after_s=0) is None  # no worker takes either again

    again = client.post(f"/api/v1/jobs/{running['id']}/cancel", headers=AUTH)
    assert_error(again, 409, "cancelled")
    assert_error(client.post("/api/v1/jobs/999/cancel", headers=AUTH), 404, "job 999")
