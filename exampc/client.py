"""A controller's side of a live run: send each solve to the ExAMPC API as it happens and get
back what the service expects of the next one (cost and solve-time forecast, over-budget
probability, in-domain flag, the approximate plan when asked, alerts).

    run = LiveRun("http://127.0.0.1:8000", token, dataset_id)
    for ...:  # the controller's loop
        answer = run.send(features, plan, kpis)

The one module of the core that talks to a server (httpx); nothing else imports it.
Every instance carries a sequence number, so a request that failed or whose answer was
lost is simply sent again: the service stores each sequence number once.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Mapping
from typing import Any

import httpx
import numpy as np

from exampc import API_PREFIX
from exampc.logformat import KPI_PREFIX
from exampc.spline import SplineLayout, coef_names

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
    http: an httpx client to send with (its base URL is the API's), instead of a new one.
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
        http: httpx.Client | None = None,
    ) -> None:
        self.retry_for = retry_for
        self.http = http or httpx.Client(base_url=url.rstrip("/"), timeout=timeout)
        self.auth = {"Authorization": f"Bearer {token}"}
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
        answer = self._post(f"{self.path}/instances", body)
        self.next_seq = answer["next_seq"]
        return answer

    def alerts(self, after_seq: int | None = None) -> list[dict[str, Any]]:
        """The alerts raised on this run so far (after sequence number after_seq)."""
        params = {} if after_seq is None else {"after_seq": after_seq}
        return self._request("GET", f"{self.path}/alerts", params=params)

    def finish(self, end_reason: str | None = None) -> dict[str, Any]:
        """Close the run: it takes no more instances."""
        params = {} if end_reason is None else {"end_reason": end_reason}
        self.run = self._request("POST", f"{self.path}/finish", params=params)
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
        return self._request("POST", path, json=body)

    def _request(self, method: str, path: str, **kwargs) -> Any:
        """The request's JSON answer, sent again while the API is down or restarting (every
        request here is safe to repeat); LiveRunError for a refusal or after retry_for s."""
        deadline, wait = time.monotonic() + self.retry_for, RETRY_FIRST_S
        while True:
            try:
                response = self.http.request(method, API_PREFIX + path, headers=self.auth, **kwargs)
                if response.status_code not in RETRIED_STATUS:
                    break
                problem = f"{response.status_code} {response.reason_phrase}"
            except httpx.TransportError as exc:  # refused, reset, timed out
                problem = f"{type(exc).__name__}: {exc}"
            if time.monotonic() + wait > deadline:
                raise LiveRunError(
                    f"{method} {path}: the API did not answer for {self.retry_for:g} s ({problem})"
                )
            time.sleep(wait)
            wait = min(2 * wait, RETRY_MAX_S)
        if response.is_error:
            raise LiveRunError(_message(response), response.status_code)
        return response.json()


def _message(response: httpx.Response) -> str:
    try:
        return str(response.json()["error"]["message"])
    except (ValueError, KeyError, TypeError):
        return f"{response.reason_phrase} from {response.request.url}"
