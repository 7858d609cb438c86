"""The API as a real uvicorn process (`exampc api`) on a free port, used over HTTP by httpx."""

from __future__ import annotations

import httpx
import pytest
from exampc.config import Settings
from fixtures_api import AUTH, TOKEN, log_file_fixture, run_jobs, served_api  # noqa: F401

from exampc.ingest import read_log


@pytest.mark.slow  # starts a server process: imports torch, shap, sklearn (~10-30 s here)
def test_exampc_api_serves_uploads_training_and_forecasts_over_http(tmp_path, log_file):
    log = read_log(log_file)
    served = served_api(tmp_path, "--access-log")
    with served as (base, output), httpx.Client(base_url=base, timeout=30) as http:
        assert base.startswith("http://127.0.0.1:")  # loopback by default
        assert http.get("/openapi.json").json()["info"]["title"] == "ExAMPC"
        assert http.get("/docs").status_code == 200
        with log_file.open("rb") as fh:
            refused = http.post(
                "/api/v1/uploads",
                files={"file": (log_file.name, fh)},
                headers={"Authorization": "Bearer wrong"},
            )
        assert refused.status_code == 403 and refused.json()["error"]["status"] == 403
        with log_file.open("rb") as fh:
            created = http.post(
                "/api/v1/uploads", files={"file": (log_file.name, fh)}, headers=AUTH
            )
        assert created.status_code == 201, created.text
        dataset = created.json()
        assert dataset["n_instances"] == len(log)

        body = {"dataset_id": dataset["id"], "target": "kpi", "algo": "forest"}
        job = http.post("/api/v1/models", json=body, headers=AUTH).json()
        # a worker in this process writes the store while the server reads it
        run_jobs(Settings(data_dir=tmp_path, poll_s=0.05))
        job = http.get(f"/api/v1/jobs/{job['id']}").json()
        assert job["status"] == "done" and job["done"] == job["total"] == 1
        (model_id,) = job["result"]["model_ids"]

        x = dict(zip(log.feature_names, log.features[0].tolist(), strict=True))
        forecast = http.post(f"/api/v1/models/{model_id}/forecasts", json={"instances": [x]})
        assert forecast.status_code == 200
        assert set(forecast.json()["forecasts"][0]["kpis"]) == {
            "kpi_cost",
            "kpi_solve_time",
            "kpi_solve_cpu",  # a default KPI wherever the log has it on every row
            "kpi_sqp_iter",
        }
        missing = http.get("/api/v1/models/9999")
        assert missing.status_code == 404 and "model 9999" in missing.json()["error"]["message"]
        printed = output()
    assert "POST /api/v1/uploads" in printed  # the access log asked for is on ...
    assert TOKEN not in printed  # ... and never shows the token


@pytest.mark.slow
def test_several_api_processes_share_the_port_and_stop_together(tmp_path):
    import psutil

    with served_api(tmp_path, "--workers", "2") as (base, output):
        port = int(base.rsplit(":", 1)[1])
        parent = next(
            p
            for p in psutil.process_iter(["cmdline"])
            if f"--port {port}" in " ".join(p.info["cmdline"] or [])
        )
        servers = [
            c for c in parent.children(recursive=True) if "spawn_main" in " ".join(c.cmdline())
        ]
        assert len(servers) == 2
        # 16 keep-alive connections: the kernel spreads them over both processes' sockets
        # (all on one would happen once in 30 000 runs)
        clients = [httpx.Client(base_url=base, timeout=10) for _ in range(16)]
        try:
            for http in clients:
                assert http.get("/api/v1/health").json() == {"status": "ok"}
            for server in servers:
                held = [
                    c
                    for c in server.net_connections()
                    if c.status == "ESTABLISHED" and c.laddr.port == port
                ]
                assert held, f"API process {server.pid} was given no connection"
        finally:
            for http in clients:
                http.close()
        printed = output()  # SIGTERM to `exampc api`
    assert printed.count("Started server process") == 2
    _, alive = psutil.wait_procs(servers, timeout=20)
    assert not alive  # no server process outlives `exampc api`


def test_a_server_process_hands_the_gil_over_quickly(tmp_path, monkeypatch):
    # the live append waits for the GIL behind the reads of the live page (bench_live.py)
    import sys

    from exampc.backend.app import GIL_SWITCH_S, served_app
    from exampc.store.db import open_store

    monkeypatch.setenv("EXAMPC_DATA_DIR", str(tmp_path))
    open_store(f"sqlite:///{tmp_path / 'exampc.db'}").close()  # what `exampc api` does first
    before = sys.getswitchinterval()
    try:
        served_app()
        assert sys.getswitchinterval() == pytest.approx(GIL_SWITCH_S) and GIL_SWITCH_S < before
    finally:
        sys.setswitchinterval(before)
