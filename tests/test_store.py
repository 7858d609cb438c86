"""The store on SQLite and PostgreSQL: migrations, logs in and out, live runs, uploads."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner
from exampc.cli import main
from exampc.store import open_store
from exampc.store.migrate import current, downgrade, upgrade
from exampc.store.repository import (
    StoreError,
    _select,
    add_dataset,
    add_run,
    append_instances,
    create_dataset,
    finish_run,
    get_dataset,
    get_instance,
    ingest_file,
    instance_arrays,
    instances_to_log,
    list_instances,
    list_runs,
    read_dataset,
    row_counts,
)
from fixtures_store import (
    BAD_UPLOADS,
    OL_STEP,
    UPLOAD_LIMIT,
    VARIABLES,
    assert_same_log,
    empty_url_fixture,  # noqa: F401
    make_log,
    store_fixture,  # noqa: F401
)
from sqlalchemy import create_engine, inspect

from exampc.ingest import LogError
from exampc.spline import SplineLayout, fit

TABLES = {
    "datasets",
    "runs",
    "instances",
    "models",
    "model_artifacts",
    "formulas",
    "explanations",
    "jobs",
}


def tables(url: str) -> set[str]:
    engine = create_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_alembic_upgrades_from_empty_and_downgrades_back(empty_url):
    assert current(empty_url) is None
    upgrade(empty_url)
    assert current(empty_url) == "0003"
    assert TABLES | {"job_parts", "alerts"} <= tables(empty_url)
    downgrade(empty_url)
    assert current(empty_url) is None
    assert tables(empty_url) <= {"alembic_version"}
    upgrade(empty_url)  # and up again, from the downgraded state
    assert TABLES <= tables(empty_url)


def test_moving_artifacts_to_their_table_keeps_every_model_and_what_hangs_on_it(empty_url):
    from sqlalchemy import text

    upgrade(empty_url, "0001")
    engine = create_engine(empty_url)
    blob = bytes(range(256)) * 4096  # 1 MB, as a small forest
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO models (id, kind, name, params, metrics, artifact, created_at) "
                "VALUES (1, 'monitor_forest', 'm', '{}', '{}', :blob, '2026-12-14'), "
                "(2, 'domain', 'd', '{}', '{}', NULL, '2026-12-14')"
            ),
            {"blob": blob},
        )
        conn.execute(
            text(
                "INSERT INTO formulas (model_id, kpi, expression, metrics, created_at) "
                "VALUES (1, 'kpi_cost', 'a + b', '{}', '2026-12-14')"
            )
        )
    engine.dispose()
    upgrade(empty_url)
    with open_store(empty_url).read() as session:
        from exampc.store.models import Formula, Model

        assert session.get(Model, 1).artifact == blob and session.get(Model, 2).artifact is None
        assert [f.expression for f in session.query(Formula).all()] == ["a + b"]
    downgrade(empty_url, "0001")
    engine = create_engine(empty_url)
    with engine.connect() as conn:
        back = conn.execute(text("SELECT artifact FROM models ORDER BY id")).scalars().all()
    engine.dispose()
    assert back == [blob, None]


def test_a_log_stored_as_a_dataset_reads_back_exactly(store):
    log = make_log(n_runs=3, steps=40)
    with store.write() as session:
        dataset_id = add_dataset(session, log, "synthetic", "made in a test")
    with store.read() as session:
        assert_same_log(log, read_dataset(session, dataset_id))
        assert [r.n_instances for r in list_runs(session, dataset_id)] == [40, 40, 40]
        assert row_counts(session) == {"datasets": 1, "runs": 3, "instances": 120}
        run_ids = [r.id for r in list_runs(session, dataset_id)]
        second = read_dataset(session, dataset_id, run_ids=[run_ids[1]])
    np.testing.assert_array_equal(second.run, np.ones(40, dtype=int))


def test_instances_of_a_layout_with_uneven_sections_decode(store):
    """Racing's layout has uneven sections (a list of breakpoints in the stored layout):
    its instances decode to the plans stored, as the listings read them."""
    log = make_log(n_runs=1, steps=5)
    uneven = SplineLayout(horizon=2.0, sections=(-1.0, -0.6, 1.0), order=3, regions=2)
    tau = uneven.grid(OL_STEP)
    samples = np.random.default_rng(1).normal(size=(len(log), len(VARIABLES), 1)) * tau
    log = replace(log, layout=uneven, coefs=fit(uneven, tau, samples, continuity=0).coefs)
    with store.write() as session:
        dataset_id = add_dataset(session, log, "uneven", "made in a test")
    with store.read() as session:
        dataset = get_dataset(session, dataset_id)
        assert isinstance(dataset.layout["sections"], list)
        coefs = [instance_arrays(dataset, i).coefs for i in list_instances(session, dataset_id)]
    np.testing.assert_array_equal(np.stack(coefs), log.coefs)


def test_text_run_labels_read_back_as_text(store):
    log = make_log(n_runs=2, steps=5)
    log.run = np.where(log.run == 0, "lap-a", "lap-b")
    with store.write() as session:
        dataset_id = add_dataset(session, log, "laps", "test")
    with store.read() as session:
        assert list(read_dataset(session, dataset_id).runs) == ["lap-a", "lap-b"]


def test_a_failed_transaction_leaves_no_rows(store):
    with pytest.raises(RuntimeError, match="half-way"), store.write() as session:
        add_dataset(session, make_log(n_runs=2, steps=10), "doomed", "test")
        raise RuntimeError("half-way")
    with store.read() as session:
        assert row_counts(session) == {"datasets": 0, "runs": 0, "instances": 0}


def test_live_run_appends_and_reads_what_is_new_since_t(store):
    log = make_log(n_runs=1, steps=30)
    with store.write() as session:
        dataset_id = create_dataset(session, log, "live", "test").id
        run_id = add_run(session, dataset_id, "0", _select(log, np.arange(10)), live=True)
    with store.write() as session:
        append_instances(session, run_id, _select(log, np.arange(10, 30)))
        finish_run(session, run_id)
    with store.read() as session:
        newer = list_instances(session, dataset_id, run_id=run_id, since_t=log.t[19])
        assert [i.step for i in newer] == list(range(20, 30))
        dataset = read_dataset(session, dataset_id)
        assert_same_log(log, dataset)
        one = get_instance(session, newer[0].id)
        row = instances_to_log(get_dataset(session, dataset_id), [one], ["0"])
        np.testing.assert_array_equal(row.features[0], log.features[20])
        assert not list_runs(session, dataset_id)[0].live
    with store.write() as session, pytest.raises(StoreError, match="appended rows must come later"):
        append_instances(session, run_id, _select(log, np.arange(5)))


def test_a_log_that_does_not_fit_the_dataset_is_refused(store):
    log = make_log(n_runs=1, steps=5)
    with store.write() as session:
        dataset_id = create_dataset(session, log, "d", "test").id
    other = make_log(n_runs=1, steps=5)
    other.feature_names = ("input_a", "input_b", "input_c")
    with store.write() as session, pytest.raises(StoreError, match="does not fit dataset"):
        add_run(session, dataset_id, "1", other)


def test_instances_page_by_id_without_gaps_or_repeats(store):
    with store.write() as session:
        dataset_id = add_dataset(session, make_log(n_runs=2, steps=25), "d", "test")
    seen, after = [], None
    with store.read() as session:
        while page := list_instances(session, dataset_id, after_id=after, limit=7):
            seen += [i.id for i in page]
            after = page[-1].id
    assert len(seen) == 50 and seen == sorted(set(seen))


def test_bad_uploads_are_refused_and_the_store_is_unchanged(store, tmp_path):
    with store.write() as session:
        add_dataset(session, make_log(n_runs=1, steps=5), "before", "test")
    with store.read() as session:
        before = row_counts(session)
    for case, write, message in BAD_UPLOADS:
        folder = tmp_path / case.replace(" ", "_")
        folder.mkdir()
        with pytest.raises(LogError) as refused:
            ingest_file(store, write(folder), max_bytes=UPLOAD_LIMIT)
        assert message in str(refused.value), case
        with store.read() as session:
            assert row_counts(session) == before, case


def test_good_upload_is_stored_whole(store, tmp_path):
    log = make_log(n_runs=2, steps=20)
    log.write_parquet(tmp_path / "log.parquet")
    dataset_id = ingest_file(store, tmp_path / "log.parquet")
    with store.read() as session:
        assert get_dataset(session, dataset_id).source == "log.parquet"
        assert_same_log(log, read_dataset(session, dataset_id))


def test_reading_a_dataset_while_a_worker_writes_it_does_not_fail(store):
    """The API's reads (a second connection) run while another writes run after run."""
    log = make_log(n_runs=1, steps=200)
    with store.write() as session:
        dataset_id = create_dataset(session, log, "busy", "test").id
    runs, failures, reads = 25, [], []

    def write():
        writer = open_store(store.url, upgrade=False)
        try:
            for k in range(runs):
                with writer.write() as session:
                    add_run(session, dataset_id, str(k), log)
        except Exception as exc:
            failures.append(exc)
        finally:
            writer.close()

    thread = threading.Thread(target=write)
    thread.start()
    reader = open_store(store.url, upgrade=False)
    while thread.is_alive():
        with reader.read() as session:
            read = read_dataset(session, dataset_id)
        assert len(read) % len(log) == 0  # whole runs only: a run commits at once
        reads.append(len(read))
    thread.join()
    reader.close()
    assert not failures
    assert len(reads) >= 2
    with store.read() as session:
        assert len(read_dataset(session, dataset_id)) == runs * len(log)


def test_cli_ingest_prints_the_dataset_id_or_refuses(empty_url, tmp_path, monkeypatch):
    monkeypatch.setenv("EXAMPC_DATABASE_URL", empty_url)
    log = make_log(n_runs=1, steps=10)
    log.write_parquet(tmp_path / "log.parquet")
    runner = CliRunner()
    result = runner.invoke(main, ["ingest", str(tmp_path / "log.parquet"), "--bound", "vx=0:6"])
    assert result.exit_code == 0, result.output
    dataset_id = int(result.output.strip())
    opened = open_store(empty_url)
    with opened.read() as session:
        assert get_dataset(session, dataset_id).bounds == {"w": [-1.5, 1.5], "vx": [0.0, 6.0]}
    opened.close()
    log.to_frame().to_csv(tmp_path / "log.csv", index=False)
    refused = runner.invoke(main, ["ingest", str(tmp_path / "log.csv")])
    assert refused.exit_code == 2
    assert "refused: log.csv: coefficient columns need the horizon" in refused.output
    taken = runner.invoke(main, ["ingest", str(tmp_path / "log.csv"), "--horizon", "2"])
    assert taken.exit_code == 0 and int(taken.output) == dataset_id + 1
