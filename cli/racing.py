"""`exampc simulate racing`: laps of a track in closed loop, written in the upload format."""

from __future__ import annotations

import click
import numpy as np
from exampc.cli.simulate import simulate
from tqdm import tqdm


@simulate.command("racing")
@click.option(
    "--track",
    "track_arg",
    default="builtin",
    show_default=True,
    help="A track CSV (x_m, y_m, w_tr_right_m, w_tr_left_m), 'builtin' or 'circuit' (with "
    "chicanes, a hairpin and narrow stretches), both generated from --seed, or "
    "'builtin:<seed>' / 'circuit:<seed>' generated from that seed.",
)
@click.option("--laps", default=1.0, show_default=True, help="Laps to race.")
@click.option("--seed", default=0, show_default=True, help="Generated track and start draw.")
@click.option("--solver", default=None, help="NLP solver (default: the racing default).")
@click.option(
    "--budget",
    type=float,
    default=None,
    help="Time budget per solve (ms), as on the car: no SQP iteration starts that would end "
    "past it. Default: every solve converges (reproducible runs, for datasets).",
)
@click.option(
    "--out", type=click.Path(dir_okay=False, writable=True), required=True, help="Parquet file."
)
def racing(track_arg, laps, seed, solver, budget, out) -> None:
    """Autonomous racing: a lap-time NMPC on a track file or the built-in track."""
    from exampc.nmpc import ACCEPTED, SOLVERS
    from exampc.scenarios import racing as scenario
    from exampc.tracks import TrackError, lap_lines, track_from_arg

    solver = solver or scenario.DEFAULT_SOLVER
    if solver not in SOLVERS:
        raise click.BadParameter(f"choose one of {sorted(SOLVERS)}", param_hint="--solver")
    if laps <= 0:
        raise click.BadParameter("must be positive", param_hint="--laps")
    if budget is not None and not budget > 0:
        raise click.BadParameter(
            f"must be positive milliseconds, got {budget}", param_hint="--budget"
        )
    try:
        track = track_from_arg(track_arg, seed)
    except TrackError as err:
        raise click.ClickException(str(err)) from err
    click.echo(f"track {track.name}: {track.length:.0f} m")
    with tqdm(total=1000, unit="‰", desc="racing") as bar:

        def progress(fraction: float) -> None:
            bar.update(round(1000 * fraction) - bar.n)

        log = scenario.race(
            track, laps=laps, seed=seed, solver=solver, progress=progress,
            budget=None if budget is None else budget * 1e-3,
        )  # fmt: skip
    log.write_parquet(out)
    click.echo(f"{len(log)} steps -> {out} ({log.meta['end_reasons'][str(seed)]})")
    solve = log.kpis["solve_time"] * 1e3
    fallbacks = int(np.sum(~np.isin(log.kpis["status"], [int(s) for s in ACCEPTED])))
    click.echo(
        f"solve time median {np.median(solve):.1f} ms, p99 {np.percentile(solve, 99):.1f} ms"
        f" ({np.mean(solve > scenario.CONTROL_PERIOD * 1e3):.1%} over the"
        f" {scenario.CONTROL_PERIOD * 1e3:g} ms period); failed solves (fallback plan) {fallbacks}"
    )
    qss = log.meta["qss_lap_time"]
    for line in lap_lines(log.meta["lap_times"], qss, log.meta["qss_start_lap_time"]):
        click.echo(line)
    if not log.meta["lap_times"]:
        click.echo(f"no lap completed (QSS centerline lap {qss:.2f} s)")
