"""Durable jobs on SQLite and PostgreSQL: atomic claims, leases, takeover, parts kept once."""

from __future__ import annotations

import threading

import pytest
from exampc.config import Settings
from exampc.store.models import Job
from exampc.store.repository import add_run, create_dataset, read_dataset, row_counts
from exampc.workers.jobs import JobLost, Status, claim, get_job, heartbeat, submit
from exampc.workers.worker import Worker
from fixtures_store import (
    empty_url_fixture,  # noqa: F401
    make_log,
    make_stale,
    store_fixture,  # noqa: F401
)
from sqlalchemy import update

FAST = Settings(heartbeat_s=0.2, stale_after_s=5.0, poll_s=0.05)


def test_an_ingest_job_stores_the_file_and_reports_progress(store, tmp_path):
    log = make_log(n_runs=2, steps=10)
    log.write_parquet(tmp_path / "log.parquet")
    job_id = submit(store, "ingest", {"path": str(tmp_path / "log.parquet"), "name": "up"})
    assert get_job(store, job_id).status == Status.QUEUED
    Worker(store, FAST, worker_id="w1").run(once=True)
    job = get_job(store, job_id)
    assert (job.status, job.done, job.total, job.error) == (Status.DONE, 1, 1, None)
    assert job.worker_id == "w1" and job.started_at <= job.finished_at
    with store.read() as session:
        assert len(read_dataset(session, job.result["dataset_id"])) == 20


def test_a_failing_job_records_its_error_and_stores_nothing(store, tmp_path):
    (tmp_path / "bad.csv").write_text("t,kpi_cost\n0,1\n")
    bad = submit(store, "ingest", {"path": str(tmp_path / "bad.csv")})
    unknown = submit(store, "no-such-kind", {})
    Worker(store, FAST).run(once=True)
    job = get_job(store, bad)
    assert job.status == Status.FAILED
    assert "LogError: bad.csv, column 'kpi_solve_time'" in job.error
    assert "no job kind 'no-such-kind'" in get_job(store, unknown).error
    with store.read() as session:
        assert row_counts(session) == {"datasets": 0, "runs": 0, "instances": 0}


def test_concurrent_claims_take_each_job_exactly_once(store):
    jobs = {submit(store, "ingest", {"path": f"/nowhere/{k}.csv"}) for k in range(12)}
    taken: dict[str, list[int]] = {"a": [], "b": [], "c": []}

    def claimer(name: str) -> None:
        while (ctx := claim(store, name, stale_after_s=60)) is not None:
            taken[name].append(ctx.job_id)

    threads = [threading.Thread(target=claimer, args=(name,)) for name in taken]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    claimed = [j for ids in taken.values() for j in ids]
    assert sorted(claimed) == sorted(jobs)  # all claimed, none twice


def test_a_stale_job_is_taken_over_and_its_finished_parts_are_kept(store):
    log = make_log(n_runs=1, steps=8)
    job_id = submit(store, "campaign", {"n": 3})
    first = claim(store, "first", stale_after_s=60)
    first.set_total(3)
    assert claim(store, "second", stale_after_s=60) is None  # held and heartbeating

    def store_run(k):
        def write(session, job_result):
            if "dataset_id" not in job_result:
                job_result["dataset_id"] = create_dataset(session, log, "c", "job").id
            return {"run_id": add_run(session, job_result["dataset_id"], str(k), log)}

        return write

    first.record_part(0, store_run(0))
    first.record_part(1, store_run(1))
    make_stale(store, job_id)
    second = claim(store, "second", stale_after_s=60)
    assert second.job_id == job_id
    assert sorted(second.done_parts()) == [0, 1]
    # The first worker woke up: it can neither heartbeat nor store a part any more.
    with pytest.raises(JobLost):
        heartbeat(first)
    with pytest.raises(JobLost):
        first.record_part(2, store_run(2))
    second.record_part(2, store_run(2))
    job = get_job(store, job_id)
    assert (job.done, job.total, job.attempts, job.worker_id) == (3, 3, 2, "second")
    with store.read() as session:
        assert row_counts(session) == {"datasets": 1, "runs": 3, "instances": 24}


def test_cli_campaign_queues_a_job_and_follow_reports_its_end(empty_url, tmp_path, monkeypatch):
    from click.testing import CliRunner
    from exampc.cli import main
    from exampc.cli.store import follow_job
    from exampc.store import open_store

    monkeypatch.setenv("EXAMPC_DATABASE_URL", empty_url)
    queued = CliRunner().invoke(main, ["campaign", "-n", "2", "--seed", "3", "--no-follow"])
    assert queued.exit_code == 0, queued.output
    opened = open_store(empty_url)
    job = get_job(opened, int(queued.output))
    assert (job.kind, job.params, job.status) == (
        "campaign",
        {"scenario": "avp", "n": 2, "seed": 3},
        "queued",
    )
    make_log(n_runs=1, steps=4).write_parquet(tmp_path / "log.parquet")
    job_id = submit(opened, "ingest", {"path": str(tmp_path / "log.parquet")})
    with opened.write() as session:  # the campaign waits; only the ingest job is run here
        session.execute(update(Job).where(Job.kind == "campaign").values(status=Status.FAILED))
    Worker(opened, FAST).run(once=True)
    assert follow_job(job_id, poll_s=0.01) == Status.DONE
    opened.close()


def test_a_worker_uses_an_existing_dask_cluster_by_address():
    from distributed import LocalCluster
    from exampc.workers.cluster import dask_client

    with LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster:
        client = dask_client(Settings(dask_address=cluster.scheduler_address))
        try:
            assert client.submit(sum, [1, 2, 3]).result(timeout=30) == 6
            assert client.scheduler_info()["address"] == cluster.scheduler_address
        finally:
            client.close()


def test_a_cancelled_job_stops_its_worker_at_the_next_write(store):
    job_id = submit(store, "campaign", {"n": 2})
    ctx = claim(store, "w", stale_after_s=60)
    with store.write() as session:
        session.execute(update(Job).where(Job.id == job_id).values(status=Status.CANCELLED))
    with pytest.raises(JobLost):
        heartbeat(ctx)
    with pytest.raises(JobLost):
        ctx.record_part(0, lambda session, result: {})
    assert Status(get_job(store, job_id).status).ended
    assert claim(store, "other", stale_after_s=0) is None  # an ended job is never claimed
