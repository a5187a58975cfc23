"""Property-based requests generated from /openapi.json by schemathesis: no answer is a server error.

Bounded: a handful of examples per operation (GTP_SCHEMATHESIS_EXAMPLES, default 10), so the whole run
stays well under a minute. The schema is read from an app on a throwaway SQLite file; every request is
sent to an app on the test database (SQLite or Postgres, migrated, emptied per operation)."""

from __future__ import annotations

import os
import tempfile

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from service.api.application import create_app
from service.settings import Settings

EXAMPLES = int(os.environ.get("GTP_SCHEMATHESIS_EXAMPLES", "10"))
_SCHEMA_APP = create_app(Settings(database_url=f"sqlite:///{tempfile.gettempdir()}/gtp-openapi-only.db"))
schema = schemathesis.openapi.from_asgi("/openapi.json", _SCHEMA_APP)


@pytest.fixture()
def app(clean_database: str):
    made = create_app(Settings(database_url=clean_database, api_key=None, request_timeout_s=20))
    yield made
    made.state.service.close()


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
def test_no_generated_request_gets_a_server_error(app, case) -> None:
    response = case.call(app=app)
    case.validate_response(response, checks=[not_a_server_error])
    assert response.status_code < 500, response.text
