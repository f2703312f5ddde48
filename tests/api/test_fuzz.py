"""Schemathesis over every operation of the served schema, with every check but one: no 5xx, no status, header
or body the schema does not declare, input outside the schema refused, undeclared methods a 405 with `Allow`,
auth honoured. Left out: `positive_data_acceptance`, which wants every schema-valid request accepted: the API
checks what no schema can say (a position the rig cannot reach, a job that is not in the queue, a zip that is
not a dataset) and answers 422 naming the field, by design. Bounded for `make test` (a fixed seed,
`BTFSCAN_FUZZ_EXAMPLES` examples per operation, 10 by default); `make fuzz` runs it with many more."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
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
from btfscan.store.db import make_engine, scratch_postgres, upgrade
from btfscan.store.keys import create_key
from btfscan.store.models import ApiKey, Role
from tests.api.conftest import RIGS, Api
from tests.conftest import PG_ADMIN

EXAMPLES = int(os.environ.get("BTFSCAN_FUZZ_EXAMPLES", "10"))


STACK = contextlib.ExitStack()  # closed by the `servers` fixture: the scratch database and the folders


@dataclass
class Target:
    """One app fuzzed: built (database migrated, keys made) at collection, since its schema is read then;
    it serves once `servers` has run its start-up."""

    name: str
    settings: Settings
    keys: dict[str, str]
    app: Any


def _target(name: str, url: str) -> Target:
    here = Path(STACK.enter_context(tempfile.TemporaryDirectory(prefix=f"btfscan-fuzz-{name}-")))
    (here / "rigs.toml").write_text(RIGS.format(time_scale=0), encoding="utf-8")
    settings_ = Settings(
        database_url=url,
        archive=here / "archive",
        config=here / "rigs.toml",
        workers=False,
        anonymous_read=False,
        static=here / "no-frontend",
    )
    upgrade(url)
    engine = make_engine(url)
    with Session(engine) as s:
        keys = {role.value: create_key(s, f"{role.value}-key", role)[1] for role in Role}
    engine.dispose()
    return Target(name, settings_, keys, create_app(settings_))


def _sqlite_url() -> str:
    folder = STACK.enter_context(tempfile.TemporaryDirectory(prefix="btfscan-fuzz-db-"))
    return f"sqlite:///{folder}/fuzz.db"


# SQLite, the embedded default, and PostgreSQL, the stricter one (no NUL in text, 32-bit integers)
TARGETS = {
    "sqlite": _target("sqlite", _sqlite_url()),
    "postgresql": _target("postgresql", STACK.enter_context(scratch_postgres(PG_ADMIN, "btfscan_fuzz"))),
}
SQLITE = schemathesis.openapi.from_asgi("/openapi.json", TARGETS["sqlite"].app)
POSTGRES = schemathesis.openapi.from_asgi("/openapi.json", TARGETS["postgresql"].app)


@pytest.fixture(scope="module")
def servers() -> Iterator[dict[str, Api]]:
    """Both servers for the whole run (no workers: jobs stay queued, nothing moves)."""
    with STACK, TestClient(TARGETS["sqlite"].app) as lite, TestClient(TARGETS["postgresql"].app) as pg:
        yield {
            "sqlite": Api(lite, TARGETS["sqlite"].settings, TARGETS["sqlite"].keys),
            "postgresql": Api(pg, TARGETS["postgresql"].settings, TARGETS["postgresql"].keys),
        }


FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,  # the same cases every run: a failure here is the code's, never the dice's
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)


def _check(case: Any, api: Api) -> None:
    case.call_and_validate(headers=api.auth("admin"), excluded_checks=[positive_data_acceptance])
    engine = make_engine(api.settings.database_url)
    with Session(engine) as s:  # a fuzzed DELETE /api/keys/{id} may have revoked the key the next case needs
        s.execute(update(ApiKey).values(revoked_at=None))
        s.commit()
    engine.dispose()


@SQLITE.parametrize()
@FUZZ
def test_no_operation_answers_outside_its_schema_on_sqlite(case: Any, servers: dict[str, Api]) -> None:
    _check(case, servers["sqlite"])


@POSTGRES.parametrize()
@FUZZ
def test_no_operation_answers_outside_its_schema_on_postgresql(case: Any, servers: dict[str, Api]) -> None:
    _check(case, servers["postgresql"])
