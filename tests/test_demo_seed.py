"""The demo seed: queued once, trainings after their campaign, never into a user's store."""

from exampc.store.db import open_store
from exampc.store.models import Job
from exampc.workers.demo import PLANS, reconcile
from exampc.workers.jobs import Status, submit
from sqlalchemy import select


def _store(tmp_path):
    return open_store(f"sqlite:///{tmp_path / 'seed.db'}")


def _jobs(store):
    with store.read() as session:
        return session.scalars(select(Job).order_by(Job.id)).all()


def _end(store, job_id, status, result=None):
    with store.write() as session:
        job = session.get(Job, job_id)
        job.status, job.result = status, result or {}


def test_empty_store_gets_the_campaigns_once_then_trainings_once_each(tmp_path):
    store = _store(tmp_path)
    plan = PLANS["tiny"]
    state = reconcile(store, "tiny")
    assert state.seeded and not state.finished
    campaigns = _jobs(store)
    assert [j.params["name"] for j in campaigns] == [c.name for c in plan.campaigns]
    assert state.jobs == len(plan.campaigns) * (1 + len(plan.trainings))
    assert reconcile(store, "tiny").jobs == state.jobs and len(_jobs(store)) == len(campaigns)

    _end(store, campaigns[0].id, Status.DONE, {"dataset_id": 7})
    reconcile(store, "tiny")
    reconcile(store, "tiny")  # again: nothing new
    trainings = [j for j in _jobs(store) if j.kind == "train"]
    assert len(trainings) == len(plan.trainings)
    assert {j.params["dataset_id"] for j in trainings} == {7}
    assert {(j.params["target"], j.params["algo"]) for j in trainings} == {
        (t.target, t.algo) for t in plan.trainings
    }

    for job in trainings:
        _end(store, job.id, Status.DONE)
    final = reconcile(store, "tiny")
    assert final.finished and final.ended == final.jobs and final.failed == ()


def test_a_failed_campaign_ends_its_branch_and_is_reported(tmp_path):
    store = _store(tmp_path)
    reconcile(store, "tiny")
    campaign = _jobs(store)[0]
    with store.write() as session:
        job = session.get(Job, campaign.id)
        job.status, job.error = Status.FAILED, "ValueError: boom"
    state = reconcile(store, "tiny")
    assert state.finished and state.jobs == 1
    assert state.failed == (f"job {campaign.id} (campaign) failed: ValueError: boom",)
    assert [j.kind for j in _jobs(store)] == ["campaign"]


def test_a_store_with_other_work_is_never_seeded(tmp_path):
    store = _store(tmp_path)
    submit(store, "campaign", {"scenario": "avp", "n": 2, "name": "my-own"})
    state = reconcile(store, "demo")
    assert not state.seeded
    assert len(_jobs(store)) == 1


def test_the_nets_train_on_the_baseline_campaign_only(tmp_path):
    store = _store(tmp_path)
    reconcile(store, "demo")
    campaigns = _jobs(store)
    assert campaigns[0].params["name"] == "demo-avp-baseline"
    for i, job in enumerate(campaigns):
        _end(store, job.id, Status.DONE, {"dataset_id": 10 + i})
    state = reconcile(store, "demo")
    trains = [j for j in _jobs(store) if j.kind == "train"]
    nets = {j.params["dataset_id"] for j in trains if j.params["algo"].startswith("net")}
    assert nets == {10}
    assert {j.params["dataset_id"] for j in trains} == {10, 11, 12}
    assert state.jobs == len(campaigns) + len(trains) and not state.finished
