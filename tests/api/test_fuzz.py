"""Schemathesis over every operation of the served schema, with every check but one: no 5xx, no status, header
or body the schema does not declare, input outside the schema refused, undeclared methods a 405 with `Allow`,
auth honoured. Left out: `positive_data_acceptance`, which wants every schema-valid request accepted: the API
checks what no schema can say (a position the rig cannot reach, a job that is not in the queue, a zip that is
not a dataset) and answers 422 naming the field, by design. Bounded for `make test` (a fixed seed,
`BTFSCAN_FUZZ_EXAMPLES` examples per operation, 10 by default); `make fuzz` runs it with many more."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance
from sqlalchemy import update
from sqlalchemy.orm import Session

from btfscan.api.app import create_app
from btfscan.api.settings import Settings
from btfscan.store.db import make_engine, upgrade
from btfscan.store.keys import create_key
from btfscan.store.models import ApiKey, Role
from tests.api.conftest import RIGS, Api

EXAMPLES = int(os.environ.get("BTFSCAN_FUZZ_EXAMPLES", "10"))


HERE = Path(tempfile.mkdtemp(prefix="btfscan-fuzz-"))
APP_SETTINGS: dict[str, Any] = {}


def _app() -> Any:
    """The app fuzzed: its schema is read at collection; it serves once `fuzzed` has run its start-up."""
    (HERE / "rigs.toml").write_text(RIGS.format(time_scale=0), encoding="utf-8")
    settings_ = Settings(
        database_url=f"sqlite:///{HERE / 'fuzz.db'}",
        archive=HERE / "archive",
        config=HERE / "rigs.toml",
        workers=False,
        anonymous_read=False,
        static=HERE / "no-frontend",
    )
    upgrade(settings_.database_url)
    engine = make_engine(settings_.database_url)
    with Session(engine) as s:
        APP_SETTINGS["keys"] = {role.value: create_key(s, f"{role.value}-key", role)[1] for role in Role}
    engine.dispose()
    APP_SETTINGS["settings"] = settings_
    return create_app(settings_)


APP = _app()
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module")
def fuzzed() -> Iterator[Api]:
    """The one server of the whole run (SQLite, no workers: jobs stay queued, nothing moves)."""
    with TestClient(APP) as client:
        yield Api(client, APP_SETTINGS["settings"], APP_SETTINGS["keys"])
    shutil.rmtree(HERE, ignore_errors=True)


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    derandomize=True,  # the same cases every run: a failure here is the code's, never the dice's
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
def test_no_operation_answers_outside_its_schema(case: Any, fuzzed: Api) -> None:
    case.call_and_validate(headers=fuzzed.auth("admin"), excluded_checks=[positive_data_acceptance])
    engine = make_engine(fuzzed.settings.database_url)
    with Session(engine) as s:  # a fuzzed DELETE /api/keys/{id} may have revoked the key the next case needs
        s.execute(update(ApiKey).values(revoked_at=None))
        s.commit()
    engine.dispose()
