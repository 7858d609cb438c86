"""Fixtures of the store tests: a real temporary database (SQLite file, PostgreSQL)
and SYNTHETIC closed-loop logs (smooth polynomial OL plans, not an NMPC's). Import
`empty_url_fixture` and `store_fixture` to use the `empty_url` and `store` fixtures.

PostgreSQL tests run on a uniquely named database created through the server's
`test` database and dropped afterwards, so that test runs side by side do not meet. The
server is EXAMPC_TEST_POSTGRES (default: 127.0.0.1:5432, user postgres); where none
answers the tests skip, and fail in CI (tests/fixtures_services.py).
"""

from __future__ import annotations

import os
import uuid
from contextlib import contextmanager

import numpy as np
import pytest
from exampc.store import open_store
from fixtures_services import require
from sqlalchemy import create_engine, text

from exampc.ingest import DEFAULT_OL_STEP
from exampc.logformat import ClosedLoopLog
from exampc.spline import SplineLayout, fit

PG_SERVER = os.environ.get("EXAMPC_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432")
LAYOUT = SplineLayout(horizon=2.0, sections=2, order=3, regions=2)
VARIABLES = ("w", "vx")
FEATURES = ("input_vx", "input_w", "input_theta")
OL_STEP = 0.05  # s


def postgres_problem() -> str | None:
    """Why the PostgreSQL server cannot serve the tests, or None when it answers."""
    engine = create_engine(f"{PG_SERVER}/test", connect_args={"connect_timeout": 2})
    try:
        with engine.connect():
            return None
    except Exception as exc:  # any failure to connect is the reason to report
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return f"no server answers at {PG_SERVER}/test ({first})"
    finally:
        engine.dispose()


def require_postgres() -> None:
    """Skip (fail in CI) unless the PostgreSQL server answers."""
    require("PostgreSQL", postgres_problem())


@contextmanager
def temporary_postgres():
    """URL of a new empty PostgreSQL database, dropped on leaving."""
    name = f"exampc_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(f"{PG_SERVER}/test", isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield f"{PG_SERVER}/{name}"
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


BACKENDS = ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)]


@pytest.fixture(name="empty_url", params=BACKENDS)
def empty_url_fixture(request, tmp_path):
    """URL of an empty database of each backend."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'exampc.db'}"
        return
    require_postgres()
    with temporary_postgres() as url:
        yield url


@pytest.fixture(name="store")
def store_fixture(empty_url):
    """An open store (schema upgraded by Alembic) on each backend."""
    opened = open_store(empty_url)
    yield opened
    opened.close()


def make_stale(store, job_id: int) -> None:
    """What a dead worker leaves: a running job whose last heartbeat is long past."""
    from datetime import datetime

    from exampc.store.models import Job
    from sqlalchemy import update

    with store.write() as session:
        session.execute(
            update(Job).where(Job.id == job_id).values(heartbeat_at=datetime(2000, 1, 1))
        )


def plans(t0: np.ndarray, seed: int) -> np.ndarray:
    """SYNTHETIC smooth OL plans (n, V, sections, order+1): cubic trends fitted exactly."""
    rng = np.random.default_rng(seed)
    tau = LAYOUT.grid(OL_STEP)
    a = rng.normal(size=(len(t0), len(VARIABLES), 4))
    samples = sum(a[..., j, None] * (tau / LAYOUT.horizon) ** j for j in range(4))
    return fit(LAYOUT, tau, samples, continuity=0).coefs


def make_log(n_runs: int = 2, steps: int = 30, seed: int = 0, period: float = 0.1):
    """A SYNTHETIC log of n_runs runs of `steps` control steps each, period s apart."""
    rng = np.random.default_rng(seed)
    n = n_runs * steps
    t = np.tile(np.arange(steps) * period, n_runs)
    return ClosedLoopLog(
        run=np.repeat(np.arange(n_runs), steps),
        t=t,
        features=rng.normal(size=(n, len(FEATURES))),
        feature_names=FEATURES,
        kpis={
            "cost": rng.random(n) * 10,
            "solve_time": rng.random(n) * 0.02,
            "sqp_iter": rng.integers(1, 9, n).astype(float),
        },
        layout=LAYOUT,
        variables=VARIABLES,
        coefs=plans(t, seed),
        bounds={"w": (-1.5, 1.5)},
        extra={"plant_x": rng.normal(size=n)},
        meta={"kind": "synthetic"},
    )


def assert_same_log(a: ClosedLoopLog, b: ClosedLoopLog) -> None:
    np.testing.assert_array_equal(a.run, b.run)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.features, b.features)
    assert a.feature_names == b.feature_names
    assert a.kpis.keys() == b.kpis.keys()
    for k in a.kpis:
        np.testing.assert_array_equal(a.kpis[k], b.kpis[k])
    assert (a.layout, a.variables, a.bounds) == (b.layout, b.variables, b.bounds)
    np.testing.assert_array_equal(a.coefs, b.coefs)
    assert a.extra.keys() == b.extra.keys()
    for k in a.extra:
        np.testing.assert_array_equal(a.extra[k], b.extra[k])


# -- uploads -----------------------------------------------------------------
def sampled_frame(log: ClosedLoopLog):
    """log as an upload frame whose OL plans are sampled (ol_<var>_<k>) instead of coef_*."""
    from exampc.spline import decode

    frame = log.to_frame()
    frame = frame.drop(columns=[c for c in frame.columns if c.startswith("coef_")])
    samples = decode(LAYOUT, log.coefs, LAYOUT.grid(OL_STEP))
    for v, var in enumerate(VARIABLES):
        for k in range(samples.shape[-1]):
            frame[f"ol_{var}_{k}"] = samples[:, v, k]
    return frame


def _csv(path, frame):
    frame.to_csv(path, index=False)
    return path


def _with_cell(frame, row, column, value):
    frame = frame.astype({column: object})
    frame.loc[row, column] = value
    return frame


def _bad_uploads():
    """(case, write(tmp_path) -> file, message part); rows count from 1 below the header."""
    log = make_log(n_runs=1, steps=20)
    good = log.to_frame()
    sampled = sampled_frame(log)
    n_samples = LAYOUT.n_samples(OL_STEP)
    swapped = good.copy()
    swapped.loc[[10, 11], "t"] = swapped.loc[[11, 10], "t"].to_numpy()
    return [
        (
            "missing column",
            lambda p: _csv(p / "a.csv", good.drop(columns=["kpi_solve_time"])),
            "a.csv, column 'kpi_solve_time': the required column is missing",
        ),
        (
            "text in a number",
            lambda p: _csv(p / "a.csv", _with_cell(good, 5, "input_vx", "fast")),
            "a.csv, row 6, column 'input_vx': holds text 'fast'; a number is needed",
        ),
        (
            "NaN",
            lambda p: _csv(p / "a.csv", _with_cell(good, 3, "kpi_cost", "NaN")),
            "a.csv, row 4, column 'kpi_cost': holds nan; a finite number is needed",
        ),
        (
            "empty cell",
            lambda p: _csv(p / "a.csv", _with_cell(good, 0, "input_w", "")),
            "a.csv, row 1, column 'input_w': is empty; a finite number is needed",
        ),
        (
            "decreasing time",
            lambda p: _csv(p / "a.csv", swapped),
            "a.csv, row 12, column 't': time 1 s does not increase within run 0",
        ),
        (
            "a variable's samples short of the horizon",
            lambda p: _csv(
                p / "a.csv",
                sampled.drop(columns=[f"ol_vx_{n_samples - 1}", f"ol_vx_{n_samples - 2}"]),
            ),
            f"a.csv: vx: {n_samples - 2} samples {DEFAULT_OL_STEP:g} s apart end at "
            f"{(n_samples - 3) * DEFAULT_OL_STEP:g} s, which does not fit the horizon "
            f"{n_samples * DEFAULT_OL_STEP:g} s",
        ),
        (
            "ragged trajectories (a row short)",
            lambda p: _csv(p / "a.csv", _with_cell(sampled, 7, f"ol_w_{n_samples - 1}", "")),
            f"a.csv, row 8, column 'ol_w_{n_samples - 1}': is empty: ragged trajectories",
        ),
        (
            "a row with fewer fields",
            lambda p: _write(p / "a.csv", good.to_csv(index=False) + "1,2\n"),
            "a.csv, row 21: has 2 fields; the header has",
        ),
        ("empty file", lambda p: _write(p / "a.csv", ""), "a.csv: the file is empty"),
        (
            "header only",
            lambda p: _write(p / "a.csv", ",".join(good.columns) + "\n"),
            "a.csv: holds no rows of data",
        ),
        (
            "wrong encoding",
            lambda p: _write(p / "a.csv", good.to_csv(index=False) + "0,é\n", "latin-1"),
            "a.csv, row 21: is not UTF-8 text (byte 0xe9",
        ),
        (
            "UTF-16",
            lambda p: _write(p / "a.csv", good.to_csv(index=False), "utf-16"),
            "a.csv: is not UTF-8 text (byte 0xff at offset 0)",
        ),
        (
            "oversize",
            lambda p: _csv(p / "a.csv", make_log(n_runs=1, steps=1000).to_frame()),
            "a.csv: the file has",
        ),
        (
            "coefficients without a horizon",
            lambda p: _csv(p / "a.csv", good),
            "a.csv: coefficient columns need the horizon (s)",
        ),
    ]


def _write(path, content: str, encoding: str = "utf-8"):
    path.write_bytes(content.encode(encoding))
    return path


BAD_UPLOADS = _bad_uploads()
UPLOAD_LIMIT = 200_000  # bytes; the oversize case is larger, the others smaller
