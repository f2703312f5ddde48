"""The service tests' database and archive (SQLite and PostgreSQL, from the top conftest's db_url)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from btfscan.store.archive import Archive
from btfscan.store.db import make_engine, upgrade
from btfscan.store.models import RigRow


@pytest.fixture
def env(db_url: str, tmp_path: Path) -> Iterator[tuple[sessionmaker[Session], Archive]]:
    upgrade(db_url)
    engine = make_engine(db_url)
    sessions = sessionmaker(engine, expire_on_commit=False)
    with sessions() as s:
        s.add(RigRow(name="sim", config={}))
        s.commit()
    yield sessions, Archive(tmp_path / "archive")
    engine.dispose()
