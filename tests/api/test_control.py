"""The queue (priority, FIFO, reorder), pause/resume/cancel at sample boundaries, and the rig's commands:
move, the emergency stop that pauses the running job and holds the rig until reset."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import sessionmaker

from btfscan.rig.config import build_rig, load_config
from btfscan.service.worker import RigWorker
from btfscan.store.archive import Archive
from btfscan.store.db import make_engine
from btfscan.store.models import Job, Sample
from tests.api.conftest import Api, make_api


@pytest.fixture
def slow_api(db_url: str, tmp_path: Path) -> Iterator[Api]:
    """Motion at 5 % of real time: a sample takes long enough to act in the middle of a scan."""
    yield from make_api(db_url, tmp_path, time_scale=0.05)


def test_priority_then_fifo_and_reordering_decide_what_runs_next(idle_api: Api) -> None:
    api = idle_api
    a, b = api.submit().json()["id"], api.submit().json()["id"]
    c = api.submit(priority=5).json()["id"]
    viewer, operator = api.auth("viewer"), api.auth("operator")
    queue = api.client.get("/api/rigs/sim/queue", headers=viewer).json()
    assert [(j["id"], j["queue_position"]) for j in queue] == [(c, 0), (a, 1), (b, 2)]
    r = api.client.put("/api/rigs/sim/queue", json={"order": [c, b, a]}, headers=operator)
    assert [j["id"] for j in r.json()] == [c, b, a]
    r = api.client.put("/api/rigs/sim/queue", json={"order": [b, c, a]}, headers=operator)
    assert r.status_code == 422
    assert f"job {c} has priority 5 > job {b}'s 0" in r.json()["detail"]
    assert api.client.put("/api/rigs/sim/queue", json={"order": [b, a]}, headers=operator).status_code == 422
    assert api.client.patch(f"/api/jobs/{c}", json={"priority": 0}, headers=operator).json()["priority"] == 0
    r = api.client.put("/api/rigs/sim/queue", json={"order": [b, c, a]}, headers=operator)
    assert [j["id"] for j in r.json()] == [b, c, a]

    # a worker now runs them in exactly that order
    engine = make_engine(api.settings.database_url)
    sessions = sessionmaker(engine, expire_on_commit=False)
    rig = build_rig(load_config(api.settings.config)[0])
    asyncio.run(RigWorker(sessions, rig, Archive(api.settings.archive), poll_s=0.01).run(once=True))
    with sessions() as s:
        started = [j.id for j in s.scalars(select(Job).order_by(Job.started_at))]
        assert started == [b, c, a]
        assert {j.state.value for j in s.scalars(select(Job))} == {"completed"}
    engine.dispose()


def wait_for(what: str, predicate: object, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def test_pause_holds_the_rig_resume_continues_cancel_keeps_the_samples(slow_api: Api) -> None:
    api = slow_api
    viewer, operator = api.auth("viewer"), api.auth("operator")
    first = api.submit(n=12).json()["id"]
    second = api.submit(n=3).json()["id"]
    wait_for("a sample", lambda: api.client.get(f"/api/jobs/{first}", headers=viewer).json()["done"] >= 1)
    assert api.client.post(f"/api/jobs/{first}/pause", headers=operator).json()["state"] == "paused"
    scan_id = api.client.get(f"/api/jobs/{first}", headers=viewer).json()["scan_id"]

    def scan_status() -> str:
        return str(api.client.get(f"/api/scans/{scan_id}", headers=viewer).json()["status"])

    wait_for("the pause", lambda: scan_status() == "paused")
    held = api.client.get(f"/api/jobs/{first}", headers=viewer).json()["done"]
    time.sleep(0.5)
    assert api.client.get(f"/api/jobs/{first}", headers=viewer).json()["done"] == held  # nothing measured
    assert api.client.get(f"/api/jobs/{second}", headers=viewer).json()["state"] == "queued"  # the rig is held
    assert api.client.get("/api/rigs/sim", headers=viewer).json()["state"] == "paused"

    assert api.client.post(f"/api/jobs/{first}/resume", headers=operator).json()["state"] == "running"
    wait_for("more samples", lambda: api.client.get(f"/api/jobs/{first}", headers=viewer).json()["done"] > held)
    cancelled = api.client.post(f"/api/jobs/{first}/cancel", headers=operator).json()
    assert cancelled["state"] == "cancelled"
    wait_for(
        "the cancel", lambda: api.client.get(f"/api/scans/{scan_id}", headers=viewer).json()["status"] == "cancelled"
    )
    kept = api.client.get(f"/api/scans/{scan_id}", headers=viewer).json()["samples"]
    assert held < kept < 12
    assert api.wait(second, "completed")["done"] == 3  # the rig went on to the next job


def test_a_pause_answers_with_the_sample_in_flight_stored_and_says_pausing_until_then(
    slow_api: Api, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The answer to Pause is the truth from then on: the job paused with as many samples as its scan has, the
    scan "paused". An answer that cannot wait says `pausing` while the scan says "pausing"."""
    api = slow_api
    viewer, operator = api.auth("viewer"), api.auth("operator")
    job = api.submit(n=20).json()["id"]
    wait_for("a sample", lambda: api.client.get(f"/api/jobs/{job}", headers=viewer).json()["done"] >= 1)
    paused = api.client.post(f"/api/jobs/{job}/pause", headers=operator).json()
    scan = api.client.get(f"/api/scans/{paused['scan_id']}", headers=viewer).json()
    assert (paused["state"], paused["pausing"]) == ("paused", False)
    assert (scan["status"], scan["samples"]) == ("paused", paused["done"])
    time.sleep(0.5)
    assert api.client.get(f"/api/scans/{scan['id']}", headers=viewer).json()["samples"] == paused["done"]
    history = api.client.get(f"/api/jobs/{job}/events", headers=viewer).json()
    assert f"job {job} paused with {paused['done']} samples stored" in [e["text"] for e in history]

    from btfscan.api import routes_jobs

    monkeypatch.setattr(routes_jobs, "SETTLE_S", 0.0)  # an answer that does not wait for the sample in flight
    api.client.post(f"/api/jobs/{job}/resume", headers=operator)
    wait_for("more samples", lambda: api.client.get(f"/api/jobs/{job}", headers=viewer).json()["done"] > paused["done"])
    answer = api.client.post(f"/api/jobs/{job}/pause", headers=operator).json()
    if answer["pausing"]:  # (unless it was answered just at a sample boundary)
        assert api.client.get(f"/api/scans/{scan['id']}", headers=viewer).json()["status"] in ("pausing", "paused")
    status = lambda: api.client.get(f"/api/scans/{scan['id']}", headers=viewer).json()["status"]  # noqa: E731
    wait_for("the pause", lambda: status() == "paused")
    final = api.client.get(f"/api/jobs/{job}", headers=viewer).json()
    assert final["pausing"] is False
    assert final["done"] == api.client.get(f"/api/scans/{scan['id']}", headers=viewer).json()["samples"]
    assert final["done"] >= answer["done"]


def test_move_and_the_emergency_stop(slow_api: Api) -> None:
    api = slow_api
    viewer, operator = api.auth("viewer"), api.auth("operator")
    wait_for("the worker", lambda: api.client.get("/api/rigs/sim", headers=viewer).json()["state"] == "idle")
    rig = api.client.get("/api/rigs/sim", headers=viewer).json()
    assert rig["stage"] == "simulated"
    assert "black-velvet" in rig["materials"]  # what its virtual camera renders when a job names it
    assert rig["default_material"] == "green-resin"
    assert rig["axes"]["tilt"]["low"] is not None
    moved = api.client.post("/api/rigs/sim/move", json={"axes": {"pan": 10, "tilt": 20, "light": 30}}, headers=operator)
    assert moved.status_code == 200, moved.text
    assert moved.json()["result"]["position"]["pan"] == pytest.approx(10)
    assert api.client.get("/api/rigs/sim", headers=viewer).json()["position"]["tilt"] == pytest.approx(20)
    far = api.client.post("/api/rigs/sim/move", json={"axes": {"tilt": 500}}, headers=operator)
    assert far.status_code == 422
    assert "tilt" in far.json()["detail"]
    assert api.client.post("/api/rigs/sim/move", json={"axes": {"pan": 1}}, headers=viewer).status_code == 403

    job = api.submit(n=12).json()["id"]
    wait_for("a sample", lambda: api.client.get(f"/api/jobs/{job}", headers=viewer).json()["done"] >= 2)
    busy = api.client.post("/api/rigs/sim/move", json={"axes": {"pan": 0}}, headers=operator)
    assert busy.status_code == 409
    assert f"running job {job}" in busy.json()["detail"]
    stop = api.client.post("/api/rigs/sim/stop", headers=operator)
    assert stop.status_code == 200, stop.text
    assert stop.json()["result"]["job"] == job
    state = api.client.get(f"/api/jobs/{job}", headers=viewer).json()
    assert state["state"] == "paused"
    assert "emergency stop by operator-key" in state["error"]
    rig = api.client.get("/api/rigs/sim", headers=viewer).json()
    assert rig["state"] == "stopped"
    stopped_at, done = rig["position"], state["done"]
    time.sleep(1.0)  # long enough for several samples at this time scale: the stage must not move again
    assert api.client.get(f"/api/jobs/{job}", headers=viewer).json()["done"] == done
    assert api.client.get("/api/rigs/sim", headers=viewer).json()["position"] == stopped_at
    refused = api.client.post(f"/api/jobs/{job}/resume", headers=operator)
    assert refused.status_code == 409
    assert "reset it before resuming" in refused.json()["detail"]
    reset = api.client.post("/api/rigs/sim/reset", headers=operator)
    assert reset.status_code == 200, reset.text
    assert reset.json()["state"] == "done"
    assert api.client.get("/api/rigs/sim", headers=viewer).json()["state"] == "paused"
    resumed = api.client.post(f"/api/jobs/{job}/resume", headers=operator).json()
    assert resumed["state"] == "running"
    assert resumed["error"] is None  # the stop's message is over once the job goes on: it lives in the history
    finished = api.wait(job, "completed")
    assert finished["done"] == 12
    assert finished["error"] is None
    history = api.client.get(f"/api/jobs/{job}/events", headers=viewer).json()
    assert [e["data"]["state"] for e in history] == ["queued", "running", "paused", "running", "completed"]
    assert history[2]["text"] == f"job {job} paused: {state['error']}"
    assert history[3]["text"] == f"job {job} running by operator-key"
    with_samples = api.client.get(f"/api/jobs/{job}/events?samples=true", headers=viewer).json()
    assert len(with_samples) == len(history) + 12
    log = api.client.get("/api/rigs/sim/events", headers=viewer).json()  # newest first
    texts = [e["text"] for e in log]
    assert texts[0] == f"job {job} completed"
    assert any(t.startswith("rig sim stopped: emergency stop by operator-key") for t in texts)
    assert any(t.startswith("rig sim") and "reset by operator-key" in t for t in texts)
    older = api.client.get(f"/api/rigs/sim/events?before={log[1]['id']}&limit=1", headers=viewer).json()
    assert [e["id"] for e in older] == [log[2]["id"]]
    assert api.client.get("/api/rigs/nope/events", headers=viewer).status_code == 404
    assert api.client.get("/api/jobs/999/events", headers=viewer).status_code == 404
    engine = make_engine(api.settings.database_url)
    with sessionmaker(engine)() as s:
        points = [(x.theta_v, x.phi_v) for x in s.scalars(select(Sample))]
    engine.dispose()
    assert len(points) == len(set(points)) == 12  # the sample cut short by the stop was measured once, later


def test_an_embedded_worker_that_fails_is_started_again(
    db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import btfscan.service.worker as worker_module
    from btfscan.service.hosting import EmbeddedWorker

    real, failures = worker_module.claim, [0]

    def flaky_claim(session: object, rig: str) -> object:
        if failures[0] < 2:
            failures[0] += 1
            raise OperationalError("SELECT ...", {}, Exception("the database went away"))
        return real(session, rig)  # type: ignore[arg-type]

    monkeypatch.setattr(worker_module, "claim", flaky_claim)
    monkeypatch.setattr(EmbeddedWorker, "RESTART_S", 0.1)
    for api in make_api(db_url, tmp_path):
        job = api.submit(n=3).json()["id"]
        assert api.wait(job, "completed")["done"] == 3
    assert failures[0] == 2
