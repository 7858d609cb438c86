"""Property-based run of the OpenAPI schema (schemathesis): no 5xx, no response off its schema.

Every phase, coverage included (each limit and boundary of every parameter), and
EXAMPLES generated inputs per operation; then stateful sequences that follow the links
added below (upload -> train -> job -> predict; model -> its answers).

The store holds an uploaded AVP dataset and the models trained from it, and the schema
is given examples from them: every path id that exists, the models' real feature
vectors as bodies. So the compute endpoints are reached with valid requests and their
success answers are checked against their schema (the predictions endpoint writes its
answer without validating it and relies on this run). The last test proves that they
were: each compute endpoint answered 2xx at least once.

Examples and links are built from the app's own OpenAPI document and its parameter
names, so an endpoint added later is fuzzed, and given ids, without a change here.
"""

from __future__ import annotations

import copy
from collections import defaultdict

import pytest
import schemathesis
from fixtures_api import (
    AUTH,
    COMPUTE_PATHS,
    log_file_fixture,  # noqa: F401
    trained_fixture,  # noqa: F401
)
from hypothesis import HealthCheck, settings
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

from exampc.ingest import read_log

pytestmark = pytest.mark.slow  # about a minute of generated requests

EXAMPLES = 50  # generated cases per operation and phase
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]
STATUSES: dict[str, set[int]] = defaultdict(set)  # "METHOD path" -> statuses seen


def _ids(trained) -> dict[str, list[int]]:
    """Existing ids of the store, by the parameter name that takes them."""
    c = trained.client
    run = c.get(f"/api/v1/datasets/{trained.dataset_id}/runs").json()["items"][0]
    instances = c.get(
        f"/api/v1/datasets/{trained.dataset_id}/runs/{run['id']}/instances", params={"limit": 2}
    ).json()["items"]
    formulas = c.get("/api/v1/formulas", params={"model_id": trained.symbolic_id}).json()
    jobs = c.get("/api/v1/jobs").json()["items"]
    return {
        "dataset_id": [trained.dataset_id],
        "run_id": [run["id"]],
        "instance_id": [i["id"] for i in instances],
        "model_id": [trained.approx_id, trained.monitor_id, trained.symbolic_id],
        "approx_id": [trained.approx_id],
        "formula_id": [f["id"] for f in formulas["items"][:2]],
        "job_id": [j["id"] for j in jobs],
    }


def _bodies(trained, log) -> dict[str, list[dict]]:
    """Valid request bodies of the operations that take feature vectors, by path ending."""
    x = [dict(zip(log.feature_names, log.features[r].tolist(), strict=True)) for r in (0, 7, 20)]
    horizon = log.layout.horizon
    low, high = log.features[:, 0].min(), log.features[:, 0].max()
    return {
        "/predictions": [
            {"instances": x[:2], "points": 11},
            {"instances": x[2:], "times": [0.0, horizon / 3, horizon]},
        ],
        "/forecasts": [{"instances": x}],
        "/lookahead": [
            {"approx_id": trained.approx_id, "instances": x[:1], "times": [horizon / 2, horizon]}
        ],
        "/explanations": [{"features": x[1]}],
        "/region": [
            {
                "budget": float(log.kpis["solve_time"].mean()),
                "ranges": {log.feature_names[0]: [float(low), float(high)]},
                "held": {k: v for k, v in x[0].items() if k != log.feature_names[0]},
                "points": 9,
            }
        ],
        "/models": [
            {"dataset_id": trained.dataset_id, "target": "kpi", "algo": "forest", "trees": 2}
        ],
    }


def _with_examples(doc: dict, ids: dict[str, list[int]], bodies: dict[str, list[dict]]) -> None:
    """Give every id parameter the ids that exist, and the JSON bodies above, as examples."""
    for path, operations in doc["paths"].items():
        for operation in operations.values():
            for parameter in operation.get("parameters", []):
                values = ids.get(parameter["name"])
                if values:
                    parameter["examples"] = {f"id{v}": {"value": v} for v in values}
            content = operation.get("requestBody", {}).get("content", {})
            ending = next((e for e in bodies if path.endswith(e)), None)
            if ending and "application/json" in content:
                content["application/json"]["examples"] = {
                    f"valid{k}": {"value": body} for k, body in enumerate(bodies[ending])
                }


def _operation_ids(doc: dict) -> dict[tuple[str, str], str]:
    return {
        (method, path): op["operationId"]
        for path, operations in doc["paths"].items()
        for method, op in operations.items()
    }


def _with_links(doc: dict) -> None:
    """OpenAPI links from what a step answers to the next: the id it returns feeds every
    operation that takes that id (a dataset's id into trainings and its reads; a job's
    into its reads; a done training's first model, and a model's id, into the model's
    answers)."""
    ops = _operation_ids(doc)

    def takers(name: str) -> list[tuple[str, dict]]:
        return [
            (op_id, {"parameters": {name: "$response.body#/id"}})
            for (method, path), op_id in ops.items()
            if "{" + name + "}" in path
        ]

    train = (ops["post", "/api/v1/models"], {"requestBody": {"dataset_id": "$response.body#/id"}})
    produced = {
        ("post", "/api/v1/uploads", "201"): [*takers("dataset_id"), train],
        ("post", "/api/v1/models", "202"): takers("job_id"),
        ("get", "/api/v1/models/{model_id}", "200"): takers("model_id"),
        ("get", "/api/v1/jobs/{job_id}", "200"): [
            (op_id, {"parameters": {"model_id": "$response.body#/result/model_ids/0"}})
            for op_id, _ in takers("model_id")
        ],
    }
    for (method, path, status), links in produced.items():
        response = doc["paths"][path][method]["responses"][status]
        response["links"] = {f"to_{op_id}": {"operationId": op_id, **link} for op_id, link in links}


@pytest.fixture(scope="module", name="api_schema")
def api_schema_fixture(trained, log_file):
    doc = copy.deepcopy(trained.client.app.openapi())
    _with_examples(doc, _ids(trained), _bodies(trained, read_log(log_file)))
    _with_links(doc)
    schema = schemathesis.openapi.from_dict(doc)
    schema.app = trained.client.app
    schema.location = "/openapi.json"
    schema.config.phases.coverage.enabled = True
    return schema


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_operation_keeps_to_its_schema(case):
    response = case.call(headers=AUTH)
    STATUSES[f"{case.method} {case.operation.path}"].add(response.status_code)
    case.validate_response(response, checks=CHECKS)


def test_links_chain_upload_training_and_predictions(api_schema):
    machine = api_schema.as_state_machine()

    class Workflow(machine):
        def get_call_kwargs(self, case):
            return {"headers": AUTH}

        def after_call(self, response, case):
            super().after_call(response, case)
            STATUSES[f"{case.method} {case.operation.path}"].add(response.status_code)

        def validate_response(self, response, case, **kwargs):
            # the same checks as above: a schema-valid body may still name features a
            # model does not take, and its 422 is right
            case.validate_response(response, checks=CHECKS)

    # No example database: a run saved against another store state replays as a different
    # draw (a second local run failed with FlakyStrategyDefinition); each run starts fresh,
    # as on a clean CI clone.
    Workflow.run(
        settings=settings(
            max_examples=30,
            stateful_step_count=6,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            database=None,
        )
    )


def test_the_compute_endpoints_answered_with_success():
    """The run above validated success answers, not only refusals."""
    if not STATUSES:
        pytest.skip("checks what the fuzzing tests above saw; they did not run")
    for path in COMPUTE_PATHS:
        seen = STATUSES.get(f"POST {path}", set())
        assert any(200 <= s < 300 for s in seen), f"POST {path} answered only {sorted(seen)}"
