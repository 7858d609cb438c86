"""Fixtures of the dashboard's browser tests: the real API as a uvicorn process on a store
seeded with a real small AVP campaign (the NMPC in closed loop, two tunings) and models
trained from it by the real `train` job kind, the dashboard as an `exampc dashboard`
process, and Debian's headless Chromium driven by Selenium.

`python tests/fixtures_dashboard.py DIR` seeds DIR and serves API and dashboard until
interrupted, to look at the pages by hand.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

TOKEN = "dashboard-test-token-8e2f"
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
SCENARIOS, DURATION, SEED = 5, 5.0, 3  # per tuning: 5 runs of 5 s at 50 ms
TUNINGS = ("baseline", "speed")
ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def service_env(data_dir: Path) -> dict[str, str]:
    return {
        **os.environ,
        "EXAMPC_DATA_DIR": str(data_dir),
        "EXAMPC_API_TOKEN": TOKEN,
        "EXAMPC_POLL_S": "0.05",
        "OMP_NUM_THREADS": "1",
    }


def wait_http(url: str, process: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until url answers 200; fails early (with its output) if the process died."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            out = process.stdout.read() if process.stdout else ""
            raise RuntimeError(f"{process.args} exited with {process.returncode}:\n{out}")
        try:
            if httpx.get(url, timeout=1.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


def launch(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        args, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def start(args: list[str], env: dict[str, str], health_url: str) -> subprocess.Popen:
    process = launch(args, env)
    wait_http(health_url, process)
    return process


def stop(process: subprocess.Popen) -> None:
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def start_api(data_dir: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    args = [sys.executable, "-m", "uvicorn", "exampc.backend.app:create_app", "--factory"]
    args += ["--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]
    url = f"http://127.0.0.1:{port}/api/v1"
    return start(args, service_env(data_dir), f"{url}/health"), url


def launch_dashboard(data_dir: Path, api_url: str) -> tuple[subprocess.Popen, str]:
    """`exampc dashboard` on a free port, not waited for (its imports take a while)."""
    port = free_port()
    token_file = data_dir / "token"
    token_file.write_text(TOKEN)
    args = [sys.executable, "-m", "exampc.cli", "dashboard", "--port", str(port)]
    args += ["--api-url", api_url, "--token-file", str(token_file)]
    return launch(args, service_env(data_dir)), f"http://127.0.0.1:{port}"


def start_dashboard(data_dir: Path, api_url: str) -> tuple[subprocess.Popen, str]:
    process, url = launch_dashboard(data_dir, api_url)
    wait_http(url + "/", process)
    return process, url


@dataclass
class Seeded:
    """What the seeded store holds (ids as the API gave them)."""

    api_url: str
    datasets: dict[str, int]  # tuning -> dataset id
    models: dict[str, int]  # role -> model id
    instances: int
    files: dict[str, Path]  # tuning -> the uploaded log file
    data_dir: Path


def simulate_campaigns(out_dir: Path) -> dict[str, Path]:
    """The same AVP scenarios under each tuning, in closed loop, as Parquet upload files."""
    from exampc.scenarios.avp import run_campaign

    files = {}
    for tuning in TUNINGS:
        path = out_dir / f"avp-{tuning}.parquet"
        run_campaign(SCENARIOS, DURATION, SEED, tuning=tuning).write_parquet(path)
        files[tuning] = path
    return files


def run_jobs(data_dir: Path) -> None:
    """Run every queued job with a real worker on the store, until none waits."""
    from exampc.config import Settings
    from exampc.store.db import open_store
    from exampc.workers.worker import Worker

    settings = Settings(data_dir=data_dir, api_token=TOKEN, poll_s=0.05)
    store = open_store(settings.url)
    try:
        Worker(store, settings, dask_workers=1).run(once=True)
    finally:
        store.close()


def start_live_run(data_dir: Path, duration: float) -> tuple[int, subprocess.Popen]:
    """Queue a live run (scenario 0 of the campaign, paced to the wall clock) and start
    an `exampc worker --once` process on it; returns the job id and the process."""
    from exampc.config import Settings
    from exampc.store.db import open_store
    from exampc.workers.jobs import submit

    store = open_store(Settings(data_dir=data_dir).url)
    try:
        params = {"scenario": "avp", "index": 0, "seed": SEED, "duration": duration}
        job_id = submit(store, "live", {**params, "name": "AVP live"})
    finally:
        store.close()
    return job_id, start_worker(data_dir)


def start_worker(data_dir: Path) -> subprocess.Popen:
    """An `exampc worker --once` process on the store: it runs the queued jobs and exits."""
    args = [sys.executable, "-m", "exampc.cli", "worker", "--once", "--dask-workers", "1"]
    env = service_env(data_dir)
    return subprocess.Popen(
        args, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def seed(api_url: str, data_dir: Path) -> Seeded:
    """Upload the campaigns through the API, train through the API, run the jobs."""
    auth = {"Authorization": f"Bearer {TOKEN}"}
    client = httpx.Client(base_url=api_url, headers=auth, timeout=120.0)
    datasets = {}
    files = simulate_campaigns(data_dir)
    for tuning, path in files.items():
        with path.open("rb") as fh:
            answer = client.post(
                "/uploads", files={"file": (path.name, fh)}, data={"name": f"AVP {tuning}"}
            )
        answer.raise_for_status()
        datasets[tuning] = answer.json()["id"]
    trainings = {
        "approx_forest": {"target": "trajectory", "algo": "forest"},
        # warm-started from the previous plan: newer than the plain forest, so the approx
        # page draws it by default, with each step's previous plan from the API
        "approx_forest_warm": {"target": "trajectory", "algo": "forest", "previous_plan": True},
        "approx_net_mse": {"target": "trajectory", "algo": "net-mse", "epochs": 15},
        "approx_net_resafe": {"target": "trajectory", "algo": "net-resafe", "epochs": 15},
        "monitor": {"target": "kpi", "algo": "forest", "kpis": ["cost", "solve_time"]},
        "symbolic": {"target": "kpi", "algo": "symbolic", "kpis": ["solve_time"]},
        "monitor_speed": {"target": "kpi", "algo": "forest", "kpis": ["cost", "solve_time"]},
    }
    jobs = {}
    for role, body in trainings.items():
        tuning = "speed" if role.endswith("_speed") else "baseline"
        answer = client.post("/models", json={"dataset_id": datasets[tuning], **body})
        answer.raise_for_status()
        jobs[role] = answer.json()["id"]
    run_jobs(data_dir)
    models = {}
    for role, job_id in jobs.items():
        job = client.get(f"/jobs/{job_id}").json()
        if job["status"] != "done":
            raise RuntimeError(f"training {role} ended {job['status']}: {job['error']}")
        models[role] = job["result"]["model_ids"][0]
    total = sum(client.get(f"/datasets/{d}").json()["n_instances"] for d in datasets.values())
    return Seeded(api_url, datasets, models, total, files, data_dir)


if __name__ == "__main__":
    here = Path(sys.argv[1]).resolve()
    here.mkdir(parents=True, exist_ok=True)
    api, api_url = start_api(here)
    try:
        seeded = seed(api_url, here) if len(sys.argv) < 3 else None
        print(seeded, flush=True)
        dash_process, dash_url = start_dashboard(here, api_url)
        print(f"dashboard at {dash_url}, API at {api_url}", flush=True)
        dash_process.wait()
    finally:
        stop(api)
