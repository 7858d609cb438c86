"""Store benchmark: ingest rows/s of a 100 000-row log, store write/read rows/s, and
campaign closed-loop steps/s with 1 and 2 Dask workers (the speed-up is the figure).

Run: OMP_NUM_THREADS=1 python -u bench/bench_store.py [--rows 100000] [--repeat 3]
     [--postgres] [--scenarios 4] [--duration 5] [--only ingest|campaign]
     [--dask-workers 1,2]

1. Ingest (SYNTHETIC log of the AVP shape: 10 features, 5 KPIs, 10 variables x
   15 coefficients; and 2 variables x 100 samples fitted at ingest): Parquet and
   CSV files read and validated into a ClosedLoopLog; median rows/s.
2. Store: the same log stored as a dataset in one transaction and read back
   (SQLite file; PostgreSQL with --postgres); median rows/s.
3. Campaign (exampc.scenarios.avp, real NMPC closed loops): a worker with a
   local Dask cluster of 1 and of 2 processes runs the same campaign; closed-loop
   steps per second of wall time, cluster start-up and NMPC build excluded (a
   one-step warm-up campaign runs first on the same cluster).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from timing import timed

from exampc.ingest import Overrides, read_log
from exampc.logformat import ClosedLoopLog
from exampc.spline import SplineLayout, decode

LAYOUT = SplineLayout(horizon=7.0, sections=3, order=4, regions=2)
SAMPLED = SplineLayout(horizon=2.0, sections=2, order=3, regions=2)
OL_STEP = 0.02  # s


def synthetic_log(rows: int, layout: SplineLayout, n_vars: int, seed: int = 0) -> ClosedLoopLog:
    """SYNTHETIC: runs of 1000 steps, random features/KPIs, smooth random plans."""
    rng = np.random.default_rng(seed)
    steps = 1000
    t = np.tile(np.arange(steps) * OL_STEP, rows // steps + 1)[:rows]
    tau = np.linspace(0, layout.horizon, 50)
    trend = rng.normal(size=(rows, n_vars, 4))
    samples = sum(trend[..., j, None] * (tau / layout.horizon) ** j for j in range(4))
    from exampc.spline import fit

    return ClosedLoopLog(
        run=np.arange(rows) // steps,
        t=t,
        features=rng.normal(size=(rows, 10)),
        feature_names=tuple(f"input_f{j}" for j in range(10)),
        kpis={k: rng.random(rows) for k in ("cost", "solve_time", "sqp_iter", "qp_iter", "status")},
        layout=layout,
        variables=tuple(f"x{v}" for v in range(n_vars)),
        coefs=fit(layout, tau, samples, continuity=0).coefs,
        meta={"kind": "synthetic"},
    )


def bench_ingest(rows: int, repeat: int, folder: Path) -> ClosedLoopLog:
    log = synthetic_log(rows, LAYOUT, 10)
    log.write_parquet(folder / "log.parquet")
    log.to_frame().to_csv(folder / "log.csv", index=False)
    sampled = synthetic_log(rows, SAMPLED, 2, seed=1)
    frame = sampled.to_frame().drop(columns=[f"coef_{c}" for c in _coef_suffixes(sampled)])
    values = decode(SAMPLED, sampled.coefs, SAMPLED.grid(OL_STEP))
    cols = {
        f"ol_{v}_{k}": values[:, i, k]
        for i, v in enumerate(sampled.variables)
        for k in range(values.shape[-1])
    }
    frame = pd.concat([frame, pd.DataFrame(cols)], axis=1)
    frame.to_parquet(folder / "sampled.parquet", index=False)
    cases = [
        ("Parquet, 150 coefficient columns", folder / "log.parquet", None),
        ("CSV, 150 coefficient columns", folder / "log.csv", Overrides(horizon=7.0)),
        (
            "Parquet, 2 x 100 samples fitted",
            folder / "sampled.parquet",
            Overrides(ol_step=OL_STEP, sections=2, order=3),
        ),
    ]
    print(f"ingest of {rows} rows (median of {repeat})")
    for label, path, overrides in cases:
        seconds, _ = timed(lambda p=path, o=overrides: read_log(p, o, max_bytes=2**31), repeat)
        size = path.stat().st_size / 2**20
        print(f"  {label:36s} {size:7.1f} MiB  {seconds:6.2f} s  {rows / seconds:10.0f} rows/s")
    return log


def _coef_suffixes(log: ClosedLoopLog) -> list[str]:
    from exampc.spline import coef_names

    return [n.removeprefix("coef_") for n in coef_names(log.layout, log.variables)]


def bench_store(log: ClosedLoopLog, repeat: int, url: str, label: str) -> None:
    from exampc.store import open_store
    from exampc.store.repository import add_dataset, read_dataset

    store = open_store(url)
    ids = []

    def write():
        with store.write() as session:
            ids.append(add_dataset(session, log, "bench", "bench"))

    def read():
        with store.read() as session:
            return read_dataset(session, ids[-1])

    w, _ = timed(write, repeat)
    r, back = timed(read, repeat)
    assert len(back) == len(log)
    print(f"  {label:10s} write {len(log) / w:9.0f} rows/s   read {len(log) / r:9.0f} rows/s")
    store.close()


def bench_campaign(scenarios: int, duration: float, folder: Path, sizes=(1, 2)) -> None:
    from exampc.config import Settings
    from exampc.store import open_store
    from exampc.workers.jobs import get_job, submit
    from exampc.workers.worker import Worker

    print(f"campaign of {scenarios} AVP scenarios x {duration:g} s")
    rates = {}
    for n_workers in sizes:
        url = f"sqlite:///{folder / f'campaign{n_workers}.db'}"
        store = open_store(url)
        worker = Worker(store, Settings(database_url=url), dask_workers=n_workers)
        # Start the cluster, and build the NMPC in each Dask worker, before the clock.
        warm_up = {"scenario": "avp", "n": n_workers, "seed": 1, "duration": 0.05}
        submit(store, "campaign", warm_up)
        worker.run_one()
        params = {"scenario": "avp", "n": scenarios, "seed": 0, "duration": duration}
        job_id = submit(store, "campaign", params)
        start = time.perf_counter()
        worker.run_one()
        seconds = time.perf_counter() - start
        worker.close()
        job = get_job(store, job_id)
        if job.status != "done":
            sys.exit(f"campaign failed: {job.error}")
        from exampc.store.repository import get_dataset

        with store.read() as session:
            steps = get_dataset(session, job.result["dataset_id"]).n_instances
        rates[n_workers] = steps / seconds
        rate = rates[n_workers]
        print(
            f"  {n_workers} Dask worker(s): {steps} steps in {seconds:6.1f} s = {rate:7.1f} steps/s"
        )
        store.close()
    if {1, 2} <= set(rates):
        print(f"  speed-up with 2 workers: {rates[2] / rates[1]:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--postgres", action="store_true", help="also the local PostgreSQL")
    parser.add_argument("--scenarios", type=int, default=4)
    parser.add_argument("--duration", type=float, default=5.0, help="s of closed loop each")
    parser.add_argument("--only", choices=["ingest", "campaign"], help="run one part")
    parser.add_argument(
        "--dask-workers", default="1,2", help="cluster sizes of the campaign, comma-separated"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if args.only != "campaign":
            log = bench_ingest(args.rows, args.repeat, folder)
            print(f"store of {args.rows} rows in one dataset (median of {args.repeat})")
            bench_store(log, args.repeat, f"sqlite:///{folder / 'store.db'}", "SQLite")
            if args.postgres:
                sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
                from fixtures_store import temporary_postgres

                with temporary_postgres() as url:
                    bench_store(log, args.repeat, url, "PostgreSQL")
        if args.only != "ingest":
            sizes = tuple(int(n) for n in args.dask_workers.split(","))
            bench_campaign(args.scenarios, args.duration, folder, sizes)


if __name__ == "__main__":
    main()
