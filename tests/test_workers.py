"""Campaign jobs on Dask with real AVP closed loops: exactly the expected runs, and a
worker killed with SIGKILL mid-job whose job another worker completes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner
from exampc.cli import main
from exampc.config import Settings
from exampc.store.models import JobPart, Run
from exampc.store.repository import list_instances, list_runs, read_dataset
from exampc.workers.jobs import Status, claim, get_job, submit
from exampc.workers.worker import Worker
from fixtures_store import (
    empty_url_fixture,  # noqa: F401
    make_stale,
    store_fixture,  # noqa: F401
)
from sqlalchemy import func, select

avp = pytest.importorskip("exampc.scenarios.avp", reason="the AVP scenarios are not in the tree")

pytestmark = pytest.mark.slow
CAMPAIGN = {"scenario": "avp", "n": 3, "seed": 7, "duration": 1.0}  # 20 control steps each
STEPS = round(CAMPAIGN["duration"] / avp.CONTROL_PERIOD)


def stored_runs(store, dataset_id):
    with store.read() as session:
        return {r.label: r.n_instances for r in list_runs(session, dataset_id)}


def campaign_log(store, job_id):
    with store.read() as session:
        return read_dataset(session, get_job(store, job_id).result["dataset_id"])


@pytest.fixture(scope="module")
def straight_run():
    """Scenario 0 of the campaign simulated directly, in this process."""
    scenario = avp.sample_scenarios(CAMPAIGN["n"], CAMPAIGN["seed"])[0]
    return avp.simulate(scenario, duration=CAMPAIGN["duration"])


def assert_same_rows(stored, direct):
    """What the store holds is what the pure simulation gives, array for array."""
    rows = stored.run == direct.run[0]
    np.testing.assert_array_equal(stored.t[rows], direct.t)
    np.testing.assert_array_equal(stored.features[rows], direct.features)
    np.testing.assert_allclose(stored.coefs[rows], direct.coefs, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(stored.kpis["cost"][rows], direct.kpis["cost"], rtol=1e-9)


@pytest.mark.parametrize("empty_url", ["sqlite"], indirect=True)  # PostgreSQL: the SIGKILL test
def test_a_campaign_on_two_dask_workers_stores_exactly_the_expected_runs(
    store, straight_run, monkeypatch
):
    """Submitted and followed by `exampc simulate avp --store`, run by a worker meanwhile."""
    worker = Worker(store, Settings(heartbeat_s=0.5), dask_workers=2)
    workers_seen = []

    def run_when_queued():
        while worker.run_one() is None:
            time.sleep(0.1)
        workers_seen.append(len(worker.dask().scheduler_info()["workers"]))
        worker.close()

    thread = threading.Thread(target=run_when_queued)
    thread.start()
    monkeypatch.setenv("EXAMPC_DATABASE_URL", store.url)
    options = ["--scenarios", "3", "--seed", "7", "--duration", "1", "--store"]
    followed = CliRunner().invoke(main, ["simulate", "avp", *options])
    thread.join()
    assert followed.exit_code == 0, followed.output
    job_id = int(followed.output.splitlines()[0])
    assert f"job {job_id} done" in followed.output
    assert workers_seen == [2]
    job = get_job(store, job_id)
    assert (job.status, job.error, job.done, job.total) == (Status.DONE, None, 3, 3)
    scenarios = avp.sample_scenarios(CAMPAIGN["n"], CAMPAIGN["seed"])
    labels = {str(s.id) for s in scenarios}
    assert stored_runs(store, job.result["dataset_id"]) == dict.fromkeys(labels, STEPS)
    log = campaign_log(store, job_id)
    stored = {int(k): avp.AvpScenario.from_dict(v) for k, v in log.meta["scenarios"].items()}
    assert stored == {s.id: s for s in scenarios}
    assert set(log.meta["end_reasons"].values()) == {"duration"}
    assert_same_rows(log, straight_run)


def start_worker(url: str, dask_workers: int, once: bool = False) -> subprocess.Popen:
    env = {
        **os.environ,
        "EXAMPC_DATABASE_URL": url,
        "EXAMPC_HEARTBEAT_S": "0.5",
        "EXAMPC_STALE_AFTER_S": "3",
        "EXAMPC_POLL_S": "0.2",
        "OMP_NUM_THREADS": "1",
    }
    command = [sys.executable, "-m", "exampc.cli", "worker", "--dask-workers", str(dask_workers)]
    return subprocess.Popen(
        [*command, *(["--once"] if once else [])],
        env=env,
        start_new_session=True,  # its own process group: the Dask processes die with it
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def kill_worker_after_one_part(store, job_id: int, what: str):
    """Run a worker process on the store's queue, SIGKILL it (its Dask processes with it)
    once the job has one part done, and return the job as the kill left it."""
    first = start_worker(store.url, dask_workers=1)
    try:
        wait_for(lambda: get_job(store, job_id).done >= 1, 240, what)
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(10)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
    return get_job(store, job_id)


def test_a_worker_killed_mid_job_is_taken_over_without_duplicates_or_losses(store):
    job_id = submit(store, "campaign", CAMPAIGN)
    held = kill_worker_after_one_part(store, job_id, "the first scenario")
    assert held.status == Status.RUNNING and 1 <= held.done < held.total, "not killed mid-job"
    time.sleep(3.5)  # the dead worker's lease goes stale
    second = start_worker(store.url, dask_workers=1, once=True)
    _, stderr = second.communicate(timeout=240)
    assert second.returncode == 0, stderr.decode()[-2000:]
    job = get_job(store, job_id)
    assert (job.status, job.done, job.total, job.attempts) == (Status.DONE, 3, 3, 2)
    with store.read() as session:
        parts = session.execute(select(JobPart.part, JobPart.worker_id)).all()
        n_runs = session.scalar(select(func.count()).select_from(Run))
    assert sorted(p for p, _ in parts) == [0, 1, 2] and n_runs == 3  # no duplicate, none lost
    assert len({w for _, w in parts}) == 2  # the parts done before the kill were not redone
    labels = {str(s.id) for s in avp.sample_scenarios(CAMPAIGN["n"], CAMPAIGN["seed"])}
    assert stored_runs(store, job.result["dataset_id"]) == dict.fromkeys(labels, STEPS)


LIVE = {"scenario": "avp", "index": 0, "seed": CAMPAIGN["seed"], "duration": CAMPAIGN["duration"]}


def test_a_live_run_reaches_the_store_while_it_runs(store, straight_run):
    job_id = submit(store, "live", {**LIVE, "realtime": True, "flush_s": 0.3})
    worker = Worker(store, Settings(heartbeat_s=0.5))
    thread = threading.Thread(target=worker.run_one)
    start = time.monotonic()
    thread.start()
    counts = []  # instances seen by a follower while the job runs
    while thread.is_alive():
        result = get_job(store, job_id).result
        if "run_id" in result:
            with store.read() as session:
                counts.append(len(list_instances(session, result["dataset_id"], limit=10_000)))
        time.sleep(0.1)
    thread.join()
    elapsed = time.monotonic() - start
    job = get_job(store, job_id)
    assert job.status == Status.DONE, job.error
    assert elapsed >= CAMPAIGN["duration"]  # paced: not faster than real time
    partial = sorted({c for c in counts if 0 < c < STEPS})
    assert len(partial) >= 2, f"the follower saw {counts}"  # it arrived in several flushes
    with store.read() as session:
        (run,) = list_runs(session, job.result["dataset_id"])
        assert (run.live, run.end_reason, run.n_instances) == (False, "duration", STEPS)
        assert_same_rows(read_dataset(session, job.result["dataset_id"]), straight_run)


def test_a_live_run_taken_over_stores_each_step_once(store):
    # 4 s paced to the wall clock, flushed twice a second: the first worker is still
    # stepping when it is taken over, and each flush renews its lease, so the job is
    # made stale and claimed between two flushes.
    duration = 4.0
    params = {**LIVE, "duration": duration, "realtime": True, "flush_s": 0.5}
    job_id = submit(store, "live", params)
    first = Worker(store, Settings(heartbeat_s=60), worker_id="first")
    thread = threading.Thread(target=first.run_one)
    thread.start()
    wait_for(lambda: get_job(store, job_id).done >= 3, 120, "the first steps")

    def take_over():
        # A flush in between renews the lease (and PostgreSQL's SKIP LOCKED passes the row
        # over while it is written): then try again.
        assert get_job(store, job_id).status == Status.RUNNING, "the job ended before takeover"
        make_stale(store, job_id)
        return claim(store, "second", stale_after_s=5)

    taken = wait_for(take_over, 30, "the stale job to be claimable")
    assert taken.job_id == job_id
    # The first worker finds its job taken at its next write and stops; only then does the
    # second start (two workers in one process would share the process's NMPC).
    thread.join()
    Worker(store, Settings(heartbeat_s=0.5), worker_id="second").run_job(taken)
    job = get_job(store, job_id)
    assert (job.status, job.worker_id, job.attempts) == (Status.DONE, "second", 2)
    scenario = avp.sample_scenarios(CAMPAIGN["n"], CAMPAIGN["seed"])[LIVE["index"]]
    direct = avp.simulate(scenario, duration=duration)
    with store.read() as session:
        steps = [i.step for i in list_instances(session, job.result["dataset_id"], limit=10_000)]
        assert sorted(steps) == list(range(len(direct)))  # none twice, none lost
        assert_same_rows(read_dataset(session, job.result["dataset_id"]), direct)


@pytest.mark.parametrize("empty_url", ["sqlite"], indirect=True)
def test_a_racing_campaign_runs_on_the_track_file_it_was_given(store):
    from test_api_jobs import oval_csv

    from exampc.tracks import parse_track

    text = oval_csv()
    params = {"scenario": "racing", "n": 1, "seed": 2, "duration": 0.4, "track_csv": text}
    job_id = submit(store, "campaign", params)
    Worker(store, Settings(heartbeat_s=0.5), dask_workers=1).run(once=True)
    job = get_job(store, job_id)
    assert (job.status, job.error) == (Status.DONE, None)
    log = campaign_log(store, job_id)
    track = parse_track("uploaded track", text)
    assert log.meta["track"]["length"] == pytest.approx(track.length, abs=1e-3)
    assert len(log) == round(0.4 / 0.02)
