"""`exampc simulate racing --budget MS`: the real-time mode, each solve cut to a time budget.

What a budget does is measured in bench/bench_racing.py (--modes budget15); here,
what it means: a budget too small for a second SQP iteration leaves every warm-started
solve at one iteration, where the converged runs take more.
"""

from __future__ import annotations

import pandas as pd
from click.testing import CliRunner
from exampc.cli import main


def race(tmp_path, *extra: str):
    out = tmp_path / "race.parquet"
    args = ["simulate", "racing", "--track", "builtin", "--laps", "0.02", "--out", str(out)]
    result = CliRunner().invoke(main, [*args, *extra])
    return result, out


def test_a_budget_cuts_every_warm_started_solve(tmp_path):
    result, out = race(tmp_path, "--budget", "0.001")
    assert result.exit_code == 0, result.output
    assert "solve time median" in result.output and "failed solves" in result.output
    iterations = pd.read_parquet(out)["kpi_sqp_iter"].to_numpy()
    assert iterations[0] > 1  # the first solve is a cold start: not budgeted
    assert set(iterations[1:]) == {1}
    converged, out = race(tmp_path)
    assert converged.exit_code == 0, converged.output
    assert pd.read_parquet(out)["kpi_sqp_iter"].to_numpy()[1:].max() > 1


def test_a_budget_must_be_positive(tmp_path):
    for bad in ("0", "-5"):
        result, out = race(tmp_path, "--budget", bad)
        assert result.exit_code == 2
        assert "--budget" in result.output and "must be positive milliseconds" in result.output
        assert not out.exists()
