"""A controller's side of a live run: send each solve to the ExAMPC API as it happens and get
back what the service expects of the next one (cost and solve-time forecast, over-budget
probability, in-domain flag, the approximate plan when asked, alerts).

    run = LiveRun("http://127.0.0.1:8000", token, dataset_id)
    for ...:  # the controller's loop
        answer = run.send(features, plan, kpis)

The one module of the core that talks to a server; nothing else imports it. It speaks
HTTP/1.1 over one kept-alive connection of the standard library (`http.client`): in a
20 ms control loop, httpx's machinery cost 0.55 ms of CPU a request more
(bench/bench_live.py).
Every instance carries a sequence number, so a request that failed or whose answer was
lost is simply sent again: the service stores each sequence number once.
"""

from __future__ import annotations

import http.client
import json
import math
import time
import uuid
from collections.abc import Mapping
from typing import Any
from urllib.parse import urlencode, urlsplit

import numpy as np

from exampc import API_PREFIX
from exampc.logformat import KPI_PREFIX
from exampc.spline import SplineLayout, coef_names

try:  # a tenth of the json module's time for a row of a few hundred floats
    import orjson
except ImportError:  # pragma: no cover - orjson comes with the web extra
    orjson = None


def _dumps(body: Any, finite: bool = True) -> bytes:
    """body as JSON. finite False: it may hold NaN or infinities, which orjson would write
    as null; json writes them as NaN and Infinity, which the API names as such."""
    if orjson is None or not finite:
        return json.dumps(body, default=float).encode()
    return orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY)


def _loads(content: bytes) -> Any:
    return json.loads(content) if orjson is None else orjson.loads(content)


def _finite(rows: list[dict[str, Any]]) -> bool:
    return all(
        v is None or isinstance(v, str) or math.isfinite(v) for row in rows for v in row.values()
    )


RETRY_FOR_S = 30.0  # s a request is retried for while the API does not answer
RETRY_FIRST_S, RETRY_MAX_S = 0.05, 1.0  # s, the first wait between retries and the longest
RETRIED_STATUS = frozenset({500, 502, 503, 504})


class LiveRunError(RuntimeError):
    """The API refused a request (status, message), or did not answer for retry_for s."""

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message if status is None else f"{status}: {message}")
        self.status, self.message = status, message


class LiveRun:
    """A run of a controller streamed into a dataset of the API.

    url: the API's base (http://host:port). token: its EXAMPC_API_TOKEN. dataset: the id
    of a dataset to stream into (uploaded or declared), or a declaration of a new one
    (name, features, kpis, variables, layout, extra, bounds, control_period as `POST
    /datasets` takes them; declaring the same again joins it). label: the run's label;
    a LiveRun opened again with the label of a live run continues it. monitor_id,
    approx_id, budget (s), webhook_url: how the run is watched (`POST .../runs`).
    timeout: s per request; retry_for: s a request is retried while the API is down.
    http: an httpx client to send with (its base URL is the API's, an ASGI app's in tests),
    instead of the connection of the standard library.
    """

    def __init__(
        self,
        url: str,
        token: str,
        dataset: int | Mapping[str, Any],
        *,
        label: str | None = None,
        monitor_id: int | None = None,
        approx_id: int | None = None,
        budget: float | None = None,
        webhook_url: str | None = None,
        timeout: float = 5.0,
        retry_for: float = RETRY_FOR_S,
        http: Any = None,
    ) -> None:
        self.retry_for = retry_for
        self.http = _Httpx(http) if http is not None else _Connection(url, timeout)
        self.auth = {"Authorization": f"Bearer {token}"}
        self._json_headers = {**self.auth, "Content-Type": "application/json"}
        if isinstance(dataset, Mapping):
            dataset = self._post("/datasets", dict(dataset))["id"]
        self.dataset = self._get(f"/datasets/{dataset}")
        self.layout = SplineLayout.from_dict(self.dataset["layout"])
        self.coef_columns = coef_names(self.layout, self.dataset["variables"])
        options = {
            "label": label or f"live-{uuid.uuid4().hex[:12]}",
            "monitor_id": monitor_id,
            "approx_id": approx_id,
            "budget": budget,
            "webhook_url": webhook_url,
        }
        body = {k: v for k, v in options.items() if v is not None}
        self.run = self._post(f"/datasets/{dataset}/runs", body)
        self.next_seq: int = self.run["next_seq"]
        self.path = f"/datasets/{dataset}/runs/{self.run['id']}"
        self._clock = time.monotonic() - (self.run["t_end"] or 0.0)

    @property
    def run_id(self) -> int:
        return self.run["id"]

    def row(
        self,
        features: Mapping[str, float],
        plan: Mapping[str, Any] | np.ndarray | None = None,
        kpis: Mapping[str, float] | None = None,
        t: float | None = None,
        extra: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        """One instance in the upload's columns. plan: variable -> (sections, order + 1)
        Legendre coefficients, or one array (variables, sections, order + 1) in the
        dataset's order of variables. kpis: name (without kpi_) -> value; t (s): the
        time of the solve, default the wall time since the run was opened."""
        row: dict[str, float] = {
            "t": time.monotonic() - self._clock if t is None else float(t),
            **{k: float(v) for k, v in features.items()},
            **{KPI_PREFIX + k: float(v) for k, v in (kpis or {}).items()},
            **{k: float(v) for k, v in (extra or {}).items()},
        }
        if plan is not None:
            if isinstance(plan, Mapping):
                plan = np.stack([np.asarray(plan[v], float) for v in self.dataset["variables"]])
            row.update(zip(self.coef_columns, np.ravel(plan).tolist(), strict=True))
        return row

    def send(
        self,
        features: Mapping[str, float],
        plan: Mapping[str, Any] | np.ndarray | None = None,
        kpis: Mapping[str, float] | None = None,
        *,
        t: float | None = None,
        extra: Mapping[str, float] | None = None,
        with_plan: bool = False,
    ) -> dict[str, Any]:
        """Append one solved instance; returns the API's answer (`AppendOut`): `expected`
        of the next solve and the `alerts` raised. with_plan: include the approximate
        NMPC's plan for the next solve."""
        return self.send_rows([self.row(features, plan, kpis, t, extra)], with_plan)

    def send_rows(self, rows: list[dict[str, float]], with_plan: bool = False) -> dict[str, Any]:
        """Append instances given in the upload's columns, numbered from next_seq on."""
        body = {"first_seq": self.next_seq, "rows": rows, "plan": with_plan}
        answer = self._request("POST", f"{self.path}/instances", _dumps(body, _finite(rows)))
        self.next_seq = answer["next_seq"]
        return answer

    def alerts(self, after_seq: int | None = None) -> list[dict[str, Any]]:
        """The alerts raised on this run so far (after sequence number after_seq)."""
        query = "" if after_seq is None else "?" + urlencode({"after_seq": after_seq})
        return self._request("GET", f"{self.path}/alerts{query}")

    def finish(self, end_reason: str | None = None) -> dict[str, Any]:
        """Close the run: it takes no more instances."""
        query = "" if end_reason is None else "?" + urlencode({"end_reason": end_reason})
        self.run = self._request("POST", f"{self.path}/finish{query}")
        return self.run

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> LiveRun:
        return self

    def __exit__(self, *_) -> None:
        self.close()

    # -- plumbing ------------------------------------------------------------
    def _get(self, path: str) -> Any:
        return self._request("GET", path)

    def _post(self, path: str, body: dict) -> Any:
        return self._request("POST", path, _dumps(body))

    def _request(self, method: str, path: str, body: bytes | None = None) -> Any:
        """The request's JSON answer, sent again while the API is down or restarting (every
        request here is safe to repeat); LiveRunError for a refusal or after retry_for s.
        A kept-alive connection the server has closed is opened again at once."""
        headers = self._json_headers if body is not None else self.auth
        deadline, wait, fresh = time.monotonic() + self.retry_for, RETRY_FIRST_S, False
        while True:
            try:
                status, reason, content = self.http.request(
                    method, API_PREFIX + path, body, headers
                )
                if status not in RETRIED_STATUS:
                    break
                problem = f"{status} {reason}"
            except self.http.errors as exc:  # refused, reset, timed out
                problem = f"{type(exc).__name__}: {exc}"
                self.http.reset()
                if not fresh:  # the first failure may be a connection closed while idle
                    fresh = True
                    continue
            if time.monotonic() + wait > deadline:
                raise LiveRunError(
                    f"{method} {path}: the API did not answer for {self.retry_for:g} s ({problem})"
                )
            time.sleep(wait)
            wait = min(2 * wait, RETRY_MAX_S)
        if status >= 400:
            raise LiveRunError(_message(content, reason, path), status)
        return _loads(content)


class _Connection:
    """One kept-alive HTTP/1.1 connection to the API (http or https), reopened on demand."""

    errors = (OSError, http.client.HTTPException)  # timeouts and resets are OSErrors

    def __init__(self, url: str, timeout: float):
        parts = urlsplit(url.rstrip("/"))
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"the API's URL must be http(s)://host[:port], got {url!r}")
        https = parts.scheme == "https"
        kind = http.client.HTTPSConnection if https else http.client.HTTPConnection
        self.prefix = parts.path
        self.connection = kind(parts.hostname, parts.port, timeout=timeout)

    def request(self, method, path, body, headers) -> tuple[int, str, bytes]:
        self.connection.request(method, self.prefix + path, body, headers)
        response = self.connection.getresponse()
        return response.status, response.reason, response.read()

    def reset(self) -> None:
        self.connection.close()

    def close(self) -> None:
        self.connection.close()


class _Httpx:
    """An httpx client given to LiveRun (a test's client of the app, say), spoken to alike."""

    def __init__(self, client):
        import httpx

        self.client, self.errors = client, (httpx.TransportError,)

    def request(self, method, path, body, headers) -> tuple[int, str, bytes]:
        response = self.client.request(method, path, content=body, headers=headers)
        return response.status_code, response.reason_phrase, response.content

    def reset(self) -> None:
        pass  # httpx reconnects by itself

    def close(self) -> None:
        self.client.close()


def _message(content: bytes, reason: str, path: str) -> str:
    try:
        return str(_loads(content)["error"]["message"])
    except (ValueError, KeyError, TypeError):
        return f"{reason} from {path}"
