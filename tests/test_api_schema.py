"""Property-based run of the OpenAPI schema (schemathesis): no 5xx, no response off the schema.

Examples and fuzzing phases, a few examples per operation, so it stays well under a minute.

Runs against a store holding an uploaded dataset and trained models, with the
write token, so that generated requests reach real resources and real writes.
"""

from __future__ import annotations

import pytest
import schemathesis
from fixtures_api import (
    AUTH,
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

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]


@pytest.fixture(name="api_schema")
def api_schema_fixture(trained):
    schema = schemathesis.openapi.from_asgi("/openapi.json", trained.client.app)
    # The coverage phase sends every size limit (1000 instances x 2000 times): minutes here.
    schema.config.phases.coverage.enabled = False
    return schema


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=5, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_operation_keeps_to_its_schema(case):
    case.call_and_validate(headers=AUTH, checks=CHECKS)
