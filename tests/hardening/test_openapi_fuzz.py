"""schemathesis against /openapi.json: no 5xx, every response matching its documented schema and status."""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi import checks as openapi_checks

#: Starting a training job spawns a process that imports torch; tests/api/routes/test_training.py covers that route
#: with bounded jobs, so the fuzzing leaves it out and stays bounded in time.
EXCLUDED = {("POST", "/api/training")}
#: No 5xx; status codes, content types and bodies as documented. (Not "positive data is accepted": a
#: schema-valid upload of random bytes is rightly refused as an invalid bundle.)
CHECKS = [
    schemathesis.checks.not_a_server_error,
    openapi_checks.status_code_conformance,
    openapi_checks.content_type_conformance,
    openapi_checks.response_schema_conformance,
]


@pytest.mark.slow
def test_every_operation_conforms_to_its_schema(live_server):
    schema = schemathesis.openapi.from_url(f"{live_server.http_url}/openapi.json")
    checked = []
    for result in schema.get_all_operations():
        operation = result.ok()
        if (operation.method.upper(), operation.path) in EXCLUDED:
            continue

        @given(case=operation.as_strategy())
        @settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def check(case):
            case.call_and_validate(checks=CHECKS)

        check()
        checked.append(f"{operation.method.upper()} {operation.path}")
    assert len(checked) >= 12, checked
