"""Fixtures of the API tests: a real store in a temporary directory, a log file, trained models.

The log is a short real AVP campaign (the NMPC driving the plant, 4 scenarios
of 3 s), simulated once per session and written as Parquet in the upload
format; the models are trained from it by the real `train` job kind run by a
real worker.
"""

from __future__ import annotations

import fcntl
import os
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from exampc.backend.app import create_app
from exampc.config import Settings
from fastapi.testclient import TestClient

from exampc.scenarios.avp import run_campaign

TOKEN = "test-token-5d1c"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# POST endpoints that compute an answer and write nothing: open to readers like the GETs
COMPUTE_PATHS = (
    "/api/v1/models/{model_id}/predictions",
    "/api/v1/models/{model_id}/forecasts",
    "/api/v1/models/{model_id}/lookahead",
    "/api/v1/models/{model_id}/explanations",
    "/api/v1/formulas/{formula_id}/region",
)


def api_settings(data_dir: Path, **extra) -> Settings:
    return Settings(data_dir=data_dir, api_token=TOKEN, poll_s=0.05, **extra)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="session", name="log_file")
def log_file_fixture(tmp_path_factory) -> Path:
    """A 4-run AVP closed-loop log in the upload format (Parquet with its metadata),
    simulated once a test run: under pytest-xdist the first process to ask writes it,
    under a lock, into the folder all processes share, and the others read it."""
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # xdist's own
    path = shared / "avp-log.parquet"
    with (shared / "avp-log.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            partial = path.with_suffix(".partial")
            run_campaign(4, 3.0, seed=0).write_parquet(partial)
            os.replace(partial, path)
    return path


@pytest.fixture(name="client")
def client_fixture(tmp_path) -> TestClient:
    """The API on an empty store in tmp_path, token TOKEN."""
    with TestClient(create_app(api_settings(tmp_path))) as test_client:
        yield test_client


def upload(client: TestClient, path: Path, **fields) -> dict:
    with path.open("rb") as fh:
        response = client.post(
            "/api/v1/uploads", files={"file": (path.name, fh)}, data=fields, headers=AUTH
        )
    assert response.status_code == 201, response.text
    return response.json()


@dataclass
class Trained:
    """A store holding one uploaded dataset and the models trained from it."""

    client: TestClient
    settings: Settings
    dataset_id: int
    approx_id: int
    monitor_id: int
    symbolic_id: int


def run_jobs(settings: Settings) -> None:
    """Run every queued job with a real worker, until none is waiting."""
    from exampc.store.db import open_store
    from exampc.workers.worker import Worker

    Worker(open_store(settings.url), settings).run(once=True)


def train_via_api(client: TestClient, settings: Settings, **body) -> list[int]:
    """POST a training, run it, return the ids of the models it stored."""
    response = client.post("/api/v1/models", json=body, headers=AUTH)
    assert response.status_code == 202, response.text
    job_id = response.json()["id"]
    run_jobs(settings)
    job = client.get(f"/api/v1/jobs/{job_id}").json()
    assert job["status"] == "done", job
    return job["result"]["model_ids"]


@pytest.fixture(scope="module", name="trained")
def trained_fixture(tmp_path_factory, log_file) -> Trained:
    settings = api_settings(tmp_path_factory.mktemp("store"))
    with TestClient(create_app(settings)) as test_client:
        dataset_id = upload(test_client, log_file)["id"]
        common = {"dataset_id": dataset_id, "epochs": 5}
        (approx_id,) = train_via_api(
            test_client, settings, target="trajectory", algo="forest", **common
        )
        (monitor_id,) = train_via_api(test_client, settings, target="kpi", algo="forest", **common)
        (symbolic_id,) = train_via_api(
            test_client, settings, target="kpi", algo="symbolic", kpis=["solve_time"], **common
        )
        yield Trained(test_client, settings, dataset_id, approx_id, monitor_id, symbolic_id)


@contextmanager
def served_api(data_dir: Path, *args: str, **env: str):
    """`exampc api [args]` as a real uvicorn process on a free loopback port.

    Yields (base URL, output): output() stops the server and returns what it printed.
    """
    port = free_port()
    environ = {
        **os.environ,
        "EXAMPC_DATA_DIR": str(data_dir),
        "EXAMPC_API_TOKEN": TOKEN,
        "OMP_NUM_THREADS": "1",
        **env,
    }
    process = subprocess.Popen(
        [sys.executable, "-m", "exampc.cli", "api", "--port", str(port), *args],
        env=environ,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if process.poll() is not None:
                raise RuntimeError(f"exampc api exited: {process.stdout.read().decode()}")
            try:
                if httpx.get(f"{base}/api/v1/health/ready", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("exampc api did not become ready within 60 s")
            time.sleep(0.2)

        def output() -> str:
            process.terminate()
            return process.communicate(timeout=20)[0].decode()

        yield base, output
    finally:
        if process.poll() is None:
            process.terminate()
            process.wait(timeout=20)
