"""`exampc train` on a SYNTHETIC Parquet log (tests/fixtures_learning.py)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from exampc.cli import main
from fixtures_learning import synthetic_log

from exampc.learning.serialize import load_model


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "synthetic.parquet"
    synthetic_log(n_runs=10, steps=30).write_parquet(path)
    return path


def test_train_forest_prints_metrics_and_writes_a_loadable_model(log_file, tmp_path):
    out = tmp_path / "forest.model"
    args = ["train", str(log_file), "--target", "trajectory", "--algo", "forest", "--out", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "300 instances of 10 runs" in result.output
    assert "coef_mse" in result.output and "violating" in result.output
    model, meta = load_model(out.read_bytes())
    assert meta["algo"] == "forest" and meta["output_names"][0] == "coef_vx_0_0"
    assert not set(meta["runs"]["train"]) & set(meta["runs"]["test"])
    x = synthetic_log(n_runs=1, steps=3, seed=5).features
    assert model.predict(x).shape == (3, len(meta["output_names"]))
    assert np.isfinite(meta["metrics"]["coef_mse"])


def test_train_net_on_kpis_is_refused_with_a_reason(log_file):
    result = CliRunner().invoke(
        main, ["train", str(log_file), "--target", "kpi", "--algo", "net-mse"]
    )
    assert result.exit_code != 0
    assert "use --target trajectory" in result.output


def test_train_symbolic_prints_the_formula(log_file):
    args = ["train", str(log_file), "--target", "kpi", "--algo", "symbolic", "--kpi", "solve_time"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "formula:" in result.output and "input_refv_error" in result.output


def test_train_names_a_bad_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("run,t\n0,x\n")
    result = CliRunner().invoke(main, ["train", str(bad)])
    assert result.exit_code != 0 and "bad.csv" in result.output


def test_train_with_the_previous_plan_takes_it_as_features(log_file, tmp_path):
    out = tmp_path / "warm.model"
    args = ["train", str(log_file), "--previous-plan", "--out", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    _, meta = load_model(out.read_bytes())
    warm = [f for f in meta["feature_names"] if f.startswith("prev_plan_")]
    assert warm == ["prev_plan_" + n.removeprefix("coef_") for n in meta["output_names"]]
    refused = CliRunner().invoke(main, [*args[:2], "--target", "kpi", "--previous-plan"])
    assert refused.exit_code != 0 and "previous plans are features" in refused.output
