"""Engines and schema migrations: SQLite (embedded default, WAL) or PostgreSQL by URL.

Contract: `make_engine(url)` configures the connection; `upgrade(url)` brings the schema to the newest Alembic
revision (the only way it is made or changed); `check_schema(engine)` raises `SchemaOutdated` with the fix.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event, make_url, text

MIGRATIONS = Path(os.environ.get("BTFSCAN_MIGRATIONS", Path(__file__).resolve().parents[3] / "migrations"))


PLACEHOLDER_SECRETS = frozenset({"", "changeme", "change-me", "password", "secret", "example", "postgres", "btfscan"})


class PlaceholderSecret(RuntimeError):
    """A deployment that asked for real secrets was given a missing or placeholder one."""


def check_secrets(url: str) -> None:
    """With BTFSCAN_REQUIRE_SECRETS=1 (docker-compose sets it), refuse a database URL with a placeholder password."""
    if os.environ.get("BTFSCAN_REQUIRE_SECRETS", "") not in ("1", "true", "yes") or url.startswith("sqlite"):
        return
    password = make_url(url).password
    if password is None or str(password).lower() in PLACEHOLDER_SECRETS:
        raise PlaceholderSecret(
            "the database password is missing or a placeholder; set POSTGRES_PASSWORD (in .env) to a real secret"
        )


class SchemaOutdated(RuntimeError):
    """The database's schema is not the one this code needs."""


def make_engine(url: str) -> Engine:
    """An engine for `url`; SQLite gets WAL, foreign keys and a busy timeout, so a worker and the API can share it."""
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi: Any, _record: Any) -> None:
            cur = dbapi.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        return engine
    return create_engine(url, pool_pre_ping=True)


@contextlib.contextmanager
def scratch_postgres(admin_url: str, prefix: str) -> Iterator[str]:
    """The URL of a new, empty database on the PostgreSQL server of `admin_url`, dropped after the block
    (for tests and benchmarks)."""
    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        try:
            yield admin_url.rsplit("/", 1)[0] + f"/{name}"
        finally:
            with admin.connect() as conn:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


def alembic_config(url: str) -> Config:
    if not (MIGRATIONS / "env.py").is_file():
        raise SchemaOutdated(f"the migrations folder {MIGRATIONS} is missing (set BTFSCAN_MIGRATIONS)")
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def head_revision() -> str:
    head = ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()
    assert head is not None
    return head


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(url: str) -> str:
    """Run every migration not yet applied; returns the revision the database is at."""
    command.upgrade(alembic_config(url), "head")
    return head_revision()


def check_schema(engine: Engine) -> None:
    current, head = current_revision(engine), head_revision()
    if current != head:
        where = engine.url.render_as_string(hide_password=True)
        raise SchemaOutdated(
            f"the database {where} is at schema revision {current or 'none (empty)'}, this btfscan needs {head}: "
            "run `btfscan db upgrade`"
        )
