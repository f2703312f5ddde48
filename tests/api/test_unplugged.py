"""A rig that is not there: the server starts without it, shows it offline with the reason, keeps its jobs
waiting and takes it when it appears, while the other rigs run; a rig that drops out mid-scan pauses its job
with the reason and is taken again when it is back. Real SHOT-304GS wire protocol over a pty and TCP."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from btfscan.rig.sim_shot import ShotSimulator
from tests.api.conftest import Api, make_api

RIGS = """
[[rig]]
name = "sim"
exposures_ms = [1]
[rig.stage]
kind = "simulated"
time_scale = {{time_scale}}
[rig.camera]
kind = "virtual"
material = "green-resin"
size = 16

[[rig]]
name = "bench"
exposures_ms = [1]
[rig.stage]
kind = "shot"
url = "{url}"
rtscts = false
timeout = 0.3
retries = 1
[rig.camera]
kind = "virtual"
material = "green-resin"
size = 16
"""
PLAN = {"kind": "in-plane", "start": -30, "stop": 30, "resolution": 2, "light_offset": -10}


@contextlib.contextmanager
def lab(db_url: str, tmp_path: Path, url: str) -> Iterator[Api]:
    """The server with a simulated rig `sim` and a SHOT-304GS rig `bench` at `url`."""
    yield from make_api(db_url, tmp_path, rigs=RIGS.format(url=url))


def until(check: Callable[[], Any], what: str, timeout: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout
    while not (found := check()):
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.05)
    return found


def rig(api: Api, name: str) -> dict[str, Any]:
    r = api.client.get(f"/api/rigs/{name}", headers=api.auth("viewer"))
    assert r.status_code == 200, r.text
    return dict(r.json())


def job(api: Api, job_id: int) -> dict[str, Any]:
    return dict(api.client.get(f"/api/jobs/{job_id}", headers=api.auth("viewer")).json())


def test_a_rig_unplugged_at_start_is_offline_its_jobs_wait_and_it_is_taken_when_it_appears(
    db_url: str, tmp_path: Path
) -> None:
    port = tmp_path / "ttyBENCH"  # what udev would name it: not there yet
    device = ShotSimulator(time_scale=0)
    try:
        with lab(db_url, tmp_path, str(port)) as api:  # it starts: before, "Application startup failed"
            bench = until(lambda: (r := rig(api, "bench"))["message"] and r, "the reason on the offline rig")
            assert bench["state"] == "offline"
            assert f"SHOT-304GS at {port}: cannot open the port" in bench["message"]
            assert "trying again in" in bench["message"]
            waiting = api.submit(rig="bench", plan=PLAN, n=3).json()
            ran = api.submit(rig="sim", plan=PLAN, n=3).json()  # the other rig runs meanwhile
            assert api.wait(ran["id"], "completed")["done"] == 3
            assert job(api, waiting["id"])["state"] == "queued"
            refused = api.client.post("/api/rigs/bench/home", headers=api.auth("operator"))
            assert refused.status_code == 409
            assert "rig bench is offline: ConnectionLost: SHOT-304GS at" in refused.json()["detail"]
            port.symlink_to(device.serve_pty())  # plugged in
            done = api.wait(waiting["id"], "completed", timeout=60)
            assert done["done"] == 3
            assert rig(api, "bench")["state"] == "idle"
            assert rig(api, "bench")["message"] is None
            events = api.client.get("/api/rigs/bench/events", headers=api.auth("viewer")).json()
            assert [e["data"]["state"] for e in events if e["kind"] == "rig"][:2] == ["idle", "offline"]  # newest first
    finally:
        device.close()


def test_a_rig_that_drops_out_mid_scan_pauses_its_job_and_is_taken_again(db_url: str, tmp_path: Path) -> None:
    device = ShotSimulator(time_scale=0.02)
    tcp = device.serve_tcp()
    try:
        with lab(db_url, tmp_path, f"socket://127.0.0.1:{tcp}") as api:
            until(lambda: rig(api, "bench")["state"] == "idle", "the bench rig connected")
            started = api.submit(rig="bench", plan=PLAN, n=12).json()
            until(lambda: job(api, started["id"])["done"] >= 3, "three samples")
            device.close()  # unplugged mid-scan
            paused = api.wait(started["id"], "paused", "failed", timeout=30)
            assert paused["state"] == "paused"
            assert paused["error"].startswith("rig bench dropped out: ConnectionLost: SHOT-304GS at socket://127.0.0")
            assert paused["error"].endswith("resume the job once the rig is back")
            kept = paused["done"]
            bench = until(lambda: (r := rig(api, "bench"))["message"] and r, "the rig's reason")
            assert bench["state"] == "offline"
            scan = api.client.get(f"/api/scans/{started['scan_id']}", headers=api.auth("viewer")).json()
            assert scan["status"] == "paused"
            device = ShotSimulator(time_scale=0.02)
            device.serve_tcp(port=tcp)  # back, at the same address
            until(lambda: rig(api, "bench")["state"] == "paused", "the rig back, its job paused", timeout=60)
            resumed = api.client.post(f"/api/jobs/{started['id']}/resume", headers=api.auth("operator"))
            assert resumed.status_code == 200, resumed.text
            done = api.wait(started["id"], "completed", timeout=60)
            assert done["done"] == 12
            samples = api.client.get(f"/api/scans/{started['scan_id']}/samples", headers=api.auth("viewer")).json()
            assert [s["order"] for s in samples] == list(range(12))  # none lost, none repeated
            assert len({s["t"] for s in samples}) == 12
            assert kept >= 3
    finally:
        device.close()
