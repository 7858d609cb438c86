"""Live-run benchmark: one controller (`exampc.client.LiveRun`) appending one instance at a
time to the real server (`exampc api`, uvicorn, SQLite) on localhost, while a reader polls
the run as the live page does.

Run: python bench/bench_live.py [--instances 2000] [--scenarios 4] [--duration 5] [--seed 0]
Simulates a real AVP campaign (198 columns a row), trains a forest KPI monitor and a
forest approximate NMPC with the `train` job kind, starts `exampc api`, then streams the
campaign's rows into two live runs, in alternating blocks: one answered by the monitor
(the next solve's cost, solve time, in-domain flag), one on a declared dataset of the
same schema, which has no monitor (the store and validation alone). Prints per run the
append round trip p50/p99 (ms), the sustained instances/s, the server's CPU per append,
and how long an instance took to be seen by the reader (polling at the live page's tick,
as the live page does: its fetch of what is new after the last t, with the monitor's forecasts).
Goals: p50 <= 2 ms, p99 <= 5 ms, >= 500 instances/s, seen within 1 s.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).parent))
from bench_api import TOKEN, build_store, start_server
from exampc.dashboard.client import TICK_MS

from exampc.client import LiveRun

BLOCK = 100  # appends per run before switching to the other, so load drifts hit both alike
POLL_S = TICK_MS / 1000  # s, the live page's tick


class Reader(threading.Thread):
    """Polls a run as the live page does; records, per instance, when it was first seen."""

    def __init__(self, base: str, run: LiveRun, monitor_id: int | None):
        super().__init__(daemon=True)
        self.base, self.live, self.monitor_id = base, run, monitor_id
        self.seen: dict[int, float] = {}  # step -> wall time first seen (s, perf_counter)
        self.poll_s: list[float] = []
        self.stop = threading.Event()

    def run(self) -> None:
        http, last_t = httpx.Client(base_url=self.base + "/api/v1", timeout=10), None
        path = f"/datasets/{self.live.dataset['id']}/runs/{self.live.run_id}/instances"
        while not self.stop.wait(POLL_S):
            start = time.perf_counter()
            params = {"limit": 1000} | ({} if last_t is None else {"t_after": last_t})
            if self.monitor_id:  # with their forecasts, as the live page reads them
                params["monitor_id"] = self.monitor_id
            new = http.get(path, params=params).json()["items"]
            now = time.perf_counter()
            self.poll_s.append(now - start)
            for item in new:
                self.seen.setdefault(item["step"], now)
            if new:
                last_t = new[-1]["t"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--instances", type=int, default=2000, help="appends per run")
    parser.add_argument("--scenarios", type=int, default=4, help="AVP scenarios simulated")
    parser.add_argument("--duration", type=float, default=5.0, help="s per scenario")
    parser.add_argument("--seed", type=int, default=0, help="of the AVP scenarios")
    args = parser.parse_args()
    os.environ["OMP_NUM_THREADS"] = "1"
    from exampc.ingest import read_log
    from exampc.scenarios.avp import run_campaign

    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp)
        log_path = data_dir / "avp.parquet"
        print(f"simulating {args.scenarios} AVP scenarios of {args.duration:g} s ...", flush=True)
        run_campaign(args.scenarios, args.duration, seed=args.seed).write_parquet(log_path)
        _, monitor_id, _, _ = build_store(data_dir, log_path, args.scenarios, args.duration)
        log = read_log(log_path)
        frame = log.to_frame().drop(columns=["run"])
        rows = frame.to_dict("records")
        step = float(np.median(np.diff(log.t)[np.diff(log.t) > 0]))
        process, base = start_server(data_dir, 1)
        server = psutil.Process(process.pid)
        try:
            declared = {
                "name": "bench live (no monitor)",
                "features": list(log.feature_names),
                "kpis": list(log.kpis),
                "variables": list(log.variables),
                "layout": log.layout.to_dict(),
                "extra": list(log.extra),
            }
            runs = {
                "with monitor": LiveRun(base, TOKEN, 1, label="bench-monitor"),
                "no monitor": LiveRun(base, TOKEN, declared, label="bench-plain"),
            }
            assert runs["with monitor"].run["options"]["monitor_id"] == monitor_id
            print(f"streaming {args.instances} instances into each of {list(runs)} ...")
            print(f"load average before: {os.getloadavg()}", flush=True)
            figures = stream(base, runs, rows, step, args.instances, server, monitor_id)
            for name, figure in figures.items():
                print(f"{name}: " + ", ".join(f"{k} {v}" for k, v in figure.items()))
            print(f"load average after: {os.getloadavg()}")
        finally:
            process.terminate()
            process.wait(timeout=30)


def stream(base, runs: dict[str, LiveRun], rows, step, n, server, monitor_id) -> dict:
    """Append n rows to each run, one per request, BLOCK at a time to each in turn."""
    readers = {
        name: Reader(base, run, monitor_id if name == "with monitor" else None)
        for name, run in runs.items()
    }
    for reader in readers.values():
        reader.start()
    latency = {name: [] for name in runs}
    answered = {name: {} for name in runs}  # step -> wall time its append was answered
    wall, cpu = dict.fromkeys(runs, 0.0), dict.fromkeys(runs, 0.0)
    for first in range(0, n, BLOCK):
        for name, run in runs.items():
            cpu_before, wall_before = sum(server.cpu_times()[:2]), time.perf_counter()
            for k in range(first, min(n, first + BLOCK)):
                row = {**rows[k % len(rows)], "t": (k + 1) * step}
                sent = time.perf_counter()
                run.send_rows([row])
                done = time.perf_counter()
                latency[name].append(done - sent)
                answered[name][k] = done
            wall[name] += time.perf_counter() - wall_before
            cpu[name] += sum(server.cpu_times()[:2]) - cpu_before
    time.sleep(2 * POLL_S)
    figures = {}
    for name, reader in readers.items():
        reader.stop.set()
        reader.join()
        lag = [reader.seen[k] - t for k, t in answered[name].items() if k in reader.seen]
        ms = 1000 * np.array(latency[name])
        figures[name] = {
            "p50_ms": round(float(np.percentile(ms, 50)), 2),
            "p99_ms": round(float(np.percentile(ms, 99)), 2),
            "instances_per_s": round(n / wall[name]),
            "server_cpu_ms_per_append": round(1000 * cpu[name] / n, 2),
            "seen_after_s_p50": round(float(np.median(lag)), 2),
            "seen_after_s_max": round(float(np.max(lag)), 2),
            "never_seen": n - len(lag),
            "poll_ms_p50": round(1000 * float(np.median(reader.poll_s)), 1),
        }
    return figures


if __name__ == "__main__":
    main()
