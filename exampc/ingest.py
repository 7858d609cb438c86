"""Read an uploaded operational log (CSV, Parquet, JSON lines) into a ClosedLoopLog.

The whole file is validated before anything is returned; the first fault found
raises `LogError` naming the file, the row (1-based, as a person counts rows of
data; the header is not a row) and the column. Metadata comes from Parquet's
key-value metadata (key `exampc`), then a sidecar `<file>.json`, then keyword
overrides, later sources winning.

Defaults: `ol_step` 0.02 s; `sections` 3, `order` 4, `regions` 2; for sampled
trajectories the horizon is (number of samples) x `ol_step`; logs at most
`DEFAULT_MAX_BYTES` bytes; no bounds. Coefficient columns need a horizon from
the metadata or the overrides, as it cannot be seen from the numbers.
"""

from __future__ import annotations

import csv
import io
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from exampc.logformat import (
    COEF_PREFIX,
    FEATURE_PREFIX,
    KPI_PREFIX,
    METADATA_KEY,
    REQUIRED_KPIS,
    SAMPLE_PREFIX,
    ClosedLoopLog,
)
from exampc.spline import LayoutError, SplineLayout, coef_names, fit

DEFAULT_OL_STEP = 0.02  # s, the paper's control period
DEFAULT_MAX_BYTES = 256 * 1024 * 1024
FIT_CHUNK_ROWS = 8192  # rows fitted at once, to bound memory on long logs
FORMATS = {
    ".csv": "csv",
    ".parquet": "parquet",
    ".pq": "parquet",
    ".jsonl": "jsonl",
    ".ndjson": "jsonl",
}
BOM = b"\xef\xbb\xbf"  # a UTF-8 byte-order mark, as spreadsheet programs write it

_COEF = re.compile(rf"^{COEF_PREFIX}(.+)_(\d+)_(\d+)$")
_SAMPLE = re.compile(rf"^{SAMPLE_PREFIX}(.+)_(\d+)$")


class LogError(ValueError):
    """An uploaded log that cannot be used; the message names the file, row and column."""

    def __init__(self, file: str, problem: str, row: int | None = None, column: str | None = None):
        where = "".join(
            [f", row {row}" if row is not None else "", f", column {column!r}" if column else ""]
        )
        super().__init__(f"{file}{where}: {problem}")
        self.file, self.row, self.column, self.problem = file, row, column, problem


@dataclass(frozen=True)
class Overrides:
    """Metadata given beside the upload (command-line options, form fields); None = not given.

    ol_step: s between OL samples. horizon: T_H in s. sections, order, regions:
    the spline layout. bounds: variable -> (lower, upper) for the hull checks.
    """

    ol_step: float | None = None
    horizon: float | None = None
    sections: int | None = None
    order: int | None = None
    regions: int | None = None
    bounds: dict[str, tuple[float, float]] | None = None

    def as_metadata(self) -> dict[str, Any]:
        layout = {k: getattr(self, k) for k in ("horizon", "sections", "order", "regions")}
        meta: dict[str, Any] = {"layout": {k: v for k, v in layout.items() if v is not None}}
        if self.ol_step is not None:
            meta["ol_step"] = self.ol_step
        if self.bounds:
            meta["bounds"] = {k: list(v) for k, v in self.bounds.items()}
        return meta


def read_log(
    path: str | Path, overrides: Overrides | None = None, max_bytes: int = DEFAULT_MAX_BYTES
) -> ClosedLoopLog:
    """Read and validate the log file at path (and its sidecar `<path>.json`, if any)."""
    path = Path(path)
    size = path.stat().st_size
    if size > max_bytes:
        raise LogError(path.name, f"the file has {size} bytes; the limit is {max_bytes}")
    sidecar_path = path.with_name(path.name + ".json")
    sidecar = sidecar_path.read_bytes() if sidecar_path.exists() else None
    return read_log_bytes(path.read_bytes(), path.name, sidecar, overrides, max_bytes)


def read_log_bytes(
    data: bytes,
    filename: str,
    sidecar: bytes | None = None,
    overrides: Overrides | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> ClosedLoopLog:
    """Read and validate an upload given as bytes; filename picks the format by its suffix."""
    if len(data) > max_bytes:
        raise LogError(filename, f"the file has {len(data)} bytes; the limit is {max_bytes}")
    if not data.strip():
        raise LogError(filename, "the file is empty")
    kind = FORMATS.get(Path(filename).suffix.lower())
    if kind is None:
        raise LogError(filename, f"unknown format; name the file with one of {sorted(FORMATS)}")
    table, embedded = _read_table(data, filename, kind)
    meta = _merge(embedded, _sidecar(sidecar, filename), (overrides or Overrides()).as_metadata())
    return _to_log(table, filename, meta)


# -- reading -----------------------------------------------------------------
def _read_table(data: bytes, filename: str, kind: str):
    """A pyarrow table and the metadata embedded in the file ({} if none)."""
    import pyarrow as pa

    if kind == "parquet":
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(io.BytesIO(data))
        except (pa.ArrowException, OSError) as exc:
            raise LogError(filename, f"not a readable Parquet file ({exc})") from exc
        raw = (table.schema.metadata or {}).get(METADATA_KEY.encode())
        embedded = _json_object(raw, filename, f"Parquet metadata {METADATA_KEY!r}") if raw else {}
        return table, embedded
    text = _utf8(data, filename)
    body = io.BytesIO(data[3:] if data.startswith(BOM) else data)
    try:
        if kind == "jsonl":
            import pyarrow.json as pajson

            return pajson.read_json(body), {}
        import pyarrow.csv as pacsv

        # Every column read as text, so that a bad cell can be named rather than retyping it.
        header = next(csv.reader(io.StringIO(text)))
        types = dict.fromkeys(header, pa.string())
        options = pacsv.ConvertOptions(
            column_types=types, strings_can_be_null=True, null_values=[""]
        )
        return pacsv.read_csv(body, convert_options=options), {}
    except pa.ArrowInvalid as exc:
        if kind == "jsonl":
            return _jsonl_as_text(text, filename), {}
        _raise_on_ragged_row(text, filename)
        raise LogError(filename, f"cannot be parsed as CSV: {exc}") from exc


def _utf8(data: bytes, filename: str) -> str:
    if data.startswith(BOM):
        data = data[len(BOM) :]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n")  # lines before the fault; line 0 is the header
        raise LogError(
            filename,
            f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
            "save it as UTF-8",
            row=line or None,
        ) from exc
    if "\x00" in text:
        raise LogError(filename, "holds NUL characters (UTF-16?); save it as UTF-8")
    return text


def _raise_on_ragged_row(text: str, filename: str) -> None:
    """Name the first CSV record whose number of fields differs from the header's."""
    records = csv.reader(io.StringIO(text))
    width = len(next(records))
    for row, record in enumerate(records, start=1):
        if record and len(record) != width:
            raise LogError(filename, f"has {len(record)} fields; the header has {width}", row=row)


def _jsonl_as_text(text: str, filename: str):
    """JSON lines that Arrow could not type (e.g. text in a number), as text columns,
    so that validation names the faulty row and column."""
    import pyarrow as pa

    records = []
    for row, line in enumerate(text.splitlines(), start=1):
        if line.strip():
            try:
                record = json.loads(line)
            except ValueError as exc:
                raise LogError(filename, f"is not a JSON object ({exc})", row) from None
            if not isinstance(record, dict):
                raise LogError(filename, "is not a JSON object", row)
            records.append(record)
    names = list(dict.fromkeys(k for record in records for k in record))
    cells = {n: [None if r.get(n) is None else str(r[n]) for r in records] for n in names}
    return pa.table({n: pa.array(v, type=pa.string()) for n, v in cells.items()})


def _json_object(raw: bytes | str, filename: str, what: str) -> dict[str, Any]:
    try:
        value = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise LogError(filename, f"{what} is not valid JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise LogError(filename, f"{what} must be a JSON object")
    return value


def _sidecar(sidecar: bytes | None, filename: str) -> dict[str, Any]:
    return {} if sidecar is None else _json_object(sidecar, filename, f"sidecar {filename}.json")


def _merge(*sources: dict[str, Any]) -> dict[str, Any]:
    """Metadata with later sources winning; layout and bounds are merged key by key."""
    out: dict[str, Any] = {"layout": {}, "bounds": {}}
    for source in sources:
        for key, value in source.items():
            if key in ("layout", "bounds"):
                out[key].update(value or {})
            else:
                out[key] = value
    return out


# -- columns -----------------------------------------------------------------
def _numeric(table, name: str, filename: str) -> np.ndarray:
    """Column `name` as finite float64; the first faulty cell raises LogError."""
    import pyarrow as pa
    import pyarrow.compute as pc

    col = table.column(name)
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
        try:
            col = pc.cast(col, pa.float64())
        except pa.ArrowInvalid:
            row, cell = _first_text(col)
            raise LogError(
                filename, f"holds text {cell!r}; a number is needed", row, name
            ) from None
    elif not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
        if not (pa.types.is_boolean(col.type) or pa.types.is_null(col.type)):
            raise LogError(filename, f"holds {col.type} values; numbers are needed", column=name)
        col = col.cast(pa.float64())
    values = col.to_numpy().astype(float, copy=False)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argmax(bad))
        what = "is empty" if col[row].as_py() is None else f"holds {float(values[row])!r}"
        raise LogError(filename, f"{what}; a finite number is needed", row + 1, name)
    return values


def _first_text(col) -> tuple[int, str]:
    """Row (1-based) and text of the first cell that is not a number."""
    for row, cell in enumerate(col.to_pylist(), start=1):
        if cell is not None:
            try:
                float(cell)
            except ValueError:
                return row, cell
    raise AssertionError("a column that failed to parse has no unparsable cell")


def _run_ids(table, filename: str) -> np.ndarray:
    """Run ids: integers where every id is a whole number, else text; 0 when omitted."""
    import pyarrow as pa

    if "run" not in table.column_names:
        return np.zeros(table.num_rows, dtype=np.int64)
    column = table.column("run")
    if pa.types.is_integer(column.type) and column.null_count == 0:
        return column.to_numpy().astype(np.int64)
    text = np.array(["" if c is None else str(c).strip() for c in table.column("run").to_pylist()])
    if (text == "").any():
        row = int(np.argmax(text == "")) + 1
        raise LogError(filename, "is empty; every row needs a run id", row, "run")
    try:
        values = text.astype(float)
    except ValueError:
        return text
    whole = np.isfinite(values).all() and np.array_equal(values, np.round(values))
    return values.astype(np.int64) if whole else text


def _check_time(run: np.ndarray, t: np.ndarray, filename: str) -> None:
    """Time strictly increasing within each run, in file order."""
    _, inverse = np.unique(run, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    same_run = inverse[order][1:] == inverse[order][:-1]
    bad = same_run & (np.diff(t[order]) <= 0)
    if bad.any():
        row = int(order[1:][np.argmax(bad)])
        raise LogError(
            filename,
            f"time {t[row]:g} s does not increase within run {run[row]}; rows of a run must be "
            "in time order",
            row + 1,
            "t",
        )


def _grouped(names: list[str], pattern: re.Pattern) -> dict[str, list[tuple[tuple[int, ...], str]]]:
    """Matching column names per variable, in order of first appearance."""
    groups: dict[str, list[tuple[tuple[int, ...], str]]] = {}
    for name in names:
        m = pattern.match(name)
        if m:
            groups.setdefault(m.group(1), []).append((tuple(int(g) for g in m.groups()[1:]), name))
    return groups


def _variable_order(found: list[str], meta: dict[str, Any]) -> list[str]:
    stated = list(meta.get("variables") or [])
    return stated if sorted(stated) == sorted(found) else found


# -- the open-loop plan ------------------------------------------------------
def _layout(spec: dict[str, Any], filename: str) -> SplineLayout:
    try:
        return SplineLayout.from_dict(spec)
    except (LayoutError, TypeError, ValueError) as exc:
        raise LogError(filename, f"bad spline layout {spec}: {exc}") from exc


def _coefficients(table, names, meta, filename):
    """OL plan given as coef_<var>_<section>_<order> columns: (layout, variables, coefs)."""
    groups = _grouped(names, _COEF)
    variables = _variable_order(list(groups), meta)
    first = groups[variables[0]]
    n_sec = 1 + max(s for (s, _), _ in first)
    order = max(j for (_, j), _ in first)
    spec = {"sections": n_sec, "order": order, **meta["layout"]}
    if "horizon" not in spec:
        raise LogError(
            filename,
            "coefficient columns need the horizon (s): give it in the metadata or as --horizon",
        )
    layout = _layout(spec, filename)
    want = (layout.n_sections, layout.order + 1)
    # Column by column into contiguous rows, transposed once: strided writes are slow.
    columns = np.empty((len(variables), *want, table.num_rows))
    for v, var in enumerate(variables):
        cells = dict(groups[var])
        for s in range(want[0]):
            for j in range(want[1]):
                name = f"{COEF_PREFIX}{var}_{s}_{j}"
                if (s, j) not in cells:
                    raise LogError(
                        filename, f"column {name} is missing for the layout {layout.to_dict()}"
                    )
                columns[v, s, j] = _numeric(table, name, filename)
        if len(cells) != want[0] * want[1]:
            extra = sorted(set(cells) - {(s, j) for s in range(want[0]) for j in range(want[1])})
            raise LogError(
                filename,
                f"coefficients of {var} beyond the layout {layout.to_dict()}",
                column=cells[extra[0]],
            )
    return layout, tuple(variables), np.ascontiguousarray(np.moveaxis(columns, -1, 0))


def _samples(table, names, meta, filename):
    """OL plan given as ol_<var>_<k> samples, fitted into splines: (layout, variables, coefs)."""
    groups = _grouped(names, _SAMPLE)
    variables = _variable_order(list(groups), meta)
    counts = {var: len(groups[var]) for var in variables}
    for var in variables:
        got = sorted(k for (k,), _ in groups[var])
        if got != list(range(len(got))):
            missing = sorted(set(range(max(got) + 1)) - set(got))[0]
            raise LogError(filename, f"column {SAMPLE_PREFIX}{var}_{missing} is missing")
    n_samples = counts[variables[0]]
    for var in variables[1:]:
        if counts[var] != n_samples:
            raise LogError(
                filename,
                f"ragged trajectories: {var} has {counts[var]} samples, {variables[0]} has "
                f"{n_samples}; every OL trajectory needs the same number",
                column=f"{SAMPLE_PREFIX}{var}_{min(counts[var], n_samples)}",
            )
    step = float(meta.get("ol_step", DEFAULT_OL_STEP))
    spec = {"horizon": n_samples * step, **meta["layout"]}
    layout = _layout(spec, filename)
    # An NMPC logs 0, step, ..., T_H - step; a grid that also holds T_H is accepted.
    if not any(
        abs(k * step - layout.horizon) <= 1e-6 * layout.horizon for k in (n_samples, n_samples - 1)
    ):
        raise LogError(
            filename,
            f"{n_samples} samples {step:g} s apart do not span the horizon {layout.horizon:g} s; "
            "check --ol-step and --horizon",
        )
    grid = np.arange(n_samples) * step
    columns = np.empty((len(variables), n_samples, table.num_rows))
    for v, var in enumerate(variables):
        for k in range(n_samples):
            name = f"{SAMPLE_PREFIX}{var}_{k}"
            columns[v, k] = _numeric_sample(table, name, filename, n_samples)
    samples = np.moveaxis(columns, -1, 0)  # (rows, variables, samples), fitted chunk by chunk
    coefs = np.empty((table.num_rows, len(variables), layout.n_sections, layout.order + 1))
    worst = np.zeros(len(variables))
    try:
        for start in range(0, table.num_rows, FIT_CHUNK_ROWS):
            part = fit(layout, grid, samples[start : start + FIT_CHUNK_ROWS], continuity=0)
            coefs[start : start + FIT_CHUNK_ROWS] = part.coefs
            worst = np.maximum(worst, part.residual.max(axis=0))
    except LayoutError as exc:
        raise LogError(filename, f"the samples cannot be fitted: {exc}") from exc
    meta["ol_step"] = step
    meta["fit_rms_max"] = dict(zip(variables, worst.tolist(), strict=True))
    return layout, tuple(variables), coefs


def _numeric_sample(table, name: str, filename: str, n_samples: int) -> np.ndarray:
    try:
        return _numeric(table, name, filename)
    except LogError as exc:
        if exc.problem.startswith("is empty"):
            raise LogError(
                filename,
                f"is empty: ragged trajectories; every row needs all {n_samples} samples",
                exc.row,
                name,
            ) from None
        raise


def _bounds(meta, variables, filename) -> dict[str, tuple[float, float]]:
    out = {}
    for var, pair in (meta.get("bounds") or {}).items():
        if variables and var not in variables:
            raise LogError(filename, f"bounds name {var!r}, which is not one of {list(variables)}")
        try:
            lo, hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise LogError(
                filename, f"bounds of {var!r} must be [lower, upper], got {pair!r}"
            ) from None
        if not lo < hi:
            raise LogError(filename, f"bounds of {var!r} need lower < upper, got [{lo}, {hi}]")
        out[var] = (lo, hi)
    return out


# -- assembly ----------------------------------------------------------------
def _to_log(table, filename: str, meta: dict[str, Any]) -> ClosedLoopLog:
    names = table.column_names
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise LogError(filename, "the column is named twice", column=duplicated[0])
    if table.num_rows == 0:
        raise LogError(filename, "holds no rows of data")
    features = [n for n in names if n.startswith(FEATURE_PREFIX)]
    required = ["t", *(KPI_PREFIX + k for k in REQUIRED_KPIS)]
    for name in required:
        if name not in names:
            raise LogError(
                filename, f"the required column is missing (need {required})", column=name
            )
    if not features:
        raise LogError(filename, f"no feature columns ({FEATURE_PREFIX}*); at least one is needed")

    run = _run_ids(table, filename)
    t = _numeric(table, "t", filename)
    _check_time(run, t, filename)
    feature_values = np.column_stack([_numeric(table, n, filename) for n in features])
    kpis = {
        n[len(KPI_PREFIX) :]: _numeric(table, n, filename)
        for n in names
        if n.startswith(KPI_PREFIX)
    }

    has_coef = any(_COEF.match(n) for n in names)
    has_samples = any(_SAMPLE.match(n) for n in names)
    if has_coef and has_samples:
        raise LogError(filename, "give the OL plan as coef_* or as ol_* columns, not both")
    if has_coef:
        layout, variables, coefs = _coefficients(table, names, meta, filename)
    elif has_samples:
        layout, variables, coefs = _samples(table, names, meta, filename)
    else:
        spec = {"horizon": 1.0, **meta["layout"]}  # a log without a plan keeps a nominal layout
        layout, variables, coefs = _layout(spec, filename), (), None

    taken = {"run", "t", *features}
    extra = {
        n: _numeric(table, n, filename)
        for n in names
        if n not in taken
        and not n.startswith(KPI_PREFIX)
        and not _COEF.match(n)
        and not _SAMPLE.match(n)
    }
    bounds = _bounds(meta, variables, filename)
    rest = {k: v for k, v in meta.items() if k not in ("layout", "variables", "bounds")}
    return ClosedLoopLog(
        run=run,
        t=t,
        features=feature_values,
        feature_names=tuple(features),
        kpis=kpis,
        layout=layout,
        variables=variables,
        coefs=coefs,
        bounds=bounds,
        extra=extra,
        meta=rest,
    )


def read_records(
    records: list[dict[str, Any]], source: str, meta: dict[str, Any] | None = None
) -> ClosedLoopLog:
    """Rows given as records (column -> number or None, in the upload's column names),
    validated as the rows of a file are: a fault raises LogError naming source, the row
    (1-based) and the column. meta: what a sidecar carries (layout, variables, ol_step, bounds).
    """
    import pyarrow as pa

    if not records:
        raise LogError(source, "holds no rows of data")
    names = list(dict.fromkeys(k for record in records for k in record))
    table = pa.table({n: pa.array([r.get(n) for r in records], type=pa.float64()) for n in names})
    return _to_log(table, source, _merge(meta or {}))


class RecordReader:
    """`read_records` for batch after batch of records with the same columns (a live run's
    appends), at a cost per cell rather than per column.

    The first batch of a set of columns goes through the whole validation, which gives the
    places of features, KPIs, coefficients and extra columns. A later batch with the same
    columns is filled straight into those places when every cell is finite and time
    increases, as the whole validation would then pass it unchanged; any other batch goes
    through the whole validation again, which names the row and column at fault.
    """

    def __init__(self, source: str, meta: dict[str, Any] | None = None) -> None:
        self.source, self.meta = source, meta or {}
        self._places: dict[tuple[str, ...], _Places] = {}

    def read(self, records: list[dict[str, Any]]) -> ClosedLoopLog:
        columns = tuple(records[0]) if records else ()
        places = self._places.get(columns)
        if places is not None and all(len(r) == len(columns) for r in records):
            try:
                cells = np.array([[r[c] for c in columns] for r in records], dtype=float)
            except (KeyError, TypeError, ValueError):
                cells = None
            if cells is not None and np.isfinite(cells).all():
                log = places.fill(cells)
                if len(log) == 1 or (np.diff(log.t) > 0).all():
                    return log
        log = read_records(records, self.source, self.meta)
        if log.coefs is not None or not any(_SAMPLE.match(c) for c in columns):
            # sampled plans are fitted, not copied: they always take the whole way
            self._places[columns] = _Places.of(columns, log)
        return log


@dataclass(frozen=True)
class _Places:
    """Where a validated log's arrays sit among the columns of its records."""

    log: ClosedLoopLog  # the validated log the places were taken from (its names, layout, meta)
    t: int
    features: list[int]
    kpis: dict[str, int]
    coefs: list[int] | None
    extra: dict[str, int]

    @classmethod
    def of(cls, columns: tuple[str, ...], log: ClosedLoopLog) -> _Places:
        at = {c: i for i, c in enumerate(columns)}
        coefs = None
        if log.coefs is not None:
            coefs = [at[name] for name in coef_names(log.layout, log.variables)]
        return cls(
            log,
            at["t"],
            [at[f] for f in log.feature_names],
            {k: at[KPI_PREFIX + k] for k in log.kpis},
            coefs,
            {k: at[k] for k in log.extra},
        )

    def fill(self, cells: np.ndarray) -> ClosedLoopLog:
        n, head = len(cells), self.log
        coefs = None
        if self.coefs is not None:
            coefs = cells[:, self.coefs].reshape(n, *head.coefs.shape[1:])
        return replace(
            head,
            run=np.zeros(n, dtype=np.int64),
            t=cells[:, self.t],
            features=cells[:, self.features],
            kpis={k: cells[:, j] for k, j in self.kpis.items()},
            coefs=coefs,
            extra={k: cells[:, j] for k, j in self.extra.items()},
            meta=dict(head.meta),
        )
