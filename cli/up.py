"""`exampc up`: everything on one machine, on the embedded default.

The store (a SQLite file in the data folder, migrated), a worker with its local
Dask cluster, the API and the dashboard, each its own process with its log in
<data>/logs. An empty store is seeded with the demo (workers/demo.py). Ctrl-C
stops every process; a second start reuses the store and does not seed again.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import click

READY_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 15.0


def _interruptible() -> None:
    """In a child, before exec: SIGINT back to its default, so Python turns it into
    KeyboardInterrupt. `up` started in the background (nohup, a script, `&`) inherits
    SIGINT ignored, and its children would ignore the SIGINT that stops them cleanly."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@dataclass
class Services:
    """Child processes of `up`, started in order and stopped in reverse."""

    log_dir: Path
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, *args: str) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with open(self.log_dir / f"{name}.log", "ab") as log:
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "exampc.cli", *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,  # Ctrl-C reaches `up`, which stops them in order
                preexec_fn=_interruptible,
            )

    def dead(self) -> list[str]:
        return [name for name, p in self.procs.items() if p.poll() is not None]

    def stop(self) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut this short
        for proc in reversed(self.procs.values()):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for proc in reversed(self.procs.values()):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _wait_ready(url: str, services: Services) -> None:
    import httpx

    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if dead := services.dead():
            raise click.ClickException(_died(dead, services))
        try:
            if httpx.get(url, timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise click.ClickException(f"the API was not ready at {url} after {READY_TIMEOUT_S:g} s")


def _died(names: list[str], services: Services) -> str:
    logs = ", ".join(str(services.log_dir / f"{n}.log") for n in names)
    return f"{', '.join(names)} stopped unexpectedly; see {logs}"


def _follow_seed(store, size: str, services: Services) -> None:
    """Queue the demo and show its progress until every job of it has ended."""
    from exampc.workers.demo import reconcile
    from tqdm import tqdm

    state = reconcile(store, size)
    if not state.seeded:
        click.echo("store holds data already: no demo seed")
        return
    if state.finished:
        click.echo("demo seed is in place")
        return
    with tqdm(total=state.jobs, desc="seeding the demo", unit="job") as bar:
        while not state.finished:
            if dead := services.dead():
                raise click.ClickException(_died(dead, services))
            time.sleep(1.0)
            state = reconcile(store, size)
            bar.total, bar.n = state.jobs, state.ended
            bar.refresh()
    for failure in state.failed:
        click.echo(f"demo job failed: {failure}", err=True)
    if state.failed:
        click.echo(f"demo seed ended with {len(state.failed)} failed job(s) of {state.jobs}")
    else:
        click.echo("demo seed done: every dashboard page has data")


@click.command()
@click.option("--data-dir", type=click.Path(file_okay=False, path_type=Path), help="data folder")
@click.option("--host", help="address the API and dashboard bind (default: EXAMPC_API_HOST)")
@click.option("--api-port", type=int, help="API port (default: EXAMPC_API_PORT, 8000)")
@click.option("--dashboard-port", type=int, default=8050, show_default=True)
@click.option(
    "--demo",
    type=click.Choice(["demo", "tiny", "none"]),
    default="demo",
    show_default=True,
    help="what to seed an empty store with",
)
def up(data_dir, host, api_port, dashboard_port, demo) -> None:
    """Start the store, a worker, the API and the dashboard on this machine."""
    # The children read the same settings from the environment.
    for name, value in (("DATA_DIR", data_dir), ("API_HOST", host), ("API_PORT", api_port)):
        if value is not None:
            os.environ[f"EXAMPC_{name}"] = str(value)
    from exampc.config import ensure_api_token, get_settings
    from exampc.store import open_store

    settings = get_settings()
    store = open_store(settings.url)  # the one upgrade of this start: the children skip it
    token, created = ensure_api_token(settings)
    os.environ["EXAMPC_API_TOKEN"] = token
    api_url = settings.api_url
    services = Services(settings.data_dir / "logs")
    stop = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # stop cleanly on SIGTERM too
    try:
        services.start("worker", "worker", "--no-upgrade")
        services.start(
            "api", "api", "--no-upgrade",
            "--host", settings.api_host, "--port", str(settings.api_port),
        )  # fmt: skip
        services.start(
            "dashboard", "dashboard", "--host", settings.api_host,
            "--port", str(dashboard_port), "--api-url", api_url,
        )  # fmt: skip
        _wait_ready(f"{api_url}/health/ready", services)
        click.echo(f"store      {settings.url}")
        click.echo(
            f"API        {api_url} (OpenAPI at http://{settings.api_host}:{settings.api_port}/docs)"
        )
        click.echo(f"dashboard  http://{settings.api_host}:{dashboard_port}/")
        click.echo(f"logs       {services.log_dir}")
        if created:
            click.echo(f"write token created in {settings.token_file} (owner-only)")
        if demo != "none":
            _follow_seed(store, demo, services)
        click.echo("running; Ctrl-C stops everything")
        while not (dead := services.dead()):
            time.sleep(0.5)
        raise click.ClickException(_died(dead, services))
    except KeyboardInterrupt:
        click.echo("stopping ...")
    finally:
        services.stop()
        store.close()
        signal.signal(signal.SIGTERM, stop)
    click.echo("stopped")
