"""The WebSocket of live events: every state change and stored sample, in order; a late client catches up;
a worker in another process reaches the API's watchers through the database (NOTIFY or polling)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from starlette.websockets import WebSocketDisconnect

from tests.api.conftest import Api

EXE = str(Path(sys.executable).parent / "btfscan")


def until_done(ws: Any, job: int) -> list[dict[str, Any]]:
    seen = []
    while True:
        m = ws.receive_json()
        seen.append(m)
        if m["kind"] == "job" and m["job"] == job and m["state"] in ("completed", "failed", "cancelled"):
            return seen


def test_live_events_then_catch_up(api: Api) -> None:
    key = api.keys["viewer"]
    with api.client.websocket_connect(f"/api/events?key={key}") as ws:
        assert ws.receive_json()["kind"] == "hello"
        job = api.submit(n=4).json()["id"]
        live = [m for m in until_done(ws, job) if m["job"] == job]
    kinds = [(m["kind"], m.get("state", m.get("done"))) for m in live]
    assert kinds == [("job", "queued"), ("job", "running"), *(("sample", k) for k in range(1, 5)), ("job", "completed")]
    samples = [m for m in live if m["kind"] == "sample"]
    assert [m["order"] for m in samples] == [0, 1, 2, 3]
    assert all(m["of"] == 4 and m["mean_luminance"] > 0 and m["eta_s"] >= 0 for m in samples)
    assert samples[-1]["eta_s"] == 0
    assert {"theta_l", "phi_l", "theta_v", "phi_v", "t", "axes"} <= set(samples[0])

    with api.client.websocket_connect(f"/api/events?job={job}&key={key}") as ws:  # late: gets it all
        assert ws.receive_json() == {"kind": "hello", "id": live[-1]["id"], "jobs": [job]}
        assert [m["id"] for m in until_done(ws, job)] == [m["id"] for m in live]
    after = samples[1]["id"]
    with api.client.websocket_connect(f"/api/events?job={job}&after={after}&key={key}") as ws:
        ws.receive_json()
        assert [m["id"] for m in until_done(ws, job)] == [m["id"] for m in live if m["id"] > after]


def test_watching_needs_a_key_when_reading_is_closed(api: Api) -> None:
    """Accepted, then closed with 4401 and the reason (a handshake refused would tell a browser nothing)."""
    for query, reason in (("", "this needs an API key"), ("?key=btf_wrong", "the API key is not valid")):
        with (
            pytest.raises(WebSocketDisconnect) as closed,
            api.client.websocket_connect(f"/api/events{query}") as ws,
        ):
            ws.receive_json()
        assert closed.value.code == 4401
        assert closed.value.reason.startswith(reason), closed.value.reason


def test_a_worker_in_another_process_reaches_the_watchers(idle_api: Api) -> None:
    api = idle_api
    job = api.submit(n=3).json()["id"]
    key = api.keys["viewer"]
    with api.client.websocket_connect(f"/api/events?job={job}&key={key}") as ws:
        ws.receive_json()
        assert ws.receive_json()["state"] == "queued"  # caught up
        cmd = [EXE, "worker", "--rig", "sim", "--config", str(api.settings.config), "--once", "--poll", "0.05"]
        cmd += ["--url", api.settings.database_url, "--archive", str(api.settings.archive)]
        worker = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=os.environ.copy())
        assert worker.returncode == 0, worker.stderr
        seen = until_done(ws, job)
    assert [m.get("state", m.get("done")) for m in seen] == ["running", 1, 2, 3, "completed"]


def test_the_key_can_come_as_the_first_message_not_in_the_url(api: Api) -> None:
    """With auth=message the key is in no URL (so in no access log or browser console)."""
    with api.client.websocket_connect("/api/events?auth=message") as ws:
        ws.send_json({"key": api.keys["viewer"]})
        assert ws.receive_json()["kind"] == "hello"
        job = api.submit(n=2).json()["id"]
        assert until_done(ws, job)[-1]["state"] == "completed"
    for first, reason in (
        ({"key": "btf_wrong"}, "the API key is not valid"),
        ({"key": None}, "this needs an API key with the viewer role"),  # reading is closed on this server
        ({"key": 5}, "the first message must be"),
        ([1, 2], "the first message must be"),
    ):
        with api.client.websocket_connect("/api/events?auth=message") as ws:
            ws.send_json(first)
            with pytest.raises(WebSocketDisconnect) as e:
                ws.receive_json()
            assert e.value.code == 4401
            assert e.value.reason.startswith(reason), (first, e.value.reason)
    with api.client.websocket_connect("/api/events?auth=message") as ws:
        ws.send_text("not json")
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == 4401


@pytest.mark.parametrize("auth", ["url", "message"])
def test_a_revoked_key_loses_its_open_websocket_at_once(idle_api: Api, auth: str) -> None:
    api = idle_api
    made = api.client.post("/api/keys", json={"name": "visitor", "role": "viewer"}, headers=api.auth("admin")).json()
    url = "/api/events?auth=message" if auth == "message" else f"/api/events?key={made['key']}"
    with (
        api.client.websocket_connect(url) as ws,
        api.client.websocket_connect(f"/api/events?key={api.keys['viewer']}") as other,
    ):
        if auth == "message":
            ws.send_json({"key": made["key"]})
        assert ws.receive_json()["kind"] == "hello"
        assert other.receive_json()["kind"] == "hello"
        r = api.client.delete(f"/api/keys/{made['id']}", headers=api.auth("admin"))
        assert r.status_code == 200
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()  # before any further event: the revocation is not one
        assert e.value.code == 4401
        assert "revoked" in e.value.reason
        job = api.submit(n=1).json()["id"]  # the key still valid keeps its socket, and hears nothing of keys
        m = other.receive_json()
        assert (m["kind"], m["job"], m["state"]) == ("job", job, "queued")
