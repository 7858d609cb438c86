"""API benchmark: many concurrent clients against the real server (`exampc api`, uvicorn).

Run: python bench/bench_api.py [--clients 32] [--seconds 10] [--scenarios 6] [--log FILE]
Builds a store in a temporary directory from a real AVP campaign (or from --log),
trains an approximate NMPC (forest) and a KPI monitor (forest) with the `train`
job kind, starts `exampc api` on a free loopback port, and drives three requests
from --clients concurrent httpx clients (async, closed loop: each sends its next
request when the last one is answered, optionally after --think s) for --seconds
each: a prediction (one feature vector: plan, decoded trajectories, hulls,
certificate, domain), a KPI forecast, and a per-instance SHAP explanation of a
stored instance. Prints requests/s and p50/p99 latency. Goal: p99 < 50 ms at 32.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

TOKEN = "bench-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def build_store(data_dir: Path, log_path: Path | None, scenarios: int, duration: float):
    """Ingest a log and train the two models with the real job kind; returns ids and a vector."""
    from exampc.ingest import read_log
    from exampc.scenarios.avp import run_campaign
    from store.db import open_store
    from store.models import Job
    from store.repository import add_dataset, list_instances
    from store.settings import Settings
    from workers.jobs import submit
    from workers.worker import Worker

    if log_path is None:
        print(f"simulating {scenarios} AVP scenarios of {duration:g} s ...", flush=True)
        log_path = data_dir / "avp.parquet"
        run_campaign(scenarios, duration, seed=0).write_parquet(log_path)
    log = read_log(log_path)
    settings = Settings(data_dir=data_dir, poll_s=0.05)
    store = open_store(settings.url)
    with store.write() as session:
        dataset_id = add_dataset(session, log, log_path.stem, log_path.name)
    jobs = [
        submit(store, "train", {**spec, "dataset_id": dataset_id, "kpis": None, "seed": 0})
        for spec in (
            {"target": "trajectory", "algo": "forest", "trees": 20, "epochs": 1},
            {"target": "kpi", "algo": "forest", "trees": 20, "epochs": 1},
        )
    ]
    print(f"training on {len(log)} instances of {len(log.runs)} runs ...", flush=True)
    Worker(store, settings).run(once=True)
    with store.read() as session:
        done = [session.get(Job, j) for j in jobs]
        if any(job.status != "done" for job in done):
            raise SystemExit(f"training failed: {[job.error for job in done]}")
        approx_id, monitor_id = (job.result["model_ids"][0] for job in done)
        instance = list_instances(session, dataset_id, limit=1)[0]
    store.close()
    features = dict(zip(log.feature_names, log.features[len(log) // 2].tolist(), strict=True))
    return approx_id, monitor_id, instance.id, features


def start_server(data_dir: Path, workers: int) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, "EXAMPC_DATA_DIR": str(data_dir), "EXAMPC_API_TOKEN": TOKEN}
    env["OMP_NUM_THREADS"] = "1"
    command = [sys.executable, "-m", "exampc", "api", "--port", str(port)]
    process = subprocess.Popen(
        [*command, "--workers", str(workers)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/api/v1/health/ready", timeout=1).status_code == 200:
                return process, base
        except httpx.TransportError:
            time.sleep(0.3)
    process.kill()
    raise SystemExit("the server did not become ready within 120 s")


async def drive(base: str, request: dict, clients: int, seconds: float, think: float):
    """Closed-loop load from `clients` concurrent clients; latencies (s) and the elapsed time."""
    latencies: list[float] = []
    failures = 0
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=base, limits=limits, timeout=30) as http:
        for _ in range(3):  # warm the model cache and the connections
            (await http.request(**request)).raise_for_status()
        stop = time.perf_counter() + seconds

        async def client() -> None:
            nonlocal failures
            while time.perf_counter() < stop:
                start = time.perf_counter()
                response = await http.request(**request)
                latencies.append(time.perf_counter() - start)
                failures += response.status_code != 200
                if think:
                    await asyncio.sleep(think)

        begin = time.perf_counter()
        await asyncio.gather(*(client() for _ in range(clients)))
        elapsed = time.perf_counter() - begin
    return np.array(latencies), elapsed, failures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=10.0, help="load per request kind")
    parser.add_argument(
        "--think", type=float, default=0.0, help="s a client waits between requests"
    )
    parser.add_argument("--workers", type=int, default=1, help="server processes")
    parser.add_argument("--scenarios", type=int, default=6, help="AVP scenarios to simulate")
    parser.add_argument("--duration", type=float, default=5.0, help="s per AVP scenario")
    parser.add_argument("--log", type=Path, help="use this operational log instead")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp)
        approx_id, monitor_id, instance_id, x = build_store(
            data_dir, args.log, args.scenarios, args.duration
        )
        requests = {
            "prediction": {
                "method": "POST",
                "url": f"/api/v1/models/{approx_id}/predictions",
                "json": {"instances": [x], "points": 51},
            },
            "KPI forecast": {
                "method": "POST",
                "url": f"/api/v1/models/{monitor_id}/forecasts",
                "json": {"instances": [x]},
            },
            "explanation": {
                "method": "GET",
                "url": f"/api/v1/models/{monitor_id}/explanations/instances/{instance_id}",
            },
        }
        process, base = start_server(data_dir, args.workers)
        try:
            print(
                f"{args.clients} clients, {args.seconds:g} s each, think {args.think:g} s, "
                f"{args.workers} server process(es), {os.cpu_count()} cores"
            )
            print(f"{'request':<14}{'req/s':>9}{'p50 ms':>9}{'p99 ms':>9}{'n':>8}{'failed':>8}")
            for name, request in requests.items():
                lat, elapsed, failed = asyncio.run(
                    drive(base, request, args.clients, args.seconds, args.think)
                )
                p50, p99 = np.percentile(lat, [50, 99]) * 1e3
                rate = len(lat) / elapsed
                print(f"{name:<14}{rate:>9.0f}{p50:>9.1f}{p99:>9.1f}{len(lat):>8}{failed:>8}")
        finally:
            process.terminate()
            process.wait(timeout=30)


if __name__ == "__main__":
    main()
