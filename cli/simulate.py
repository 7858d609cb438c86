"""`exampc simulate`: closed-loop campaigns written in the upload format.

`simulate` is a click group; each scenario kind adds its own command. To attach
another kind (e.g. racing) from its own module::

    from exampc.cli.simulate import simulate

    @simulate.command("racing")
    @click.option(...)
    def racing(...): ...

and import that module in `cli/__init__.py` before `main.add_command(simulate)`
(importing it is what registers the command on the group).
"""

from __future__ import annotations

import click
from tqdm import tqdm

from exampc.scenarios import CAMPAIGN_SIZE


@click.group()
def simulate() -> None:
    """Run closed-loop NMPC simulations and write their log (Parquet)."""


@simulate.command("avp")
@click.option(
    "--scenarios", "n", default=CAMPAIGN_SIZE, show_default=True, help="Number of scenarios."
)
@click.option("--duration", default=60.0, show_default=True, help="Longest run, s.")
@click.option("--seed", default=0, show_default=True, help="Seed of the scenario sample.")
@click.option(
    "--tuning",
    type=click.Choice(["baseline", "speed", "lateral"]),
    default="baseline",
    show_default=True,
    help="Cost tuning of the NMPC.",
)
@click.option("--solver", default=None, help="NLP solver (default: the AVP default).")
@click.option("--out", type=click.Path(dir_okay=False, writable=True), help="Parquet file.")
@click.option(
    "--store",
    "to_store",
    is_flag=True,
    help="Submit as a campaign job to the store (run by `exampc worker`) and follow it.",
)
@click.option(
    "--live",
    is_flag=True,
    help="Run one scenario as a live job (`exampc worker` runs it): its instances reach the "
    "store as it runs, for the dashboard's live page to follow.",
)
@click.option(
    "--realtime/--fast",
    default=True,
    show_default=True,
    help="--live: pace the closed loop to the wall clock, or run it as fast as it goes.",
)
@click.pass_context
def avp(ctx, n, duration, seed, tuning, solver, out, to_store, live, realtime) -> None:
    """Automated valet parking: randomized parking-lot scenarios in closed loop."""
    from exampc.nmpc import SOLVERS
    from exampc.scenarios import avp as scenarios

    if live:
        from click.core import ParameterSource
        from exampc.cli.store import submit_campaign

        if solver or out or to_store:
            raise click.BadParameter("--live takes neither --solver, --out nor --store")
        if ctx.get_parameter_source("n") != ParameterSource.DEFAULT and n != 1:
            raise click.BadParameter("a live run simulates one scenario", param_hint="--scenarios")
        params = {"scenario": "avp", "seed": seed, "tuning": tuning, "duration": duration}
        click.echo("follow it on the dashboard's live page (the run is marked live)", err=True)
        return submit_campaign({**params, "realtime": realtime}, follow=True, kind="live")
    if to_store:
        from exampc.cli.store import submit_campaign

        if solver or out:
            raise click.BadParameter("--store takes neither --solver nor --out")
        params = {"scenario": "avp", "n": n, "seed": seed, "tuning": tuning, "duration": duration}
        return submit_campaign(params, follow=True)
    if out is None:
        raise click.BadParameter("give --out FILE (or --store)", param_hint="--out")

    solver = solver or scenarios.DEFAULT_SOLVER
    if solver not in SOLVERS:
        raise click.BadParameter(f"choose one of {sorted(SOLVERS)}", param_hint="--solver")
    if n < 1 or duration <= 0:
        raise click.BadParameter("--scenarios must be >= 1 and --duration > 0")
    with tqdm(total=n, unit="scenario", desc="avp") as bar:
        log = scenarios.run_campaign(
            n, duration, seed, tuning, progress=lambda done, total: bar.update(1), solver=solver
        )
    log.write_parquet(out)
    reasons = list(log.meta["end_reasons"].values())
    click.echo(
        f"{len(log)} steps of {n} runs -> {out} "
        f"(parked: {reasons.count('parked')}, solver {solver}, tuning {tuning})"
    )
