"""Keys and roles, the 422 messages of impossible submissions, errors as JSON, and a fully typed OpenAPI."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.api.conftest import PLAN, Api, make_api


def test_writes_need_a_key_of_a_sufficient_role(idle_api: Api) -> None:
    api = idle_api
    no_key = api.client.post("/api/jobs", json={"rig": "sim", "material": "x", "plan": PLAN, "n": 4})
    assert no_key.status_code == 401
    assert "needs an API key with the operator role" in no_key.json()["detail"]
    viewer = api.submit("viewer")
    assert viewer.status_code == 403
    assert viewer.json()["detail"] == "this needs the operator role; the key 'viewer-key' is a viewer"
    wrong = api.client.post("/api/jobs", json={}, headers={"Authorization": "Bearer btf_not-a-key"})
    assert wrong.status_code == 401
    assert api.client.post("/api/jobs", json={}, headers={"X-API-Key": api.keys["viewer"]}).status_code == 403
    assert api.submit("operator").status_code == 201
    assert api.client.get("/api/keys", headers=api.auth("operator")).status_code == 403
    # reading: anonymous readers are refused unless the setting opens the archive
    assert api.client.get("/api/scans").status_code == 401
    assert api.client.get("/api/scans", headers=api.auth("viewer")).status_code == 200
    me = api.client.get("/api/me", headers=api.auth("viewer")).json()
    assert me["role"] == "viewer"
    assert me["can"] == {"read": True, "submit": False, "control": False, "admin": False}


def test_a_browser_session_reads_with_its_cookie_and_never_writes_with_it(idle_api: Api) -> None:
    api = idle_api
    assert api.client.post("/api/session").status_code == 401  # a session needs a key
    started = api.client.post("/api/session", headers=api.auth("operator"))
    assert started.status_code == 200, started.text
    assert started.json()["role"] == "operator"
    cookie = started.headers["set-cookie"]
    assert cookie.startswith(f"btfscan_session={api.keys['operator']};")
    assert {"HttpOnly", "Path=/api", "SameSite=strict"} <= {part.strip() for part in cookie.split(";")}
    assert "Secure" not in cookie  # plain HTTP here; over HTTPS it is Secure
    api.client.cookies.clear()
    session = {"Cookie": f"btfscan_session={api.keys['operator']}"}
    assert api.client.get("/api/scans").status_code == 401
    assert api.client.get("/api/scans", headers=session).status_code == 200  # an image, a download link: reads
    assert api.client.get("/api/me", headers=session).json()["role"] == "operator"
    # a write with the cookie alone is anonymous: another site's page could make the browser send it
    write = api.client.post("/api/jobs", json={"rig": "sim", "material": "x", "plan": PLAN, "n": 4}, headers=session)
    assert write.status_code == 401
    # a revoked key's session reads as no key at all (the browser cannot drop the cookie by itself)
    made = api.client.post("/api/keys", json={"name": "gone", "role": "viewer"}, headers=api.auth("admin")).json()
    api.client.delete(f"/api/keys/{made['id']}", headers=api.auth("admin"))
    revoked = api.client.get("/api/scans", headers={"Cookie": f"btfscan_session={made['key']}"})
    assert revoked.status_code == 401
    assert "needs an API key with the viewer role" in revoked.json()["detail"]
    ended = api.client.delete("/api/session")
    assert ended.status_code == 200
    assert ended.json()["role"] is None  # what the browser may do without its key
    assert ended.headers["set-cookie"].startswith('btfscan_session="";')
    assert "Max-Age=0" in ended.headers["set-cookie"]
    api.client.cookies.clear()


def test_admin_manages_keys_and_a_revoked_key_stops_working(idle_api: Api) -> None:
    api = idle_api
    made = api.client.post("/api/keys", json={"name": "alice", "role": "operator"}, headers=api.auth("admin"))
    assert made.status_code == 201
    key = made.json()["key"]
    assert key.startswith("btf_")
    listed = api.client.get("/api/keys", headers=api.auth("admin")).json()
    assert "key" not in listed[-1]
    assert api.client.get("/api/me", headers={"Authorization": f"Bearer {key}"}).json()["role"] == "operator"
    assert api.client.delete(f"/api/keys/{made.json()['id']}", headers=api.auth("admin")).status_code == 200
    assert api.client.get("/api/me", headers={"Authorization": f"Bearer {key}"}).status_code == 401


@pytest.fixture
def open_api(db_url: str, tmp_path: Path) -> Iterator[Api]:
    yield from make_api(db_url, tmp_path, workers=False, anonymous_read=True)


def test_anonymous_reading_when_opened_but_never_writing(open_api: Api) -> None:
    assert open_api.client.get("/api/scans").status_code == 200
    assert open_api.client.get("/api/rigs").json()[0]["name"] == "sim"
    assert open_api.client.post("/api/jobs/1/cancel").status_code == 401


def test_a_number_json_cannot_hold_is_refused(idle_api: Api) -> None:
    body = '{"rig": "sim", "material": "m", "plan": {"start": -30, "stop": 1e999, "resolution": 2}}'
    r = idle_api.client.post(
        "/api/jobs", content=body, headers={**idle_api.auth("operator"), "Content-Type": "application/json"}
    )
    assert r.status_code == 422
    assert r.json()["field"] == "plan.stop"
    assert "finite number" in r.json()["detail"]


@pytest.mark.parametrize(
    ("change", "field", "message"),
    [
        ({"strategy": "best"}, "strategy", "strategy: Input should be 'adaptive', 'paper' or 'uniform' (got 'best')"),
        ({"n": 40}, "n", "n: 40 is not allowed; between 1 and 31 (the points of this plan)"),
        ({"n": 0}, "n", "n: Input should be greater than or equal to 1 (got 0)"),
        ({"rig": "other"}, "rig", "rig: 'other' is not allowed; the name of a configured rig: sim"),
        ({"plan": {**PLAN, "light_offset": -3}}, "plan.light_offset", "must stay 5 deg from the camera"),
        (
            {"plan": {**PLAN, "kind": "sphere"}},
            "plan",
            "plan: the plan's kind must be 'in-plane' (the default), 'directions' or 'hemisphere'",
        ),
        ({"plan": {**PLAN, "resolution": 7}}, "plan", "whole number"),
        ({"plan": {**PLAN, "resolution": -1}}, "plan.resolution", "greater than or equal to 0.001"),
        ({"plan": {**PLAN, "resolution": 1e-300}}, "plan.resolution", "greater than or equal to 0.001"),
        ({"plan": {**PLAN, "resolution": 0.001}}, "plan.resolution", "no finer than 0.002 deg"),
        (
            {"plan": {**PLAN, "start": -80, "stop": 80, "resolution": 0.01}},
            "plan",
            "at most 10,000 points; this one has 16,001",
        ),
        ({"n": 10**30}, "n", "less than or equal to 10000"),
        ({"tags": ["x" * 101]}, "tags.0", "at most 100 characters"),
        ({"material": ""}, "material", "at least 1 character"),
        ({"colour": "red"}, "colour", "Extra inputs are not permitted"),
    ],
)
def test_impossible_submissions_get_422_naming_the_field(
    idle_api: Api, change: dict[str, Any], field: str, message: str
) -> None:
    r = idle_api.submit(**change)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field
    assert message in r.json()["detail"]
    assert idle_api.client.get("/api/jobs", headers=idle_api.auth("viewer")).json() == []  # nothing queued


def test_errors_are_json_without_traces(idle_api: Api) -> None:
    viewer = idle_api.auth("viewer")
    for path, status in (
        ("/api/jobs/99", 404),
        ("/api/scans/99", 404),
        ("/api/scans/99/samples/0/image.exr", 404),
        ("/api/rigs/none", 404),
        ("/api/nothing", 404),
        ("/api/jobs/abc", 404),  # ids are whole numbers: no route takes "abc"
        ("/api/jobs/-3", 422),
    ):
        r = idle_api.client.get(path, headers=viewer)
        assert r.status_code == status, path
        assert set(r.json()) == {"detail", "field"}
        if status == 404 and path.startswith("/api/jobs/abc"):
            assert r.json()["detail"] == "no such address: GET /api/jobs/abc"
        assert "Traceback" not in r.text
    cancel_twice = idle_api.submit().json()["id"]
    operator = idle_api.auth("operator")
    assert idle_api.client.post(f"/api/jobs/{cancel_twice}/cancel", headers=operator).status_code == 200
    again = idle_api.client.post(f"/api/jobs/{cancel_twice}/cancel", headers=operator)
    assert again.status_code == 409
    assert (
        again.json()["detail"]
        == f"job {cancel_twice} is cancelled; it cannot become cancelled (from cancelled: none: it is finished)"
    )


def test_every_response_in_the_openapi_schema_is_typed(idle_api: Api) -> None:
    schema = idle_api.client.get("/openapi.json").json()
    untyped = []
    for path, methods in schema["paths"].items():
        for method, op in methods.items():
            for code, response in op["responses"].items():
                content = response.get("content", {})
                if not content or any(not body.get("schema") for body in content.values()):
                    untyped.append(f"{method.upper()} {path} {code}")
    assert untyped == []
    assert len(schema["paths"]) >= 25


def test_a_download_link_may_carry_its_key_for_reading_only(idle_api: Api) -> None:
    key = idle_api.keys["operator"]
    assert idle_api.client.get(f"/api/scans?key={key}").status_code == 200
    assert idle_api.client.get("/api/scans?key=btf_wrong").status_code == 401
    assert idle_api.client.post(f"/api/jobs?key={key}", json={}).status_code == 401  # writes need the header
