"""`exampc embedding`: the dimensionality report of a spline layout, and a demo plot."""

from __future__ import annotations

import click
import numpy as np

from exampc.hull import envelope, region_times
from exampc.spline import (
    DEFAULT_ORDER,
    DEFAULT_REGIONS,
    DEFAULT_SECTIONS,
    LayoutError,
    SplineLayout,
    decode,
    dimensionality,
    fit,
)


def demo_signal(t: np.ndarray) -> np.ndarray:
    """A synthetic speed profile (m/s) over t (s): accelerate, cruise, brake for a corner."""
    return 20 + 8 * np.tanh(t - 1.5) - 12 * np.exp(-((t - 5.0) ** 2) / 0.8)


@click.command()
@click.option("--horizon", default=7.0, show_default=True, help="Horizon T_H in s.")
@click.option("--sections", default=DEFAULT_SECTIONS, show_default=True, help="Sections N_S.")
@click.option(
    "--order", default=DEFAULT_ORDER, show_default=True, help="Legendre order M per section."
)
@click.option(
    "--regions", default=DEFAULT_REGIONS, show_default=True, help="Hull regions K per section."
)
@click.option("--step", default=0.02, show_default=True, help="Sampling step of the horizon, s.")
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, writable=True),
    help="Write a PNG: a synthetic speed profile fitted as a spline, with its hull envelope.",
)
def embedding(horizon, sections, order, regions, step, plot) -> None:
    """Print how many numbers the Legendre-spline embedding saves."""
    try:
        layout = SplineLayout(horizon, sections, order, regions)
        report = dimensionality(layout, step)
    except LayoutError as exc:
        raise click.BadParameter(str(exc)) from exc
    click.echo(
        f"layout: T_H = {horizon:g} s, N_S = {layout.n_sections}, M = {order}, K = {regions}"
    )
    click.echo(report)
    if plot:
        _plot(layout, step, plot)


def _plot(layout: SplineLayout, step: float, path: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise click.ClickException("--plot needs matplotlib: pip install 'exampc[plot]'") from exc

    grid = layout.grid(step)
    samples = demo_signal(grid)
    try:
        result = fit(layout, grid, samples, continuity=1)
    except LayoutError as exc:
        raise click.ClickException(str(exc)) from exc
    dense = np.linspace(0, layout.horizon, 1000)
    lo, hi = envelope(layout, result.coefs)
    fig, ax = plt.subplots(figsize=(8, 4))
    spans = region_times(layout)
    for s in range(layout.n_sections):
        for k in range(layout.n_regions):
            ax.fill_between(spans[s, k], lo[s, k], hi[s, k], color="gold", alpha=0.35, lw=0)
    for edge in layout.section_times[1:-1]:
        ax.axvline(edge, color="grey", ls=":", lw=1)
    ax.plot(grid, samples, ".", ms=2, color="black", label=f"{len(grid)} samples")
    label = f"{layout.n_coef} coefficients (RMS fit error {result.residual:.3f} m/s)"
    ax.plot(dense, decode(layout, result.coefs, dense), color="tab:blue", label=label)
    ax.set_xlabel("t in horizon (s)")
    ax.set_ylabel("speed (m/s), synthetic")
    ax.set_title("Legendre-spline embedding with regional convex hulls")
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    click.echo(f"plot written to {path}")
