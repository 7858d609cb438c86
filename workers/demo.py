"""The demo seed of an empty store: campaigns, then the trainings on what they stored.

`reconcile(store, size)` compares what the store holds with the demo's plan and
queues only what is missing, so it may be called again at any time (every
second while `exampc up` follows the seed, or after a restart): it never seeds a
store that holds anything but the demo, and never queues a job twice. Demo
campaigns are known by their dataset name, demo trainings by `params["demo"]`.
"""

from __future__ import annotations

from dataclasses import dataclass

from exampc.store.db import Store
from exampc.store.models import Dataset, Job
from exampc.workers.jobs import Status, queue
from sqlalchemy import func, select

from exampc.learning import DEFAULT_EPOCHS, DEFAULT_TREES


@dataclass(frozen=True)
class DemoCampaign:
    """A campaign of the demo: `name` is its dataset's name; duration in s."""

    name: str
    scenario: str
    n: int
    duration: float
    tuning: str | None = None
    seed: int = 0

    def params(self) -> dict:
        params = {"scenario": self.scenario, "n": self.n, "seed": self.seed, "name": self.name}
        params["duration"] = self.duration
        if self.tuning is not None:
            params["tuning"] = self.tuning
        return params


@dataclass(frozen=True)
class DemoTraining:
    """A training run on every demo dataset: target trajectory | kpi, algo as in `train`."""

    target: str
    algo: str
    trees: int = DEFAULT_TREES
    epochs: int = DEFAULT_EPOCHS
    only: tuple[str, ...] | None = None  # the campaigns it trains on (None: every one)
    previous_plan: bool = False  # an approximate NMPC warm-started from the previous plan
    previous_kpis: bool = False  # a KPI monitor of the previous step's KPIs too

    def params(self, dataset_id: int, campaign: str) -> dict:
        name = f"{campaign}/{self.target}/{self.algo}" + ("/warm" if self.previous_plan else "")
        name += "/previous" if self.previous_kpis else ""
        extra = {"previous_plan": True} if self.previous_plan else {}
        extra |= {"previous_kpis": True} if self.previous_kpis else {}
        return {
            "dataset_id": dataset_id,
            "target": self.target,
            "algo": self.algo,
            "kpis": None,
            "seed": 0,
            "trees": self.trees,
            "epochs": self.epochs,
            "demo": name,
            **extra,
        }


@dataclass(frozen=True)
class DemoPlan:
    campaigns: tuple[DemoCampaign, ...]
    trainings: tuple[DemoTraining, ...]

    def trainings_of(self, campaign: str) -> tuple[DemoTraining, ...]:
        return tuple(t for t in self.trainings if t.only is None or campaign in t.only)


PLANS = {
    # For tests: seconds of driving, the fast models only.
    "tiny": DemoPlan(
        campaigns=(DemoCampaign("demo-avp-baseline", "avp", n=3, duration=5.0),),
        trainings=(
            DemoTraining("trajectory", "forest", trees=5),
            DemoTraining("kpi", "forest", trees=5),
        ),
    ),
    # What `exampc up` seeds: two tunings of the same AVP scenarios (so the
    # explanations can be compared side by side), short racing runs, and every model.
    # Many short runs rather than few long ones, for the same driving: the split by
    # run then tests on 3 AVP runs and trains racing on 3 of 5, so skill means something.
    "demo": DemoPlan(
        campaigns=(
            DemoCampaign("demo-avp-baseline", "avp", n=16, duration=15.0, tuning="baseline"),
            DemoCampaign("demo-avp-speed", "avp", n=16, duration=15.0, tuning="speed"),
            DemoCampaign("demo-racing", "racing", n=5, duration=9.0),
        ),
        trainings=(
            DemoTraining("trajectory", "forest"),
            # the faithful approximation: the correction to the NMPC's warm start
            DemoTraining("trajectory", "forest", previous_plan=True),
            DemoTraining("kpi", "forest"),
            DemoTraining("kpi", "symbolic"),
            # the live page's monitor (the newest): the next solve from the last one's KPIs
            DemoTraining("kpi", "forest", previous_kpis=True),
            # the nets take minutes: the MSE vs RESAFE comparison on one dataset
            DemoTraining("trajectory", "net-mse", epochs=40, only=("demo-avp-baseline",)),
            DemoTraining("trajectory", "net-resafe", epochs=40, only=("demo-avp-baseline",)),
        ),
    ),
}


@dataclass(frozen=True)
class SeedState:
    """Where the demo seed stands: jobs it will have in all, how many ended, failures."""

    seeded: bool  # False: the store holds other data, and the demo stays out of it
    jobs: int
    ended: int
    failed: tuple[str, ...]

    @property
    def finished(self) -> bool:
        return self.seeded and self.ended == self.jobs


def stopped(job: Job) -> bool:
    """Ended without its result: failed, or cancelled by a user."""
    return Status(job.status).ended and job.status != Status.DONE


def reconcile(store: Store, size: str = "demo") -> SeedState:
    """Queue what the demo plan still lacks; returns the state of the seed.

    One write transaction, so two starts at once cannot both queue the same job.
    """
    plan = PLANS[size]
    names = {c.name for c in plan.campaigns}
    with store.write() as session:
        jobs = session.scalars(select(Job).order_by(Job.id)).all()
        campaigns = {
            j.params.get("name"): j
            for j in jobs
            if j.kind == "campaign" and j.params.get("name") in names
        }
        if not campaigns and (jobs or session.scalar(select(func.count()).select_from(Dataset))):
            return SeedState(seeded=False, jobs=0, ended=0, failed=())
        trainings = {
            j.params["demo"]: j for j in jobs if j.kind == "train" and j.params.get("demo")
        }
        for campaign in plan.campaigns:
            job = campaigns.get(campaign.name)
            if job is None:
                campaigns[campaign.name] = queue(session, "campaign", campaign.params())
            elif job.status == Status.DONE:
                for training in plan.trainings_of(campaign.name):
                    params = training.params(job.result["dataset_id"], campaign.name)
                    if params["demo"] not in trainings:
                        trainings[params["demo"]] = queue(session, "train", params)
        # a failed or cancelled campaign ends its branch: no trainings will follow it
        expected = sum(
            1 + len(plan.trainings_of(c.name)) if not stopped(campaigns[c.name]) else 1
            for c in plan.campaigns
        )
        ended = [j for j in (*campaigns.values(), *trainings.values()) if Status(j.status).ended]
        failed = tuple(
            f"job {j.id} ({j.kind}) {j.status}: {j.error or 'by a user'}"
            for j in ended
            if j.status != Status.DONE
        )
    return SeedState(seeded=True, jobs=expected, ended=len(ended), failed=failed)
