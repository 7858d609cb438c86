"""Faults survived, nothing lost or duplicated, on SQLite and PostgreSQL.

- a worker SIGKILLed during a train job: another worker completes it; each model once;
- one Dask worker process SIGKILLed mid-campaign: the campaign completes, each run once;
- the PostgreSQL connections of a running job terminated (pg_terminate_backend): the
  job goes on to the end;
- two processes writing one store at once: no "database is locked", no row lost.

Small jobs: a symbolic training of two KPIs (two parts) on a SYNTHETIC log, a campaign
of three 1 s AVP scenarios.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from exampc.config import Settings
from exampc.store.models import Dataset, Instance, JobPart, Model, Run
from exampc.store.repository import add_dataset
from exampc.workers.jobs import Status, get_job, submit
from exampc.workers.worker import Worker
from fixtures_store import (
    PG_SERVER,
    empty_url_fixture,  # noqa: F401
    make_log,
    make_stale,
    store_fixture,  # noqa: F401
)
from sqlalchemy import create_engine, event, func, make_url, select, text
from test_workers import CAMPAIGN, STEPS, kill_worker_after_one_part, stored_runs, wait_for

pytestmark = pytest.mark.slow
TESTS = Path(__file__).parent
SYMBOLIC = {"target": "kpi", "algo": "symbolic", "kpis": ["cost", "solve_time"]}
TRAIN = {"seed": 0, "trees": 5, "epochs": 5, **SYMBOLIC}
SETTINGS = Settings(heartbeat_s=0.5, stale_after_s=3, poll_s=0.1)


def _dataset(store) -> int:
    with store.write() as session:
        return add_dataset(session, make_log(n_runs=4, steps=40), "synthetic", "synthetic")


def _count(store, table, **where) -> int:
    query = select(func.count()).select_from(table)
    for column, value in where.items():
        query = query.where(getattr(table, column) == value)
    with store.read() as session:
        return session.scalar(query)


def _assert_trained_once(store, job_id: int) -> None:
    """The job is done and stored each of its models once, with one domain indicator."""
    job = get_job(store, job_id)
    assert (job.status, job.error, job.done, job.total) == (Status.DONE, None, 2, 2)
    with store.read() as session:
        models = session.execute(select(Model.id, Model.kind).where(Model.job_id == job_id)).all()
        parts = session.scalars(select(JobPart.part).where(JobPart.job_id == job_id)).all()
    kinds = sorted(kind for _, kind in models)
    assert kinds == ["domain", "monitor_symbolic", "monitor_symbolic"]
    assert sorted(parts) == [0, 1]
    symbolic = sorted(i for i, kind in models if kind == "monitor_symbolic")
    assert sorted(job.result["model_ids"]) == symbolic


def test_a_worker_killed_during_a_training_is_taken_over_and_stores_each_model_once(store):
    job_id = submit(store, "train", {"dataset_id": _dataset(store), **TRAIN})
    held = kill_worker_after_one_part(store, job_id, "the first model")
    assert (held.status, held.done, held.total) == (Status.RUNNING, 1, 2), "not killed mid-job"
    make_stale(store, job_id)  # the dead worker's lease has run out
    Worker(store, SETTINGS).run(once=True)  # another worker, in this process
    _assert_trained_once(store, job_id)
    assert get_job(store, job_id).attempts == 2


def test_a_dask_worker_killed_mid_campaign_leaves_every_run_stored_once(store):
    job_id = submit(store, "campaign", CAMPAIGN)
    worker = Worker(store, SETTINGS, dask_workers=2)
    thread = threading.Thread(target=worker.run_one)
    thread.start()
    try:
        wait_for(lambda: get_job(store, job_id).done >= 1, 240, "the first scenario")
        pids = sorted(worker.dask().run(os.getpid).values())  # one per Dask worker process
        assert len(pids) == 2
        os.kill(pids[0], signal.SIGKILL)
        assert get_job(store, job_id).done < 3, "not killed mid-campaign"
        thread.join(240)
        assert not thread.is_alive(), "the campaign did not end"
    finally:
        thread.join(240)
        worker.close()
    job = get_job(store, job_id)
    assert (job.status, job.error, job.done, job.total) == (Status.DONE, None, 3, 3)
    assert _count(store, JobPart, job_id=job_id) == 3 and _count(store, Run) == 3
    assert set(stored_runs(store, job.result["dataset_id"]).values()) == {STEPS}


@pytest.mark.postgres
@pytest.mark.parametrize("empty_url", ["postgresql"], indirect=True)
def test_a_job_goes_on_after_its_postgres_connections_are_terminated(store):
    job_id = submit(store, "train", {"dataset_id": _dataset(store), **TRAIN})
    worker = Worker(store, SETTINGS, dask_workers=1)
    thread = threading.Thread(target=worker.run_one)
    thread.start()
    database = make_url(store.url).database
    admin = create_engine(f"{PG_SERVER}/test", isolation_level="AUTOCOMMIT")
    try:
        wait_for(lambda: get_job(store, job_id).done >= 1, 240, "the first model")
        with admin.connect() as conn:
            killed = conn.execute(
                text(
                    "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                    "WHERE datname = :db AND pid <> pg_backend_pid()"
                ),
                {"db": database},
            ).scalar()
        assert killed >= 1
        assert get_job(store, job_id).status == Status.RUNNING, "not terminated mid-job"
        thread.join(240)
        assert not thread.is_alive(), "the training did not end"
    finally:
        thread.join(240)
        worker.close()
        admin.dispose()
    _assert_trained_once(store, job_id)


@pytest.mark.postgres
@pytest.mark.parametrize("empty_url", ["postgresql"], indirect=True)
@pytest.mark.parametrize(
    "statement",
    ["UPDATE jobs", "INSERT INTO job_parts"],
    ids=["in the claim", "in storing the first model"],
)
def test_a_write_whose_connection_is_terminated_is_made_again(store, statement):
    """The connection dies inside a transaction of the job, at `statement`."""
    job_id = submit(store, "train", {"dataset_id": _dataset(store), **TRAIN})
    admin = create_engine(f"{PG_SERVER}/test", isolation_level="AUTOCOMMIT")
    terminated = []

    def terminate_once(conn, cursor, sql, *_):
        if not terminated and sql.startswith(statement):
            terminated.append(conn.connection.dbapi_connection.info.backend_pid)
            with admin.connect() as c:
                c.execute(text("SELECT pg_terminate_backend(:pid)"), {"pid": terminated[0]})

    event.listen(store.engine, "before_cursor_execute", terminate_once)
    try:
        Worker(store, SETTINGS).run(once=True)
    finally:
        event.remove(store.engine, "before_cursor_execute", terminate_once)
        admin.dispose()
    assert len(terminated) == 1
    _assert_trained_once(store, job_id)


WRITER = """
import sys
from fixtures_store import make_log
from exampc.store import open_store
from exampc.store.repository import add_dataset

store = open_store(sys.argv[1], upgrade=False)
for k in range(int(sys.argv[3])):
    with store.write() as session:
        add_dataset(session, make_log(n_runs=2, steps=10, seed=k), f"{sys.argv[2]}-{k}", "writer")
store.close()
"""


def test_two_processes_writing_one_store_lose_nothing(store):
    per_writer = 25
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
    }
    writers = [
        subprocess.Popen(
            [sys.executable, "-c", WRITER, store.url, name, str(per_writer)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for name in ("a", "b")
    ]
    outputs = [w.communicate(timeout=300)[0] for w in writers]
    for w, out in zip(writers, outputs, strict=True):
        assert w.returncode == 0, out[-2000:]
        assert "database is locked" not in out
    with store.read() as session:
        names = session.scalars(select(Dataset.name)).all()
    expected = {f"{w}-{k}" for w in "ab" for k in range(per_writer)}
    assert sorted(names) == sorted(expected)  # each once
    assert _count(store, Run) == 2 * 2 * per_writer
    assert _count(store, Instance) == 2 * 2 * per_writer * 10
