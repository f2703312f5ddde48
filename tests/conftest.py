"""Shared fixtures: `db_url` gives each test its own database, a temporary SQLite file or a fresh PostgreSQL one."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from btfscan.store.db import scratch_postgres

PG_ADMIN = os.environ.get("BTFSCAN_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'archive.db'}"
        return
    with scratch_postgres(PG_ADMIN, "btfscan_test") as url:
        yield url
