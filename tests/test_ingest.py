"""Reading operational logs: formats, metadata sources, fitting of samples, refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures_store import (
    BAD_UPLOADS,
    LAYOUT,
    OL_STEP,
    UPLOAD_LIMIT,
    assert_same_log,
    make_log,
    sampled_frame,
)

from exampc.ingest import LogError, Overrides, read_log, read_log_bytes
from exampc.spline import SplineLayout, decode

META = {"layout": LAYOUT.to_dict(), "bounds": {"w": [-1.5, 1.5]}, "kind": "synthetic"}


def test_parquet_round_trip_keeps_every_array_and_the_metadata(tmp_path):
    log = make_log(n_runs=3, steps=25)
    log.write_parquet(tmp_path / "log.parquet")
    back = read_log(tmp_path / "log.parquet")
    assert_same_log(log, back)
    # the control period, the median step of t, added where the log does not state it
    assert back.meta == {"kind": "synthetic", "control_period": pytest.approx(0.1)}


def test_csv_with_sidecar_metadata_reads_the_same_log(tmp_path):
    log = make_log(n_runs=2, steps=15)
    log.to_frame().to_csv(tmp_path / "log.csv", index=False)
    (tmp_path / "log.csv.json").write_text(json.dumps(META))
    back = read_log(tmp_path / "log.csv")
    np.testing.assert_allclose(back.coefs, log.coefs, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(back.run, log.run)
    assert back.bounds == log.bounds and back.layout == LAYOUT


def test_options_override_the_sidecar_and_the_parquet_metadata(tmp_path):
    log = make_log(n_runs=1, steps=10)
    log.write_parquet(tmp_path / "log.parquet")
    (tmp_path / "log.parquet.json").write_text(json.dumps({"bounds": {"w": [-3, 3]}}))
    back = read_log(tmp_path / "log.parquet", Overrides(regions=4, bounds={"vx": (0.0, 6.0)}))
    assert back.layout == SplineLayout(horizon=2.0, sections=2, order=3, regions=4)
    assert back.bounds == {"w": (-3.0, 3.0), "vx": (0.0, 6.0)}


def test_sampled_trajectories_are_fitted_into_the_stated_layout(tmp_path):
    log = make_log(n_runs=2, steps=12)
    sampled_frame(log).to_csv(tmp_path / "log.csv", index=False)
    opts = Overrides(ol_step=OL_STEP, sections=2, order=3)
    back = read_log(tmp_path / "log.csv", opts)
    assert back.layout == LAYOUT  # horizon = 40 samples x 0.05 s
    # The synthetic plans are cubic, so the fit recovers them to rounding.
    np.testing.assert_allclose(back.coefs, log.coefs, atol=1e-9)
    assert max(back.meta["fit_rms_max"].values()) < 1e-9
    assert back.meta["ol_step"] == OL_STEP


def test_sampled_trajectories_are_joined_continuously_with_default_layout(tmp_path):
    log = make_log(n_runs=1, steps=5)
    sampled_frame(log).to_csv(tmp_path / "log.csv", index=False)
    back = read_log(tmp_path / "log.csv", Overrides(ol_step=OL_STEP))
    assert (back.layout.n_sections, back.layout.order) == (3, 4)  # the stated defaults
    joints = back.layout.section_times[1:-1]
    left = decode(back.layout, back.coefs, joints - 1e-12)
    right = decode(back.layout, back.coefs, joints + 1e-12)
    np.testing.assert_allclose(left, right, atol=1e-9)


def test_json_lines_and_a_log_without_run_column(tmp_path):
    log = make_log(n_runs=1, steps=8)
    log.to_frame().drop(columns=["run"]).to_json(
        tmp_path / "log.jsonl", orient="records", lines=True, double_precision=15
    )
    back = read_log(tmp_path / "log.jsonl", Overrides(horizon=2.0, sections=2, order=3))
    np.testing.assert_array_equal(back.run, np.zeros(8, dtype=int))
    np.testing.assert_allclose(back.coefs, log.coefs, atol=1e-13)


def test_text_run_ids_are_kept_and_time_restarts_per_run(tmp_path):
    frame = make_log(n_runs=2, steps=6).to_frame()
    frame["run"] = np.where(frame["run"] == 0, "morning", "evening")
    frame.to_csv(tmp_path / "log.csv", index=False)
    back = read_log(tmp_path / "log.csv", Overrides(horizon=2.0))
    assert list(back.runs) == ["morning", "evening"]


def test_bounds_must_name_a_variable_of_the_log(tmp_path):
    make_log(n_runs=1, steps=5).write_parquet(tmp_path / "log.parquet")
    with pytest.raises(LogError, match="bounds name 'speed', which is not one of"):
        read_log(tmp_path / "log.parquet", Overrides(bounds={"speed": (0.0, 1.0)}))


def test_bytes_upload_needs_a_known_suffix():
    with pytest.raises(LogError, match=r"log.xlsx: unknown format"):
        read_log_bytes(b"t,kpi_cost\n0,1\n", "log.xlsx")


@pytest.mark.parametrize(("case", "write", "message"), BAD_UPLOADS, ids=[c[0] for c in BAD_UPLOADS])
def test_bad_upload_is_refused_naming_file_row_and_column(tmp_path, case, write, message):
    path = write(tmp_path)
    with pytest.raises(LogError) as refused:
        read_log(path, max_bytes=UPLOAD_LIMIT)
    assert message in str(refused.value)


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    log = make_log(n_runs=1, steps=4)
    text = log.to_frame().to_csv(index=False)
    (tmp_path / "log.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    back = read_log(tmp_path / "log.csv", Overrides(horizon=2.0, sections=2, order=3))
    assert back.feature_names == log.feature_names and len(back) == 4


def test_a_sidecar_that_is_not_json_is_refused(tmp_path):
    make_log(n_runs=1, steps=4).write_parquet(tmp_path / "log.parquet")
    (tmp_path / "log.parquet.json").write_text("{horizon: 4}")
    with pytest.raises(LogError, match=r"log.parquet: sidecar log.parquet.json is not valid JSON"):
        read_log(tmp_path / "log.parquet")


def test_json_lines_with_text_in_a_number_name_the_row(tmp_path):
    frame = make_log(n_runs=1, steps=6).to_frame().astype({"input_w": object})
    frame.loc[4, "input_w"] = "left"
    frame.to_json(tmp_path / "log.jsonl", orient="records", lines=True)
    with pytest.raises(LogError, match=r"log.jsonl, row 5, column 'input_w': holds text 'left'"):
        read_log(tmp_path / "log.jsonl", Overrides(horizon=2.0))


def shooting_frame(rows: int = 6, n: int = 10, step: float = 0.1, seed: int = 1):
    """SYNTHETIC log in the multiple-shooting layout: states p, v at k = 0..N (cubic in
    time), control a at k = 0..N-1 held over each interval."""
    import pandas as pd

    rng = np.random.default_rng(seed)
    t = np.arange(n + 1) * step
    frame = {"t": np.arange(rows) * step, "input_p": rng.normal(size=rows)}
    frame |= {"kpi_cost": rng.random(rows), "kpi_solve_time": rng.random(rows) * 1e-2}
    cubic = rng.normal(size=(rows, 2, 4))
    for v, var in enumerate(("p", "v")):
        values = sum(cubic[:, v, j, None] * t**j for j in range(4))
        frame |= {f"ol_{var}_{k}": values[:, k] for k in range(n + 1)}
    held = rng.normal(size=(rows, n))
    frame |= {f"ol_a_{k}": held[:, k] for k in range(n)}
    return pd.DataFrame(frame), held


def test_states_at_n_plus_1_and_held_controls_at_n_with_a_chosen_layout(tmp_path):
    from exampc.spline import fit_steps

    frame, held = shooting_frame()
    frame.to_csv(tmp_path / "ms.csv", index=False)
    back = read_log(tmp_path / "ms.csv", Overrides(ol_step=0.1))
    # the horizon is N intervals; the default 3 sections of order 4 do not fit 11 samples
    assert (back.layout.horizon, back.layout.sections, back.layout.order) == (1.0, 2, 3)
    assert back.meta["layout_choice"].startswith("sections=2, order=3: the most coefficients")
    sampling = back.meta["ol_sampling"]
    assert sampling["a"] == {"samples": 10, "held": True, "step": 0.1}
    assert sampling["p"] == {"samples": 11, "held": False, "step": 0.1}
    # states are cubic: recovered exactly; the control is the step function's projection
    t = np.linspace(0, 1, 11)
    p = back.coefs[:, back.variables.index("p")]
    np.testing.assert_allclose(decode(back.layout, p, t), frame.filter(like="ol_p_"), atol=1e-9)
    step_fit = fit_steps(back.layout, t, held)
    np.testing.assert_allclose(back.coefs[:, back.variables.index("a")], step_fit.coefs)
    assert back.meta["fit_rms_max"]["a"] == pytest.approx(step_fit.residual.max())
    assert back.meta["fit_rms_max"]["a"] > 0.1  # jumps a polynomial cannot follow, reported
    assert back.meta["fit_rms_max"]["p"] < 1e-9


def test_a_layout_that_cannot_fit_is_refused_with_one_that_can(tmp_path):
    frame, _ = shooting_frame()
    frame.drop(columns=["ol_p_10", "ol_v_10"]).to_csv(tmp_path / "ms.csv", index=False)
    with pytest.raises(LogError) as refused:
        read_log(tmp_path / "ms.csv", Overrides(ol_step=0.1, sections=3, order=4))
    message = str(refused.value)
    assert "p: 10 samples 0.1 s apart leave 3 in section 1; order 4 needs at least 5" in message
    assert message.endswith("10 samples: try sections=2, order=3")
    # the suggestion is taken
    back = read_log(tmp_path / "ms.csv", Overrides(ol_step=0.1, sections=2, order=3))
    assert "layout_choice" not in back.meta


def test_per_variable_steps_and_times_and_sampled_controls(tmp_path):
    frame, _ = shooting_frame()
    meta = {
        "ol_step": 0.1,
        "held": [],  # the controls are points of the trajectory, not held
        "ol_steps": {"a": 0.2},
        "ol_times": {"v": (np.linspace(0, 1, 11) ** 2).tolist()},  # denser early on
        "layout": {"horizon": 1.0, "sections": 1, "order": 3},
    }
    (tmp_path / "ms.csv.json").write_text(json.dumps(meta))
    frame = frame.drop(columns=[f"ol_a_{k}" for k in range(6, 10)])  # a: 0, 0.2, ..., 1 s
    frame.to_csv(tmp_path / "ms.csv", index=False)
    back = read_log(tmp_path / "ms.csv")
    assert back.layout.horizon == 1.0
    assert back.meta["ol_sampling"]["a"] == {"samples": 6, "held": False, "step": 0.2}
    assert back.meta["ol_sampling"]["v"]["times"][2] == pytest.approx(0.04)
    for key in ("ol_steps", "ol_times", "held"):
        assert key not in back.meta  # said once, in ol_sampling
    from exampc.spline import fit

    points = fit(back.layout, np.linspace(0, 1, 6), frame.filter(like="ol_a_").to_numpy())
    np.testing.assert_allclose(back.coefs[:, back.variables.index("a")], points.coefs)
    meta["ol_times"] = {"v": [0.0, 0.5]}
    (tmp_path / "ms.csv.json").write_text(json.dumps(meta))
    with pytest.raises(LogError, match=r"ol_times of v must be 11 numbers \(s\)"):
        read_log(tmp_path / "ms.csv")
    meta["ol_times"], meta["held"] = {}, ["speed"]
    (tmp_path / "ms.csv.json").write_text(json.dumps(meta))
    with pytest.raises(LogError, match=r"held must list variables of \['p', 'v', 'a'\]"):
        read_log(tmp_path / "ms.csv")


def test_a_row_short_within_one_variable_is_still_refused_with_the_row(tmp_path):
    frame, _ = shooting_frame()
    frame.loc[3, "ol_a_9"] = np.nan
    frame.to_csv(tmp_path / "ms.csv", index=False)
    with pytest.raises(LogError, match=r"ms.csv, row 4, column 'ol_a_9': is empty: ragged"):
        read_log(tmp_path / "ms.csv", Overrides(ol_step=0.1))


def test_records_are_validated_as_the_rows_of_a_file():
    from exampc.ingest import read_records

    log = make_log(n_runs=1, steps=4)
    records = log.to_frame().to_dict(orient="records")
    back = read_records(records, "append", log.metadata())
    np.testing.assert_allclose(back.coefs, log.coefs, rtol=1e-15)
    assert back.layout == log.layout and back.bounds == log.bounds
    records[2]["input_w"] = "left"
    with pytest.raises(LogError, match=r"append, row 3, column 'input_w': holds text 'left'"):
        read_records(records, "append", log.metadata())
    with pytest.raises(LogError, match=r"append, row 1: is not a JSON object"):
        read_records([[1, 2]], "append")


def test_the_control_period_is_the_median_step_of_t_within_runs():
    from exampc.logformat import control_period

    run = np.array([0, 1, 0, 1, 0, 1, 0])  # two runs, rows interleaved
    t = np.array([0.0, 5.0, 0.2, 5.2, 0.4, 5.2 + 0.9, 0.6])
    assert control_period(run, t) == pytest.approx(0.2)  # the 0.9 s gap is one step of five
    assert control_period(np.array([0, 1]), np.array([0.0, 0.0])) is None


def test_cli_and_api_validate_alike(tmp_path, monkeypatch):
    """`exampc ingest` and the API's upload refuse and accept the same files (one path)."""
    from click.testing import CliRunner
    from exampc.backend.app import create_app
    from exampc.cli import main
    from fastapi.testclient import TestClient
    from fixtures_api import AUTH, api_settings

    monkeypatch.setenv("EXAMPC_DATA_DIR", str(tmp_path))
    frame, _ = shooting_frame()
    frame.to_csv(tmp_path / "ms.csv", index=False)
    runner = CliRunner()
    refused = runner.invoke(main, ["ingest", str(tmp_path / "ms.csv"), "--ol-step", "0.1",
                                   "--sections", "3", "--order", "4"])  # fmt: skip
    assert refused.exit_code == 2
    with TestClient(create_app(api_settings(tmp_path))) as client:
        answer = client.post(
            "/api/v1/uploads",
            files={"file": ("ms.csv", (tmp_path / "ms.csv").read_bytes())},
            data={"ol_step": "0.1", "sections": "3", "order": "4"},
            headers=AUTH,
        )
        assert answer.status_code == 422
        assert f"refused: {answer.json()['error']['message']}" in refused.output
        cli = runner.invoke(main, ["ingest", str(tmp_path / "ms.csv"), "--ol-step", "0.1",
                                   "--held", "a", "--ol-steps", "a=0.1"])  # fmt: skip
        assert cli.exit_code == 0, cli.output
        stored = client.get(f"/api/v1/datasets/{int(cli.output)}").json()
        assert stored["meta"]["ol_sampling"]["a"] == {"samples": 10, "held": True, "step": 0.1}
        assert stored["layout"]["sections"] == 2 and "layout_choice" in stored["meta"]


def test_held_values_at_stated_times_hold_until_the_next(tmp_path):
    from exampc.spline import fit_steps

    frame, held = shooting_frame()
    starts = [0.0, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.7, 0.8, 0.9]  # s, uneven intervals
    meta = {"ol_step": 0.1, "held": ["a"], "ol_times": {"a": starts}}
    (tmp_path / "ms.csv.json").write_text(json.dumps(meta))
    frame.to_csv(tmp_path / "ms.csv", index=False)
    back = read_log(tmp_path / "ms.csv")
    assert back.layout.horizon == pytest.approx(1.1)  # states' 11 samples x 0.1 s: no held step
    meta["layout"] = {"horizon": 1.0}
    (tmp_path / "ms.csv.json").write_text(json.dumps(meta))
    back = read_log(tmp_path / "ms.csv")
    expected = fit_steps(back.layout, [*starts, 1.0], held)
    np.testing.assert_allclose(back.coefs[:, back.variables.index("a")], expected.coefs)
    assert back.meta["ol_sampling"]["a"] == {"samples": 10, "held": True, "times": starts}
    meta["ol_times"] = {"a": [0.02, *starts[1:]]}  # a hold must start with the plan
    (tmp_path / "ms.csv.json").write_text(json.dumps(meta))
    with pytest.raises(LogError, match=r"a: 10 held values at the stated times start at 0.02 s"):
        read_log(tmp_path / "ms.csv")
