"""`exampc worker`, `exampc ingest` and `exampc campaign`: the store-backed commands."""

from __future__ import annotations

import sys
import time

import click

from exampc.ingest import DEFAULT_OL_STEP, parse_bounds
from exampc.spline import DEFAULT_ORDER, DEFAULT_REGIONS, DEFAULT_SECTIONS


def _bounds(texts: tuple[str, ...]) -> dict[str, tuple[float, float]] | None:
    """--bound VAR=LO:HI options, read by the one bounds parser."""
    out = {}
    for text in texts:
        var, _, span = text.partition("=")
        try:
            out.update(parse_bounds({var.strip(): span.split(":")}))
        except ValueError:
            raise click.BadParameter(f"{text!r} is not VAR=LO:HI (e.g. w=-1.5:1.5)") from None
    return out or None


def _step(text: str) -> tuple[str, float]:
    try:
        var, step = text.split("=", 1)
        return var.strip(), float(step)
    except ValueError:
        raise click.BadParameter(f"{text!r} is not VAR=S (e.g. u=0.1)") from None


@click.command()
@click.argument("file", type=click.Path(exists=True, dir_okay=False))
@click.option("--ol-step", type=float, help=f"s between OL samples (default {DEFAULT_OL_STEP})")
@click.option("--horizon", type=float, help="OL horizon T_H in s")
@click.option("--sections", type=int, help=f"spline sections N_S (default {DEFAULT_SECTIONS})")
@click.option("--order", type=int, help=f"Legendre order M (default {DEFAULT_ORDER})")
@click.option("--regions", type=int, help=f"hull regions per section (default {DEFAULT_REGIONS})")
@click.option("--bound", "bounds", multiple=True, help="VAR=LO:HI, repeatable")
@click.option("--ol-steps", "steps", multiple=True, help="VAR=S, a variable's own step; repeatable")
@click.option("--held", multiple=True, help="VAR held over each interval (zero-order hold)")
@click.option("--name", help="dataset name (default: the file's stem)")
def ingest(file, ol_step, horizon, sections, order, regions, bounds, steps, held, name) -> None:
    """Validate the operational log FILE and store it as a dataset; prints the dataset id."""
    from exampc.config import get_settings
    from exampc.store import open_store
    from exampc.store.repository import ingest_file

    from exampc.ingest import LogError, Overrides

    overrides = Overrides(
        ol_step=ol_step,
        horizon=horizon,
        sections=sections,
        order=order,
        regions=regions,
        bounds=_bounds(bounds),
        ol_steps=dict(_step(s) for s in steps) or None,
        held=list(held) or None,
    )
    store = open_store()
    try:
        limit = get_settings().upload_max_bytes
        dataset_id = ingest_file(store, file, overrides, name, max_bytes=limit)
    except LogError as exc:
        click.echo(f"refused: {exc}", err=True)
        sys.exit(2)
    finally:
        store.close()
    click.echo(dataset_id)


@click.command()
@click.option("--once", is_flag=True, help="exit when no job is waiting")
@click.option("--dask-workers", type=int, help="local Dask worker processes (default: per core)")
@click.option(
    "--upgrade/--no-upgrade",
    default=True,
    show_default=True,
    help="upgrade the store's schema first (`exampc up` upgraded it already)",
)
def worker(once: bool, dask_workers: int | None, upgrade: bool) -> None:
    """Run durable jobs from the store (EXAMPC_DATABASE_URL), scenarios fanned out on Dask."""
    import logging

    from exampc.config import get_settings
    from exampc.store import open_store
    from exampc.workers.worker import Worker

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    settings = get_settings()
    store = open_store(settings.url, upgrade=upgrade)
    Worker(store, settings, dask_workers=dask_workers).run(once=once)


def follow_job(job_id: int, poll_s: float = 0.5) -> str:
    """Print a job's progress until it ends; returns its final status."""
    from exampc.store import open_store
    from exampc.workers.jobs import Status, get_job
    from tqdm import tqdm

    store = open_store()
    with tqdm(desc=f"job {job_id}", unit="part") as bar:
        while True:
            job = get_job(store, job_id)
            bar.total = job.total
            bar.n = job.done
            bar.refresh()
            if Status(job.status).ended:
                break
            time.sleep(poll_s)
    store.close()
    if job.status != Status.DONE:
        click.echo(f"job {job_id} {job.status}: {job.error}", err=True)
    else:
        click.echo(f"job {job_id} done: {job.result}")
    return job.status


@click.command()
@click.option("--scenario", "kind", default="avp", show_default=True, help="avp or racing")
@click.option(
    "-n", "--scenarios", "n", type=int, help="number of scenarios (default: the campaign job's)"
)
@click.option("--seed", default=0, show_default=True, help="seed of the scenario sampler")
@click.option("--tuning", default=None, help="cost tuning name (default: the scenario's)")
@click.option("--duration", type=float, default=None, help="s of closed loop per scenario")
@click.option("--name", default=None, help="dataset name (default: campaign-<job id>)")
@click.option("--follow/--no-follow", default=True, help="print progress until the job ends")
def campaign(kind, n, seed, tuning, duration, name, follow) -> None:
    """Submit a simulation campaign as a job; `exampc worker` runs it. Prints the job id."""
    params = {"scenario": kind, "n": n, "seed": seed, "tuning": tuning, "duration": duration}
    submit_campaign({**params, "name": name}, follow)


def submit_campaign(params: dict, follow: bool, kind: str = "campaign") -> None:
    """Queue a simulation job, a campaign or (kind "live") a live run, with None parameters
    taking the defaults; print its id, maybe follow it."""
    from exampc.store import open_store
    from exampc.workers.jobs import Status, submit

    store = open_store()
    job_id = submit(store, kind, {k: v for k, v in params.items() if v is not None})
    store.close()
    click.echo(job_id)
    if follow and follow_job(job_id) != Status.DONE:
        sys.exit(1)
