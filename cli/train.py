"""`exampc train`: fit an approximate NMPC or a KPI monitor on a log file, print test metrics."""

from __future__ import annotations

from pathlib import Path

import click

from exampc.learning import ALGOS, DEFAULT_EPOCHS, DEFAULT_TREES, TARGETS
from exampc.learning.plan import DEFAULT_NORMALIZATION, NORMALIZATIONS

WORST_SHOWN = 5  # outputs listed by their skill


def _number(value) -> str:
    if value is None:
        return "n/a"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _echo_skill(metrics: dict) -> None:
    """The skill against the training runs' mean first: <= 0 is no better than that constant."""
    overall = metrics.get("skill")
    if overall is None:
        return
    verdict = "no better than predicting the mean" if overall <= 0 else "better than the mean"
    click.echo(f"  skill: {overall:.4g} ({verdict}; 1 - MSE / MSE of the training mean)")
    by_output = {k: v for k, v in metrics.get("skill_by_output", {}).items() if v is not None}
    worst = sorted(by_output.items(), key=lambda kv: kv[1])[:WORST_SHOWN]
    if len(by_output) > WORST_SHOWN:
        click.echo("  least skill: " + ", ".join(f"{k} {v:.4g}" for k, v in worst))


def _echo_metrics(title: str, metrics: dict) -> None:
    click.echo(title)
    _echo_skill(metrics)
    for key, value in metrics.items():
        if key == "skill" or (key == "skill_by_output" and len(value) > WORST_SHOWN):
            continue
        if key == "pareto":
            click.echo(f"  pareto front: {len(value)} formulas (complexity, training MSE)")
            for f in value:
                val = f.get("validation_mse")
                val = "" if val is None else f"  validation {val:.3g}"
                click.echo(f"    {f['complexity']:>3}  {f['loss']:.3g}{val}  {f['formula']}")
        elif isinstance(value, dict):
            inner = ", ".join(f"{k} {_number(v)}" for k, v in value.items())
            click.echo(f"  {key}: {inner}")
        elif isinstance(value, float):
            click.echo(f"  {key}: {value:.4g}")
        else:
            click.echo(f"  {key}: {value}")


@click.command("train")
@click.argument("dataset", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--target", type=click.Choice(TARGETS), default="trajectory", show_default=True)
@click.option("--algo", type=click.Choice(ALGOS), default="forest", show_default=True)
@click.option("--kpi", "kpis", multiple=True, help="KPI (without kpi_) to learn; repeatable.")
@click.option("--seed", default=0, show_default=True, help="Seed of the split and the model.")
@click.option(
    "--epochs", default=DEFAULT_EPOCHS, show_default=True, help="Training epochs of the nets."
)
@click.option("--trees", default=DEFAULT_TREES, show_default=True, help="Trees of the forest.")
@click.option(
    "--previous-kpis", is_flag=True, help="KPI monitors also see the previous step's KPIs."
)
@click.option("--budget", type=float, help="s, of the over-budget chance [the control period].")
@click.option(
    "--previous-plan", is_flag=True, help="Plans also see the previous step's plan (warm start)."
)
@click.option(
    "--normalization",
    type=click.Choice(NORMALIZATIONS),
    default=DEFAULT_NORMALIZATION,
    show_default=True,
    help="How plan coefficients weigh: each on its own, or by size within a variable.",
)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), help="Write the model.")
def train_command(
    dataset,
    target,
    algo,
    kpis,
    seed,
    epochs,
    trees,
    previous_kpis,
    budget,
    previous_plan,
    normalization,
    out,
) -> None:
    """Train on DATASET (a log file: Parquet, CSV or JSON lines) split 64/16/20 by run."""
    # Here, not at the top: torch and shap take seconds to import, every other command skips them.
    from exampc.ingest import LogError, read_log
    from exampc.learning.dataset import DatasetError
    from exampc.learning.serialize import dump_model
    from exampc.learning.train import TrainingError, train

    try:
        log = read_log(dataset)
    except LogError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"{dataset.name}: {len(log)} instances of {len(log.runs)} runs")
    if algo == "symbolic" and not kpis:
        kpis = ("cost",)
    bar = click.progressbar(length=epochs, label=f"training {algo}") if "net" in algo else None

    def progress(epoch, total, loss):
        bar.update(1)

    args = (log, target, algo, list(kpis) or None, seed, epochs, trees)
    options = {
        "previous_kpis": previous_kpis,
        "budget": budget,
        "normalization": normalization,
        "previous_plan": previous_plan,
    }
    try:
        if bar is None:
            click.echo(f"training {algo} on the {target} ...")
            result = train(*args, **options)
        else:
            with bar:
                result = train(*args, progress, **options)
    except (DatasetError, TrainingError) as exc:
        raise click.ClickException(str(exc)) from exc
    _echo_metrics(f"test runs ({algo}):", result.metrics)
    _echo_metrics("test runs (predicting the training mean, for scale):", result.baseline)
    if out is not None:
        out.write_bytes(dump_model(result.model, result.metadata))
        click.echo(f"model written to {out} ({out.stat().st_size} bytes)")
