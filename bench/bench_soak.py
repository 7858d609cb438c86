"""Soak benchmark: many clients for a minute on the compute endpoints of the real server
(`exampc api`) while a campaign writes to the same store.

Run: python bench/bench_soak.py [--clients 32] [--seconds 60] [--campaign 4] [--log FILE]
Builds the store as bench_api does (a real AVP campaign, a forest approximate NMPC and
a forest KPI monitor trained by the `train` job kind), starts `exampc api`, queues a
campaign of --campaign AVP scenarios and starts `exampc worker` on the same store, so
runs are written while the API reads. Each client keeps one keep-alive connection and
cycles through a prediction, a KPI forecast and an uncached SHAP explanation (a posted
feature vector that differs in every request). Prints, per request and in all: count,
errors (answers other than 200 and broken connections; goal 0), p50 and p99 latency;
the API's memory growth (resident memory of its processes after the warm-up and at the
end; goal < 50 MB); and the campaign's runs stored during the soak.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import psutil
from bench_api import Connection, add_store_options, request_maker, served_store

SOAKED = ("prediction", "KPI forecast", "SHAP uncached")
MB = 1024 * 1024


def resident(process: subprocess.Popen) -> float:
    """Resident memory (bytes) of the server and its worker processes."""
    root = psutil.Process(process.pid)
    total = 0
    for p in [root, *root.children(recursive=True)]:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


def start_campaign(data_dir: Path, scenarios: int) -> tuple[int, subprocess.Popen]:
    """Queue an AVP campaign on the store of data_dir and start a worker on it."""
    from exampc.config import Settings
    from exampc.store.db import open_store
    from exampc.workers.jobs import submit

    store = open_store(Settings(data_dir=data_dir).url)
    job_id = submit(store, "campaign", {"scenario": "avp", "n": scenarios, "seed": 3})
    store.close()
    env = {**os.environ, "EXAMPC_DATA_DIR": str(data_dir), "OMP_NUM_THREADS": "1"}
    worker = subprocess.Popen(
        [sys.executable, "-m", "exampc.cli", "worker", "--dask-workers", "1"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    return job_id, worker


def campaign_done(base: str, job_id: int) -> int:
    return httpx.get(f"{base}/api/v1/jobs/{job_id}", timeout=30).json()["done"]


async def soak(base: str, requests: dict, clients: int, seconds: float):
    """Latencies (s) by request name, errors by request name, elapsed s."""
    url = httpx.URL(base)
    makers = {name: request_maker(url.host, url.port, requests[name]) for name in SOAKED}
    latencies = {name: [] for name in SOAKED}
    errors = dict.fromkeys(SOAKED, 0)
    stop = time.perf_counter() + seconds

    async def client(index: int) -> None:
        connection = await Connection.open(url.host, url.port)
        k = index
        while time.perf_counter() < stop:
            name = SOAKED[k % len(SOAKED)]
            k += 1
            start = time.perf_counter()
            try:
                status, _ = await connection.send(makers[name]())
            except (OSError, asyncio.IncompleteReadError):
                errors[name] += 1
                connection.close()
                connection = await Connection.open(url.host, url.port)
                continue
            latencies[name].append(time.perf_counter() - start)
            errors[name] += status != 200
        connection.close()

    begin = time.perf_counter()
    await asyncio.gather(*(client(i) for i in range(clients)))
    return {k: np.array(v) for k, v in latencies.items()}, errors, time.perf_counter() - begin


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--campaign", type=int, default=4, help="AVP scenarios written meanwhile")
    add_store_options(parser)
    args = parser.parse_args()

    with served_store(args) as (requests, process, base, data_dir):
        job_id, worker = start_campaign(data_dir, args.campaign)
        try:
            asyncio.run(soak(base, requests, len(SOAKED), 2.0))  # loads the models; unmeasured
            before, runs_before = resident(process), campaign_done(base, job_id)
            print(
                f"{args.clients} clients for {args.seconds:g} s, {args.workers} server "
                f"process(es), {os.cpu_count()} cores, a campaign of {args.campaign} writing"
            )
            latencies, errors, elapsed = asyncio.run(
                soak(base, requests, args.clients, args.seconds)
            )
            after, runs_after = resident(process), campaign_done(base, job_id)
        finally:
            os.killpg(worker.pid, signal.SIGKILL)
            worker.wait(timeout=30)
            process.terminate()
            process.wait(timeout=30)
    print(f"{'request':<15}{'n':>8}{'errors':>8}{'req/s':>8}{'p50 ms':>9}{'p99 ms':>9}")
    for name in SOAKED:
        lat = latencies[name]
        p50, p99 = np.percentile(lat, [50, 99]) * 1e3 if len(lat) else (np.nan, np.nan)
        rate = len(lat) / elapsed
        print(f"{name:<15}{len(lat):>8}{errors[name]:>8}{rate:>8.0f}{p50:>9.1f}{p99:>9.1f}")
    every = np.concatenate(list(latencies.values()))
    total_errors = sum(errors.values())
    print(
        f"{'all':<15}{len(every):>8}{total_errors:>8}{len(every) / elapsed:>8.0f}"
        f"{np.percentile(every, 50) * 1e3:>9.1f}{np.percentile(every, 99) * 1e3:>9.1f}"
    )
    growth = (after - before) / MB
    print(f"errors: {total_errors} (goal 0)")
    print(
        f"API memory: {before / MB:.0f} MB -> {after / MB:.0f} MB, "
        f"growth {growth:+.1f} MB (goal < 50)"
    )
    print(f"campaign runs stored during the soak: {runs_after - runs_before} (job {job_id})")


if __name__ == "__main__":
    main()
