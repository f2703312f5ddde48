"""A real server per test (SQLite file or a fresh PostgreSQL database) on the simulated rig at time scale 0,
with a key of each role; `Api.wait` polls a job until it reaches a state."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session

from btfscan.api.app import create_app
from btfscan.api.settings import Settings
from btfscan.store.db import make_engine, upgrade
from btfscan.store.keys import create_key
from btfscan.store.models import Role

RIGS = """
[[rig]]
name = "sim"
exposures_ms = [0.25, 1, 4]

[rig.stage]
kind = "simulated"
time_scale = {time_scale}

[rig.camera]
kind = "virtual"
material = "green-resin"
size = 32
"""
PLAN = {"kind": "in-plane", "start": -30, "stop": 30, "resolution": 2, "light_offset": -10}


@dataclass
class Api:
    client: TestClient
    settings: Settings
    keys: dict[str, str]

    def auth(self, role: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.keys[role]}"}

    def submit(self, role: str = "operator", **change: Any) -> Any:
        body = {"rig": "sim", "plan": PLAN, "strategy": "adaptive", "n": 6, "material": "green-resin", **change}
        return self.client.post("/api/jobs", json=body, headers=self.auth(role))

    def wait(self, job_id: int, *states: str, timeout: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            job: dict[str, Any] = self.client.get(f"/api/jobs/{job_id}", headers=self.auth("viewer")).json()
            if job["state"] in states:
                return job
            if time.monotonic() > deadline:
                raise AssertionError(f"job {job_id} is {job['state']}, not {states}, after {timeout} s")
            time.sleep(0.02)


def make_api(
    db_url: str, tmp_path: Path, workers: bool = True, time_scale: float = 0, **settings: Any
) -> Iterator[Api]:
    upgrade(db_url)
    engine = make_engine(db_url)
    keys = {}
    with Session(engine) as s:
        for role in Role:
            keys[role.value] = create_key(s, f"{role.value}-key", role)[1]
    engine.dispose()
    config: Path | None = tmp_path / "rigs.toml"
    if settings.pop("default_rig", False):
        config = None  # the embedded default rig
    else:
        assert config is not None
        config.write_text(settings.pop("rigs", RIGS).format(time_scale=time_scale), encoding="utf-8")
    s = Settings(
        database_url=db_url,
        archive=settings.pop("archive", tmp_path / "archive"),
        config=config,
        workers=workers,
        # on a thread: tests reach into the worker (monkeypatching its modules); test_serve.py and
        # test_worker_process.py run it in its own process, as `btfscan serve` does
        worker_threads=settings.pop("worker_threads", True),
        anonymous_read=settings.pop("anonymous_read", False),
        static=settings.pop("static", tmp_path / "no-frontend"),
        **settings,
    )
    with TestClient(create_app(s)) as client:
        yield Api(client, s, keys)


@pytest.fixture
def api(db_url: str, tmp_path: Path) -> Iterator[Api]:
    yield from make_api(db_url, tmp_path)


@pytest.fixture
def idle_api(db_url: str, tmp_path: Path) -> Iterator[Api]:
    """The server with no workers: jobs stay queued, for queue tests."""
    yield from make_api(db_url, tmp_path, workers=False)
