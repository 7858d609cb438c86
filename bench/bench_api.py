"""API benchmark: many concurrent clients against the real server (`exampc api`, uvicorn).

Run: python bench/bench_api.py [--clients 32] [--seconds 10] [--scenarios 6] [--log FILE]
Builds a store in a temporary directory from a real AVP campaign (or from --log),
trains an approximate NMPC (forest) and a KPI monitor (forest) with the `train`
job kind, starts `exampc api` on a free loopback port, and drives three requests
from --clients concurrent clients (asyncio, one keep-alive HTTP/1.1 connection
each, closed loop: each sends its next request when the last one is answered,
optionally after --think s) for --seconds each: a prediction (one feature vector:
plan, decoded trajectories, hulls, certificate, domain), a KPI forecast, and SHAP
explanations, cached (a stored instance, answered from the model's cache after the
warm-up) and uncached (a posted feature vector that differs in every request, so each
one runs SHAP). Prints requests/s, p50/p99
latency and the server's CPU time per request (all its processes; the one figure
the machine's load does not move much). Goal: p99 < 50 ms at 32 clients.
"""

from __future__ import annotations

import argparse
import asyncio
import json as jsonlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import psutil

TOKEN = "bench-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def build_store(data_dir: Path, log_path: Path | None, scenarios: int, duration: float):
    """Ingest a log and train the two models with the real job kind; returns ids and a vector."""
    from exampc.config import Settings
    from exampc.store.db import open_store
    from exampc.store.models import Job
    from exampc.store.repository import add_dataset, list_instances
    from exampc.workers.jobs import submit
    from exampc.workers.worker import Worker

    from exampc.ingest import read_log
    from exampc.scenarios.avp import run_campaign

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
    command = [sys.executable, "-m", "exampc.cli", "api", "--port", str(port)]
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


class Connection:
    """One keep-alive HTTP/1.1 connection, as lean as a client can be: the load generator
    shares this machine's two cores with the server, and httpx spends about as much CPU per
    request as the server does, which would be measured as server latency."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, host: str, port: int) -> Connection:
        return cls(*await asyncio.open_connection(host, port))

    async def send(self, raw: bytes) -> tuple[int, bytes]:
        self.writer.write(raw)
        head = await self.reader.readuntil(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        headers = dict(line.lower().split(": ", 1) for line in lines[1:] if ": " in line)
        body = await self.reader.readexactly(int(headers.get("content-length", 0)))
        return status, body

    def close(self) -> None:
        self.writer.close()


def raw_request(host: str, port: int, method: str, url: str, json=None) -> bytes:
    body = b"" if json is None else jsonlib.dumps(json).encode()
    head = f"{method} {url} HTTP/1.1\r\nHost: {host}:{port}\r\nContent-Length: {len(body)}\r\n"
    if json is not None:
        head += "Content-Type: application/json\r\n"
    return (head + "\r\n").encode() + body


def server_cpu(process: subprocess.Popen) -> float:
    """CPU seconds used so far by the server and its worker processes."""
    root = psutil.Process(process.pid)
    total = 0.0
    for p in [root, *root.children(recursive=True)]:
        try:
            times = p.cpu_times()
            total += times.user + times.system
        except psutil.NoSuchProcess:
            pass
    return total


def varied(features: dict[str, float]):
    """Feature vectors that differ in every call (the first feature moved by 1e-9 x k), so
    that no answer can come from a cache."""
    name, calls = next(iter(features)), iter(range(1, 2**62))

    def vector() -> dict[str, float]:
        return {**features, name: features[name] + 1e-9 * next(calls)}

    return vector


def request_maker(host: str, port: int, request: dict):
    """() -> the raw bytes of the next request: the same each time, or built anew for a
    request whose `vary` (a function of no argument) gives its JSON body."""
    if "vary" not in request:
        raw = raw_request(host, port, **request)
        return lambda: raw
    fixed = {k: v for k, v in request.items() if k != "vary"}
    return lambda: raw_request(host, port, **fixed, json=request["vary"]())


async def drive(base: str, request: dict, clients: int, seconds: float, think: float):
    """Closed-loop load from `clients` concurrent clients, each on its own keep-alive
    connection; latencies (s), the elapsed time and the failed requests."""
    url = httpx.URL(base)
    make = request_maker(url.host, url.port, request)
    latencies: list[float] = []
    failures = 0
    connections = [await Connection.open(url.host, url.port) for _ in range(clients)]
    for connection in connections:  # warm every server process's model cache
        status, body = await connection.send(make())
        if status != 200:
            raise SystemExit(f"{request['url']}: {status} {body[:300]!r}")
    stop = time.perf_counter() + seconds

    async def client(connection: Connection) -> None:
        nonlocal failures
        while time.perf_counter() < stop:
            start = time.perf_counter()
            status, _ = await connection.send(make())
            latencies.append(time.perf_counter() - start)
            failures += status != 200
            if think:
                await asyncio.sleep(think)

    begin = time.perf_counter()
    await asyncio.gather(*(client(c) for c in connections))
    elapsed = time.perf_counter() - begin
    for connection in connections:
        connection.close()
    return np.array(latencies), elapsed, failures


def compute_requests(approx_id: int, monitor_id: int, instance_id: int, x: dict) -> dict:
    """The requests measured, by name: method, url, and a JSON body or its `vary`."""
    vector = varied(x)
    return {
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
        "SHAP cached": {
            "method": "GET",
            "url": f"/api/v1/models/{monitor_id}/explanations/instances/{instance_id}",
        },
        "SHAP uncached": {
            "method": "POST",
            "url": f"/api/v1/models/{monitor_id}/explanations",
            "vary": lambda: {"features": vector()},
        },
    }


def add_store_options(parser: argparse.ArgumentParser) -> None:
    """The options of the store a benchmark loads and the server it starts (`served_store`)."""
    parser.add_argument("--workers", type=int, default=1, help="server processes")
    parser.add_argument("--scenarios", type=int, default=6, help="AVP scenarios to train on")
    parser.add_argument("--duration", type=float, default=5.0, help="s per AVP scenario")
    parser.add_argument("--log", type=Path, help="train on this operational log instead")


@contextmanager
def served_store(args):
    """A temporary store with models trained as `add_store_options` say, and the real API
    serving it: yields (compute requests, server process, base URL, data folder)."""
    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp)
        approx_id, monitor_id, instance_id, x = build_store(
            data_dir, args.log, args.scenarios, args.duration
        )
        requests = compute_requests(approx_id, monitor_id, instance_id, x)
        process, base = start_server(data_dir, args.workers)
        yield requests, process, base, data_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=10.0, help="load per request kind")
    parser.add_argument(
        "--think", type=float, default=0.0, help="s a client waits between requests"
    )
    add_store_options(parser)
    args = parser.parse_args()

    with served_store(args) as (requests, process, base, _):
        try:
            print(
                f"{args.clients} clients, {args.seconds:g} s each, think {args.think:g} s, "
                f"{args.workers} server process(es), {os.cpu_count()} cores"
            )
            print(
                f"{'request':<14}{'req/s':>9}{'p50 ms':>9}{'p99 ms':>9}{'n':>8}{'failed':>8}"
                f"{'server CPU ms/req':>19}"
            )
            for name, request in requests.items():
                cpu = server_cpu(process)
                lat, elapsed, failed = asyncio.run(
                    drive(base, request, args.clients, args.seconds, args.think)
                )
                per_request = (server_cpu(process) - cpu) / len(lat) * 1e3
                p50, p99 = np.percentile(lat, [50, 99]) * 1e3
                rate = len(lat) / elapsed
                print(
                    f"{name:<14}{rate:>9.0f}{p50:>9.1f}{p99:>9.1f}{len(lat):>8}{failed:>8}"
                    f"{per_request:>19.2f}"
                )
        finally:
            process.terminate()
            process.wait(timeout=30)


if __name__ == "__main__":
    main()
