"""Live runs against a real `exampc api` process: the API killed (SIGKILL) in the middle of a
stream and started again loses no instance and stores none twice; the example script drives
our own NMPC through a live run as an outside controller would."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest
from fixtures_api import TOKEN, free_port, served_api
from test_live import DECLARATION, pendulum_row

from exampc.client import LiveRun

pytestmark = pytest.mark.slow  # API processes started, killed and started again

ROOT = Path(__file__).resolve().parents[1]
READY_S = 120.0  # s an API process may take to start on a loaded machine


def start_api(data_dir: Path, port: int) -> subprocess.Popen:
    env = {**os.environ, "EXAMPC_DATA_DIR": str(data_dir), "EXAMPC_API_TOKEN": TOKEN}
    return subprocess.Popen(
        [sys.executable, "-m", "exampc.cli", "api", "--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def test_a_stream_survives_the_api_killed_and_started_again(tmp_path):
    port = free_port()
    servers = [start_api(tmp_path, port)]
    base = f"http://127.0.0.1:{port}"
    total, kill_at = 150, 40
    sent = threading.Event()

    def kill_and_restart():
        sent.wait()
        servers[0].send_signal(signal.SIGKILL)  # mid-stream: the client sends back to back
        servers[0].wait()
        servers.append(start_api(tmp_path, port))

    killer = threading.Thread(target=kill_and_restart)
    killer.start()
    try:
        run = LiveRun(base, TOKEN, DECLARATION, label="kill", timeout=2.0, retry_for=READY_S)
        answers = []
        for k in range(total):
            answers.append(run.send_rows([pendulum_row(k)]))
            if k == kill_at:
                sent.set()
        killer.join()
        assert [a["next_seq"] for a in answers] == list(range(1, total + 1))
        # every instance once, in order, with what was sent
        path = f"/api/v1/datasets/{run.dataset['id']}/runs/{run.run_id}/instances"
        stored = httpx.get(base + path, params={"limit": 1000}).json()["items"]
        assert [i["step"] for i in stored] == list(range(total))
        assert [i["t"] for i in stored] == [pendulum_row(k)["t"] for k in range(total)]
        assert len(servers) == 2 and servers[0].returncode == -signal.SIGKILL
    finally:
        sent.set()
        killer.join()
        for server in servers:
            if server.poll() is None:
                server.terminate()
                server.wait(timeout=30)


def test_the_example_drives_our_nmpc_through_a_live_run(tmp_path):
    with served_api(tmp_path) as (base, _):
        command = [sys.executable, str(ROOT / "examples" / "live_nmpc.py")]
        options = ["--url", base, "--token", TOKEN, "--duration", "0.5"]
        done = subprocess.run(
            command + options, capture_output=True, text=True, timeout=600, cwd=ROOT
        )
        assert done.returncode == 0, done.stderr
        lines = done.stdout.splitlines()
        steps = [line for line in lines if line.startswith("seq ")]
        assert len(steps) == 10  # 0.5 s at the AVP's 50 ms
        assert lines[-1].endswith("10 instances stored")
        datasets = httpx.get(f"{base}/api/v1/datasets").json()["items"]
        (dataset,) = datasets
        assert dataset["source"] == "declared" and dataset["n_instances"] == 10
        runs = httpx.get(f"{base}/api/v1/datasets/{dataset['id']}/runs").json()["items"]
        assert runs[0]["live"] is False
        path = f"/api/v1/datasets/{dataset['id']}/runs/{runs[0]['id']}/instances"
        stored = httpx.get(base + path, params={"coefs": True}).json()["items"]
        assert [i["step"] for i in stored] == list(range(10))
        assert set(stored[0]["coefs"]) == set(dataset["variables"])
        solve_ms = [line.split("solve")[1].split("ms")[0].strip() for line in steps]
        assert solve_ms == [f"{1000 * i['kpis']['solve_time']:.1f}" for i in stored]


def test_the_client_s_own_connection_sends_numpy_values_names_non_finite_and_reconnects(
    tmp_path,
):
    import socket

    import numpy as np
    import pytest

    from exampc.client import LiveRunError

    with served_api(tmp_path) as (base, _):
        run = LiveRun(base, TOKEN, DECLARATION, label="own", retry_for=0.0)
        row = pendulum_row(0)
        assert isinstance(row["input_angle"], np.float64)  # numpy scalars, as sent
        assert run.send_rows([row])["next_seq"] == 1
        for value, said in ((float("inf"), "holds inf"), (np.nan, "holds nan")):
            with pytest.raises(LiveRunError) as refused:
                run.send_rows([{**pendulum_row(1), "kpi_cost": value}])
            assert refused.value.status == 422
            assert "seq 1 (row 1), column 'kpi_cost'" in refused.value.message
            assert said in refused.value.message.lower()
        # the kept-alive connection dies under the client (a server or proxy closed it while
        # idle): the next request opens a new one at once, without waiting to retry
        run.http.connection.sock.shutdown(socket.SHUT_RDWR)
        assert run.send_rows([pendulum_row(1)])["next_seq"] == 2
        assert run.alerts(after_seq=-1) == []  # a query string sent right: no monitor, none
        assert run.finish("done")["live"] is False
