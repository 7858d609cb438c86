"""Read an uploaded operational log (CSV, Parquet, JSON lines) into a ClosedLoopLog.

The whole file is validated before anything is returned; the first fault found
raises `LogError` naming the file, the row (1-based, as a person counts rows of
data; the header is not a row) and the column. Metadata comes from Parquet's
key-value metadata (key `exampc`), then a sidecar `<file>.json`, then keyword
overrides, later sources winning.

Defaults: `ol_step` `DEFAULT_OL_STEP`; sections, order and regions the layout's
defaults (`spline.DEFAULT_SECTIONS` etc.); for sampled trajectories the horizon is
(number of samples) x `ol_step`; logs at most `DEFAULT_MAX_BYTES` bytes; no bounds.
Coefficient columns need a horizon from the metadata or the overrides, as it cannot
be seen from the numbers.
"""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Mapping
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
    control_period,
)
from exampc.spline import (
    DEFAULT_ORDER,
    DEFAULT_REGIONS,
    DEFAULT_SECTIONS,
    LayoutError,
    SplineLayout,
    coef_names,
    fit,
    fit_steps,
    samples_per_section,
    supported_layout,
)

DEFAULT_OL_STEP = 0.02  # s, the paper's control period
# largest log file read on this machine (`exampc train`); what may enter the store its
# callers limit (the service setting `upload_max_bytes`)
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

    ol_step: s between OL samples. ol_steps: variable -> its own step (s).
    ol_times: variable -> its sample times (s). held: the variables held over each
    interval (zero-order hold). horizon: T_H in s. sections, order, regions: the
    spline layout. bounds: variable -> (lower, upper) for the hull checks.
    """

    ol_step: float | None = None
    horizon: float | None = None
    sections: int | None = None
    order: int | None = None
    regions: int | None = None
    bounds: dict[str, tuple[float, float]] | None = None
    ol_steps: dict[str, float] | None = None
    ol_times: dict[str, list[float]] | None = None
    held: list[str] | None = None

    def as_metadata(self) -> dict[str, Any]:
        layout = {k: getattr(self, k) for k in ("horizon", "sections", "order", "regions")}
        meta: dict[str, Any] = {"layout": {k: v for k, v in layout.items() if v is not None}}
        for key in ("ol_step", "ol_steps", "ol_times", "held"):
            if getattr(self, key) is not None:
                meta[key] = getattr(self, key)
        if self.bounds:
            meta["bounds"] = {k: list(v) for k, v in self.bounds.items()}
        return meta


def parse_bounds(given: Mapping[str, Any] | None) -> dict[str, tuple[float, float]] | None:
    """Bounds as given beside a log, variable -> [lower, upper] (the API's JSON, a job's
    lists, a command line's LO:HI split at the colon), as variable -> (lower, upper) in
    floats; None when none are given. ValueError names the pair that is not two numbers;
    whether lower < upper and the variables exist is checked at ingest."""
    if not given:
        return None
    out = {}
    for var, pair in given.items():
        try:
            if isinstance(pair, (str, bytes)):
                raise TypeError(var)
            lo, hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise ValueError(f"bounds of {var!r} must be [lower, upper], got {pair!r}") from None
        out[str(var)] = (lo, hi)
    return out


MAX_NAME = 200  # characters of a file or dataset name


def base_name(name: str | None) -> str:
    """A file's own name from what a client calls it: no folder (POSIX or Windows) and no
    control characters, "upload" when nothing is left. Only ever a label, never a path."""
    base = re.split(r"[/\\]", name or "")[-1]
    base = "".join(ch for ch in base if ch.isprintable()).strip()
    return base if base not in ("", ".", "..") else "upload"


def check_name(name: str, what: str, file: str) -> str:
    """A file or dataset name as given, refused if it is empty, too long or holds control
    characters (quotes, SQL-like text and any unicode letters are kept as they are)."""
    if not name.strip():
        raise LogError(file, f"the {what} is empty")
    if len(name) > MAX_NAME:
        raise LogError(file, f"the {what} has {len(name)} characters; at most {MAX_NAME}")
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise LogError(file, f"the {what} {name!r} holds control characters")
    return name


def read_file(path: str | Path, max_bytes: int = DEFAULT_MAX_BYTES) -> tuple[bytes, bytes | None]:
    """The bytes of the log file at path and of its sidecar `<path>.json` (None if none)."""
    path = Path(path)
    size = path.stat().st_size
    if size > max_bytes:
        raise LogError(path.name, f"the file has {size} bytes; the limit is {max_bytes}")
    sidecar_path = path.with_name(path.name + ".json")
    sidecar = sidecar_path.read_bytes() if sidecar_path.exists() else None
    return path.read_bytes(), sidecar


def read_log(
    path: str | Path, overrides: Overrides | None = None, max_bytes: int = DEFAULT_MAX_BYTES
) -> ClosedLoopLog:
    """Read and validate the log file at path (and its sidecar `<path>.json`, if any)."""
    data, sidecar = read_file(path, max_bytes)
    return read_log_bytes(data, Path(path).name, sidecar, overrides, max_bytes)


def read_log_bytes(
    data: bytes,
    filename: str,
    sidecar: bytes | None = None,
    overrides: Overrides | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> ClosedLoopLog:
    """Read and validate an upload given as bytes; filename picks the format by its suffix."""
    filename = check_name(filename, "file name", "upload")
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
            # pages written with a CRC (as write_parquet does) are checked against it
            table = pq.read_table(io.BytesIO(data), page_checksum_verification=True)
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
    return _text_table(records)


def _text_table(records: list[dict[str, Any]]):
    """Records as a table of text columns (None where a record lacks the key)."""
    import pyarrow as pa

    names = list(dict.fromkeys(k for record in records for k in record))
    cells = {n: [None if r.get(n) is None else str(r[n]) for r in records] for n in names}
    return pa.table({n: pa.array(v, type=pa.string()) for n, v in cells.items()})


def read_records(
    records: list[dict[str, Any]], source: str, metadata: dict[str, Any] | None = None
) -> ClosedLoopLog:
    """Rows given as JSON objects (e.g. appended to a live run) validated exactly as the rows
    of an uploaded file: the same columns, the same refusals naming source, row (1 = the
    first record) and column. metadata: as a dataset's (layout, variables, bounds, ...)."""
    bad = next((i for i, r in enumerate(records, start=1) if not isinstance(r, dict)), None)
    if bad is not None:
        raise LogError(source, "is not a JSON object", bad)
    if not records:
        raise LogError(source, "holds no rows of data")
    return _to_log(_text_table(records), source, _merge(metadata or {}))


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


@dataclass(frozen=True)
class Sampling:
    """How one variable's OL plan is sampled: n values at `times` (s from the plan's
    start); held: each value holds over [times[k], times[k+1]] (the last up to T_H),
    a zero-order hold, rather than being a point of the trajectory."""

    variable: str
    times: np.ndarray
    held: bool
    step: float | None  # s, where the times are evenly spaced from 0

    @property
    def n(self) -> int:
        return len(self.times)

    def describe(self) -> str:
        spacing = f"{self.step:g} s apart" if self.step else "at the stated times"
        return f"{self.variable}: {self.n} {'held values' if self.held else 'samples'} {spacing}"


def _sampling(variables, counts, meta, filename) -> list[Sampling]:
    """Each variable's sample times and hold from ol_step, ol_steps, ol_times and held.

    held defaults to the variables with one sample fewer than the most, on the same
    step: the controls of multiple shooting and of most collocation tools (N values,
    one per interval) beside the states (N + 1, t = 0 ... T_H)."""
    step = meta["ol_step"]
    steps = _per_variable(meta, "ol_steps", variables, filename)
    times = _per_variable(meta, "ol_times", variables, filename)
    own_step = {v: _positive(steps.get(v, step), f"ol_steps of {v}", filename) for v in variables}
    if "held" in meta:
        held = meta["held"] or []
        if not isinstance(held, list) or sorted(set(held) - set(variables)):
            raise LogError(filename, f"held must list variables of {list(variables)}, got {held!r}")
        held = set(held)
    else:
        most = max(counts.values())
        held = {
            v
            for v in variables
            if v not in times
            and counts[v] == most - 1
            and any(counts[w] == most and own_step[w] == own_step[v] for w in variables)
        }
    out = []
    for v in variables:
        if v in times:
            t = np.asarray(times[v], dtype=float)
            if t.ndim != 1 or t.size != counts[v] or not np.isfinite(t).all():
                raise LogError(
                    filename,
                    f"ol_times of {v} must be {counts[v]} numbers (s), one per "
                    f"{SAMPLE_PREFIX}{v}_<k> column, got {times[v]!r}",
                )
            if (np.diff(t) <= 0).any() or t[0] < 0:
                raise LogError(filename, f"ol_times of {v} must increase from t >= 0 s")
            out.append(Sampling(v, t, v in held, None))
        else:
            out.append(Sampling(v, np.arange(counts[v]) * own_step[v], v in held, own_step[v]))
    return out


def _positive(value, what: str, filename: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if not (np.isfinite(number) and number > 0):
        raise LogError(filename, f"{what} must be a positive number of seconds, got {value!r}")
    return number


def _per_variable(meta, key: str, variables, filename) -> dict[str, Any]:
    value = meta.get(key) or {}
    if not isinstance(value, dict):
        raise LogError(filename, f"{key} must be a JSON object, variable -> value; got {value!r}")
    unknown = sorted(set(value) - set(variables))
    if unknown:
        raise LogError(
            filename, f"{key} names {unknown[0]!r}, which is not one of {list(variables)}"
        )
    return value


def _horizon(sampling: list[Sampling]) -> float:
    """T_H when none is given: N x step of a held variable (its intervals end there); else
    the samples' count x step (an NMPC that logs 0 ... T_H - step); else the last stated time."""
    for rule in (lambda s: s.held and s.step, lambda s: s.step):
        for s in sampling:
            if rule(s):
                return s.n * s.step
    return max(float(s.times[-1]) for s in sampling)


def _check_span(s: Sampling, horizon: float, filename: str) -> None:
    """Held values' intervals must end at T_H; points must reach T_H - step or T_H."""
    tol = 1e-6 * horizon
    last = float(s.times[-1])
    if s.held:
        ok = last < horizon - tol and (s.step is None or abs(s.n * s.step - horizon) <= tol)
        ok = ok and abs(s.times[0]) <= tol
        spans = f"hold over {s.n * s.step:g} s" if s.step else f"start at {s.times[0]:g} s"
    elif s.step:
        ok = any(abs(last + d - horizon) <= tol for d in (0.0, s.step))
        spans = f"end at {last:g} s"
    else:
        ok = last <= horizon + tol
        spans = f"end at {last:g} s"
    if not ok:
        raise LogError(
            filename,
            f"{s.describe()} {spans}, which does not fit the horizon {horizon:g} s; "
            "check ol_step, ol_steps, ol_times, held and horizon",
        )


def _fit_layout(spec: dict[str, Any], sampling: list[Sampling], filename: str):
    """The layout given, or (where sections or order is not) the one the samples support,
    with the reason; a given layout that cannot fit is refused with one that can."""
    points = [s for s in sampling if not s.held]
    grids = [s.times for s in points]
    given = {k: spec[k] for k in ("sections", "order") if k in spec}
    regions = spec.get("regions", DEFAULT_REGIONS)
    if len(given) == 2:
        layout = _layout(spec, filename)
        short = [(s, samples_per_section(layout, s.times)) for s in points]
        short = [(s, c) for s, c in short if c.min() < layout.order + 1]
        if not short:
            return layout, None
        s, counts = short[0]
        worst = int(np.argmin(counts))
        raise LogError(
            filename,
            f"{s.describe()} leave {counts[worst]} in section {worst}; order {layout.order} "
            f"needs at least {layout.order + 1} per section. {_suggestion(spec, grids, s)}",
        )
    horizon = _layout(spec, filename).horizon
    try:
        chosen = supported_layout(
            horizon, grids, _sections_spec(given.get("sections")), given.get("order"), regions
        )
    except LayoutError as exc:
        raise LogError(filename, f"bad spline layout {spec}: {exc}") from exc
    if chosen is None:
        raise LogError(
            filename,
            f"no layout fits {points[0].describe() if points else 'the samples'} "
            f"with {given or 'any sections and order'}; log more samples per plan",
        )
    if (chosen.sections, chosen.order) == (DEFAULT_SECTIONS, DEFAULT_ORDER):
        why = "the default: every section holds enough samples"
    else:
        why = (
            f"the most coefficients ({chosen.n_coef} per variable) within {DEFAULT_SECTIONS} "
            f"sections of order {DEFAULT_ORDER} that leave every section at least one sample "
            f"more than order + 1 ({'; '.join(s.describe() for s in points)} over {horizon:g} s)"
        )
    return chosen, f"sections={chosen.sections}, order={chosen.order}: {why}"


def _sections_spec(value):
    return None if value is None else (value if isinstance(value, int) else tuple(value))


def _suggestion(spec, grids, s: Sampling) -> str:
    horizon = float(spec["horizon"])
    regions = spec.get("regions", DEFAULT_REGIONS)
    fitting = supported_layout(horizon, grids, regions=regions)
    if fitting is None:
        return "No layout fits; log more samples per plan."
    return f"{s.n} samples: try sections={fitting.sections}, order={fitting.order}"


def _samples(table, names, meta, filename):
    """OL plan given as ol_<var>_<k> samples, fitted into splines: (layout, variables, coefs).

    Points are fitted by least squares on their times, held values (a zero-order hold)
    by least squares in continuous time against the step function they make; the
    sections are joined continuously either way. meta gains each variable's sampling,
    the fit's worst RMS error per variable and, where it was chosen, why the layout.
    """
    groups = _grouped(names, _SAMPLE)
    variables = _variable_order(list(groups), meta)
    counts = {var: len(groups[var]) for var in variables}
    for var in variables:
        got = sorted(k for (k,), _ in groups[var])
        if got != list(range(len(got))):
            missing = sorted(set(range(max(got) + 1)) - set(got))[0]
            raise LogError(filename, f"column {SAMPLE_PREFIX}{var}_{missing} is missing")
    meta["ol_step"] = _positive(meta.get("ol_step", DEFAULT_OL_STEP), "ol_step", filename)
    sampling = _sampling(variables, counts, meta, filename)
    spec = {"horizon": _horizon(sampling), **meta["layout"]}
    horizon = _layout(spec, filename).horizon
    for s in sampling:
        _check_span(s, horizon, filename)
    layout, reason = _fit_layout(spec, sampling, filename)
    coefs = np.empty((table.num_rows, len(variables), layout.n_sections, layout.order + 1))
    worst = np.zeros(len(variables))
    for v, s in enumerate(sampling):
        values = np.column_stack(
            [_numeric_sample(table, f"{SAMPLE_PREFIX}{s.variable}_{k}", filename, s.n)
             for k in range(s.n)]
        )  # fmt: skip
        try:
            for start in range(0, table.num_rows, FIT_CHUNK_ROWS):
                part = values[start : start + FIT_CHUNK_ROWS]
                if s.held:
                    done = fit_steps(layout, np.append(s.times, horizon), part, continuity=0)
                else:
                    done = fit(layout, s.times, part, continuity=0)
                coefs[start : start + FIT_CHUNK_ROWS, v] = done.coefs
                worst[v] = max(worst[v], float(done.residual.max()))
        except LayoutError as exc:
            raise LogError(filename, f"{s.describe()} cannot be fitted: {exc}") from exc
    for key in ("ol_steps", "ol_times", "held"):  # said once, in ol_sampling
        meta.pop(key, None)
    meta["ol_sampling"] = {
        s.variable: {
            "samples": s.n,
            "held": s.held,
            **({"step": s.step} if s.step else {"times": s.times.tolist()}),
        }
        for s in sampling
    }
    meta["fit_rms_max"] = dict(zip(variables, worst.tolist(), strict=True))
    if reason:
        meta["layout_choice"] = reason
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
            lo, hi = parse_bounds({var: pair})[str(var)]
        except ValueError as exc:
            raise LogError(filename, str(exc)) from None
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
    if "control_period" not in rest and (period := control_period(run, t)) is not None:
        rest["control_period"] = period  # s, the default solve-time budget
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
