"""The dashboard's one door to the REST API: the only module that knows its URLs.

A small synchronous httpx client. Answers are plain dicts and lists (JSON as
the API sends it); every failure, the API refusing a request or not answering
at all, is an `ApiError` carrying the API's own message, so a page can show it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import httpx

PAGE_LIMIT = 1000  # the API's largest page
# ms between the live page's fetches: a new instance is drawn within a second of its arrival
TICK_MS = 500


class ApiError(RuntimeError):
    """A request that failed; `message` is the API's own words (or why it did not answer)."""

    def __init__(self, message: str, status: int | None = None):
        super().__init__(message)
        self.message = message
        self.status = status


class ApiUnavailable(ApiError):
    """The API did not answer at all (down, wrong URL, timed out)."""


@dataclass
class ApiClient:
    """Client of the API at base_url (…/api/v1). token: the bearer token (writes need it).

    timeout: s per request; pages poll every second, so a slow answer is an error.
    http: the httpx client to send through (default: a new one on base_url; tests hand
    in FastAPI's TestClient, an httpx client on the app itself).
    """

    base_url: str
    token: str | None = None
    timeout: float = 10.0
    http: httpx.Client | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.base_url = self.base_url.rstrip("/")
        if self.http is None:
            self.http = httpx.Client(base_url=self.base_url, timeout=self.timeout)

    # -- plumbing ------------------------------------------------------------
    def _request(self, method: str, path: str, **kwargs) -> Any:
        # sent on reads too: the API can be configured to keep reads private
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        try:
            response = self.http.request(method, path, headers=headers, **kwargs)
        except httpx.TimeoutException as exc:
            raise ApiUnavailable(
                f"the API at {self.base_url} did not answer within {self.timeout:g} s"
            ) from exc
        except httpx.TransportError as exc:
            raise ApiUnavailable(f"the API at {self.base_url} does not answer ({exc})") from exc
        if response.is_error:
            raise ApiError(_message(response), response.status_code)
        return response.json()

    def _get(self, path: str, **params) -> Any:
        return self._request("GET", path, params={k: v for k, v in params.items() if v is not None})

    def _post(self, path: str, body: dict | None = None) -> Any:
        return self._request("POST", path, json=body)

    def _pages(self, path: str, limit: int | None = None, **params) -> Iterator[dict]:
        """Items of a paged list, page after page, at most `limit` of them."""
        offset, seen = 0, 0
        while limit is None or seen < limit:
            size = PAGE_LIMIT if limit is None else min(limit - seen, PAGE_LIMIT)
            page = self._get(path, limit=size, offset=offset, **params)
            for item in page["items"][: None if limit is None else limit - seen]:
                seen += 1
                yield item
            offset += len(page["items"])
            if not page["items"] or offset >= page["total"]:
                return

    def close(self) -> None:
        self.http.close()

    # -- reads ---------------------------------------------------------------
    def health(self) -> dict:
        return self._get("/health")

    def datasets(self) -> list[dict]:
        return list(self._pages("/datasets"))

    def dataset(self, dataset_id: int) -> dict:
        return self._get(f"/datasets/{dataset_id}")

    def statistics(self, dataset_id: int) -> dict:
        """Spread (min, p1, median, p99, max, mean) of every feature and KPI of a dataset."""
        return self._get(f"/datasets/{dataset_id}/statistics")

    def runs(self, dataset_id: int) -> list[dict]:
        return list(self._pages(f"/datasets/{dataset_id}/runs"))

    def run(self, dataset_id: int, run_id: int) -> dict:
        return self._get(f"/datasets/{dataset_id}/runs/{run_id}")

    def instances(
        self,
        dataset_id: int,
        run_id: int,
        t_after: float | None = None,
        t_before: float | None = None,
        coefs: bool = False,
        limit: int | None = None,
        monitor_id: int | None = None,
    ) -> list[dict]:
        """Instances of a run in time order with t_after < t < t_before (s): poll for new ones.
        monitor_id: each with that KPI monitor's `forecast` of its features."""
        path = f"/datasets/{dataset_id}/runs/{run_id}/instances"
        params = {"t_after": t_after, "t_before": t_before, "coefs": coefs}
        if monitor_id is not None:
            params["monitor_id"] = monitor_id
        return list(self._pages(path, limit, **params))

    def instance_at(
        self, dataset_id: int, run_id: int, step: int, previous_plan: bool = False
    ) -> dict | None:
        """The step-th instance of a run (0 first), with its OL coefficients (and the previous
        step's plan as `prev_plan_*` features, when asked); None past the end."""
        path = f"/datasets/{dataset_id}/runs/{run_id}/instances"
        options = {"previous_plan": True} if previous_plan else {}
        items = self._get(path, limit=1, offset=step, coefs=True, **options)["items"]
        return items[0] if items else None

    def instance(self, instance_id: int, coefs: bool = True) -> dict:
        return self._get(f"/instances/{instance_id}", coefs=coefs)

    def jobs(self, limit: int = 20) -> list[dict]:
        return self._get("/jobs", limit=limit)["items"]

    def job(self, job_id: int) -> dict:
        return self._get(f"/jobs/{job_id}")

    def models(self, dataset_id: int | None = None, kind: str | None = None) -> list[dict]:
        return list(self._pages("/models", dataset_id=dataset_id, kind=kind))

    def model(self, model_id: int) -> dict:
        return self._get(f"/models/{model_id}")

    def predict(self, model_id: int, instances: list[dict[str, float]], **options) -> dict:
        """An approximate NMPC's plans for feature vectors (name -> value): coefficients,
        trajectories decoded at `times` (s) or `points`, hull envelopes, certificates."""
        return self._post(f"/models/{model_id}/predictions", {"instances": instances, **options})

    def lookahead(
        self, model_id: int, approx_id: int, instances: list[dict[str, float]], times
    ) -> list[dict]:
        """A KPI monitor's forecasts at `times` (s) ahead along the approximate NMPC's plans:
        per instance, kpis (name -> value per time), the moved features and in_domain."""
        body = {"approx_id": approx_id, "instances": instances, "times": list(times)}
        return self._post(f"/models/{model_id}/lookahead", body)["lookaheads"]

    def alerts(self, dataset_id: int, run_id: int, after_seq: int | None = None) -> list[dict]:
        """Alerts raised on a live run (seq, t in s, kind, message), after seq after_seq."""
        path = f"/datasets/{dataset_id}/runs/{run_id}/alerts"
        return self._get(path, after_seq=after_seq)

    def explain_instance(self, model_id: int, instance_id: int) -> dict:
        return self._get(f"/models/{model_id}/explanations/instances/{instance_id}")

    def explain_global(self, model_id: int, output: str | None = None, beeswarm: bool = False):
        """Global SHAP summaries stored at training, one per output (all, or only `output`)."""
        path = f"/models/{model_id}/explanations/global"
        return list(self._pages(path, output=output, beeswarm=beeswarm))

    def formulas(self, model_id: int | None = None, kpi: str | None = None) -> list[dict]:
        """Formulas (Pareto fronts), simplest first, of a model and/or a KPI."""
        return list(self._pages("/formulas", model_id=model_id, kpi=kpi))

    def operating_region(self, formula_id: int, request: dict) -> dict:
        return self._post(f"/formulas/{formula_id}/region", request)

    # -- writes (bearer token) -------------------------------------------------
    def start_simulation(self, request: dict) -> dict:
        return self._post("/simulations", request)

    def start_training(self, request: dict) -> dict:
        return self._post("/models", request)

    def cancel_job(self, job_id: int) -> dict:
        return self._post(f"/jobs/{job_id}/cancel")

    def upload(self, filename: str, content: bytes, fields: dict | None = None) -> dict:
        """Upload an operational log file; the answer names the new dataset."""
        return self._request(
            "POST", "/uploads", files={"file": (filename, content)}, data=fields or {}
        )


def _message(response: httpx.Response) -> str:
    """The API's message from its one error shape, or the status line for anything else."""
    try:
        body = response.json()
        return str(body["error"]["message"])
    except (ValueError, KeyError, TypeError):
        return f"{response.status_code} {response.reason_phrase} from {response.request.url}"
