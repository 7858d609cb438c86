"""`exampc up`, as a new user runs it: everything starts, the demo is seeded, Ctrl-C stops it."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest

pytestmark = pytest.mark.slow

START_TIMEOUT_S = 420.0  # the tiny seed simulates and trains for real


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Up:
    """`exampc up` as a subprocess; its output collected line by line."""

    def __init__(self, data_dir, api_port, dashboard_port):
        env = {k: v for k, v in os.environ.items() if not k.startswith("EXAMPC_")}
        env["OMP_NUM_THREADS"] = "1"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "exampc.cli", "up", "--data-dir", str(data_dir),
             "--api-port", str(api_port), "--dashboard-port", str(dashboard_port),
             "--demo", "tiny"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, text: str, timeout: float = START_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.output:
            assert self.proc.poll() is None, f"exampc up exited early:\n{self.output}"
            assert time.monotonic() < deadline, f"no {text!r} after {timeout} s:\n{self.output}"
            time.sleep(0.5)

    def interrupt(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(timeout=60)


def _refused(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def test_up_seeds_serves_and_stops_cleanly_then_reuses_the_store(tmp_path):
    data = tmp_path / "data"
    api_port, dash_port = free_port(), free_port()
    up = Up(data, api_port, dash_port)
    try:
        up.wait_for("running; Ctrl-C stops everything")
        assert "demo seed done" in up.output, up.output
        token_file = data / "api-token"
        assert f"write token created in {token_file}" in up.output
        assert token_file.stat().st_mode & 0o777 == 0o600

        api = f"http://127.0.0.1:{api_port}/api/v1"
        assert httpx.get(f"{api}/health/ready").status_code == 200
        models = {m["kind"]: m for m in httpx.get(f"{api}/models").json()["items"]}
        assert {"approx_forest", "monitor_forest"} <= set(models)
        dataset = httpx.get(f"{api}/datasets").json()["items"][0]
        run = httpx.get(f"{api}/datasets/{dataset['id']}/runs").json()["items"][0]
        url = f"{api}/datasets/{dataset['id']}/runs/{run['id']}/instances"
        instance = httpx.get(url, params={"limit": 1}).json()["items"][0]

        plan = httpx.post(
            f"{api}/models/{models['approx_forest']['id']}/predictions",
            json={"instances": [instance["features"]]},
        )
        assert plan.status_code == 200, plan.text
        prediction = plan.json()["predictions"][0]
        assert set(prediction["coefs"]) == set(dataset["variables"])

        why = httpx.get(
            f"{api}/models/{models['monitor_forest']['id']}/explanations/instances/{instance['id']}"
        )
        assert why.status_code == 200, why.text
        for out in why.json()["outputs"]:
            total = out["base_value"] + sum(out["shap"].values())
            assert total == pytest.approx(out["prediction"], rel=1e-6, abs=1e-9)

        page = httpx.get(f"http://127.0.0.1:{dash_port}/")
        assert page.status_code == 200 and "_dash-renderer" in page.text

        # writes need the token the first start created
        refused = httpx.post(f"{api}/simulations", json={"scenario": "avp", "n": 1})
        assert refused.status_code == 401
    finally:
        code = up.interrupt()
    assert code == 0, up.output
    assert "stopped" in up.lines[-1]
    assert _refused(api_port) and _refused(dash_port)

    jobs_before = _count_jobs(data)
    again = Up(data, api_port, dash_port)
    try:
        again.wait_for("running; Ctrl-C stops everything", timeout=120)
        assert "demo seed is in place" in again.output
        assert "write token created" not in again.output
        assert _count_jobs(data) == jobs_before
    finally:
        assert again.interrupt() == 0, again.output


def _count_jobs(data) -> int:
    import sqlite3

    with sqlite3.connect(data / "exampc.db") as db:
        return db.execute("select count(*) from jobs").fetchone()[0]
