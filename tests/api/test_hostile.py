"""What a hostile or careless client tried, each a regression test: integers past the database's range, dates
out of range, odd paths, corrupt and oversized zips, keys under other names, plans too big to check, imports
carrying files the format does not define, and the HTTP details a pooled client or a fuzzer relies on."""

from __future__ import annotations

import gzip
import http.client
import io
import json
import logging
import socket
import struct
import tempfile
import threading
import time
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI
from starlette.websockets import WebSocketDisconnect

from btfscan import dataset as dataset_module
from btfscan.api import routes_jobs
from btfscan.api.app import create_app
from btfscan.api.deps import scrub
from btfscan.api.logs import RedactKeys, redact
from btfscan.api.schemas import STRATEGY_NAMES
from btfscan.dataset import write_dataset
from btfscan.geometry import InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.rig.kinematics import Kinematics
from btfscan.sampling import STRATEGIES
from btfscan.service import transfer
from btfscan.store.archive import Archive
from tests.api.conftest import PLAN, Api, make_api

HUGE = "9223372036854775808"  # 2^63: past SQLite's and PostgreSQL's integers


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", f"/api/scans/{HUGE}"),
        ("GET", f"/api/jobs/{HUGE}"),
        ("GET", f"/api/scans/1/samples/{HUGE}/image.exr"),
        ("GET", f"/api/scans/1/samples/{HUGE}/thumbnail.png"),
        ("DELETE", f"/api/keys/{HUGE}"),
        ("GET", "/api/scans?offset=99999999999999999999"),
        ("POST", "/api/jobs/-1/pause"),
        ("POST", "/api/jobs/-1/cancel"),
        ("POST", "/api/jobs/0/resume"),
        ("GET", "/api/scans/1/samples/-1/image.exr"),
    ],
)
def test_an_integer_out_of_range_is_a_422_not_a_500(idle_api: Api, method: str, path: str) -> None:
    r = idle_api.client.request(method, path, headers=idle_api.auth("admin"))
    assert r.status_code == 422, r.text
    assert r.json()["field"] in ("scan_id", "job_id", "order", "key_id", "offset")


@pytest.mark.parametrize(
    ("query", "reason"),
    [
        ("job=99999999999999999999", "job.0: Input should be less than or equal to 2147483647"),
        ("job=0", "job.0: Input should be greater than or equal to 1"),
        ("job=abc", "job.0: Input should be a valid integer"),
        ("job=1.5", "job.0: Input should be a valid integer"),
        ("&".join(f"job={k}" for k in range(1, 102)), "job: List should have at most 100 items"),
        ("after=-1", "after: Input should be greater than or equal to 0"),
        ("auth=cookie", "auth: Input should be 'message'"),
    ],
)
def test_a_websocket_query_that_is_not_valid_is_closed_with_4400_and_the_reason(
    idle_api: Api, query: str, reason: str
) -> None:
    """Accepted, then closed with 4400 naming the parameter (not refused at the handshake, where a browser
    sees no reason), before the key is looked at."""
    url = f"/api/events?{query}&key={idle_api.keys['viewer']}"
    with pytest.raises(WebSocketDisconnect) as closed, idle_api.client.websocket_connect(url) as ws:
        ws.receive_json()
    assert closed.value.code == 4400
    assert closed.value.reason.startswith(reason), closed.value.reason


@pytest.mark.parametrize(
    ("query", "field"),
    [("since=0001-01-01T00:00:00%2B14:00", "since"), ("until=0.5", "until"), ("since=yesterday", "since")],
)
def test_a_date_that_is_not_one_is_a_422(idle_api: Api, query: str, field: str) -> None:
    r = idle_api.client.get(f"/api/scans?{query}", headers=idle_api.auth("viewer"))
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field


def test_dates_with_and_without_an_offset_filter_as_utc(idle_api: Api) -> None:
    viewer = idle_api.auth("viewer")
    for query in ("since=2000-01-01", "since=2000-01-01T00:00:00Z", "until=9999-12-31T10:00:00-05:00"):
        r = idle_api.client.get(f"/api/scans?{query}", headers=viewer)
        assert r.status_code == 200, (query, r.text)


@pytest.fixture
def spa_api(db_url: str, tmp_path: Path) -> Iterator[Api]:
    dist = tmp_path / "dist"
    (dist / "assets").mkdir(parents=True)
    (dist / "index.html").write_text("<!doctype html><title>btfscan</title>", encoding="utf-8")
    (dist / "favicon.svg").write_text("<svg/>", encoding="utf-8")
    yield from make_api(db_url, tmp_path, workers=False, static=dist)


def test_the_dashboard_serves_its_page_and_files_and_404_for_anything_else(spa_api: Api) -> None:
    c = spa_api.client
    assert c.get("/").status_code == 200
    assert "btfscan" in c.get("/index.html").text
    assert c.get("/favicon.svg").text == "<svg/>"
    for path in ("/%00", "/" + "a" * 5000, "/no/such/page", "/../etc/passwd", "/api/nothing", "/a%00b/c"):
        r = c.get(path)
        assert r.status_code == 404, (path, r.status_code)
        assert r.json()["detail"].startswith("no ")


def test_the_build_is_served_precompressed_with_cache_headers(spa_api: Api, tmp_path: Path) -> None:
    assets = tmp_path / "dist" / "assets"
    script = b"console.log('btfscan');" * 200
    (assets / "index-abc123.js").write_bytes(script)
    (assets / "index-abc123.js.gz").write_bytes(gzip.compress(script))
    (assets / "index-abc123.js.br").write_bytes(b"brotli bytes stand in here")  # served as they are
    (assets / "plain-1.css").write_bytes(b"body{}")
    c = spa_api.client

    def get(path: str, accept: str) -> Any:
        return c.get(path, headers={"Accept-Encoding": accept})

    br = get("/assets/index-abc123.js", "gzip, deflate, br")
    assert br.headers["content-encoding"] == "br"
    assert br.headers["cache-control"] == "public, max-age=31536000, immutable"
    assert br.headers["content-type"].startswith("text/javascript")
    assert br.headers["vary"] == "Accept-Encoding"
    gz = get("/assets/index-abc123.js", "gzip;q=1.0, br;q=0")  # brotli refused
    assert gz.headers["content-encoding"] == "gzip"
    assert gz.content == script  # the client undid the gzip: the bytes are the build's
    plain = get("/assets/index-abc123.js", "identity")
    assert "content-encoding" not in plain.headers
    assert plain.content == script
    assert "content-encoding" not in get("/assets/plain-1.css", "br").headers  # nothing precompressed: as is
    page = get("/", "br")
    assert page.headers["cache-control"] == "no-cache"  # a new build is seen on the next load
    assert get("/assets/%2e%2e/index.html", "br").status_code == 404  # not out of assets/
    assert get("/assets/nothing.js", "br").status_code == 404


def _dataset_zip(tmp_path: Path, extra: dict[str, bytes] | None = None, method: int = zipfile.ZIP_STORED) -> bytes:
    path = InPlanePath(-2, 2, 1, -10)
    images = [np.full((4, 4, 3), 0.1 * (i + 1), np.float32) for i in range(5)]
    root = tmp_path / "ds"
    write_dataset(root, "green-resin", [(*path.directions(t), images[i]) for i, t in enumerate(range(-2, 3))], path)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", method) as z:
        for file in sorted(root.rglob("*")):
            if file.is_file():
                z.write(file, f"ds/{file.relative_to(root)}")
        for name, data in (extra or {}).items():
            z.writestr(f"ds/{name}", data)
    return out.getvalue()


def test_a_dataset_zips_pixels_are_counted_from_the_headers_before_any_image_is_read(
    idle_api: Api, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = _dataset_zip(tmp_path)  # five 4 x 4 px images
    monkeypatch.setattr(dataset_module, "MAX_PIXELS", 70)  # four fit
    monkeypatch.setattr(transfer, "mean_luminance", lambda _: pytest.fail("an image was decoded"))
    r = _upload(idle_api, data)
    assert (r.status_code, r.json()["field"]) == (422, "file")
    assert "images/00004.exr: the images so far hold more than 70 pixels in all" in r.json()["detail"]
    monkeypatch.setattr(dataset_module, "MAX_IMAGE_PIXELS", 15)
    assert "images/00000.exr: 4 x 4 px, more than 15 pixels in one image" in _upload(idle_api, data).json()["detail"]
    assert idle_api.client.get("/api/scans", headers=idle_api.auth("viewer")).json()["total"] == 0


def _upload(api: Api, data: bytes, **form: str) -> Any:
    return api.client.post(
        "/api/scans/import",
        files={"file": ("scan.zip", data, "application/zip")},
        data=form,
        headers=api.auth("operator"),
    )


def _corrupt_member(data: bytes, member: str) -> bytes:
    """`data` with one byte of `member`'s stored bytes changed (its CRC then fails)."""
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        info = z.getinfo(member)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    raw = bytearray(data)
    raw[start + info.compress_size // 2] ^= 0xFF
    return bytes(raw)


def _header_field(data: bytes, member: str, local: int, central: int, fmt: str, value: int) -> bytes:
    """`data` with one field of `member`'s headers (at these offsets in its local and central header) set."""
    raw = bytearray(data)
    name = member.encode()
    at = raw.index(b"PK\x03\x04")
    while raw[at + 30 : at + 30 + len(name)] != name:
        at = raw.index(b"PK\x03\x04", at + 4)
    struct.pack_into(fmt, raw, at + local, value)
    at = raw.index(b"PK\x01\x02")
    while raw[at + 46 : at + 46 + len(name)] != name:
        at = raw.index(b"PK\x01\x02", at + 4)
    struct.pack_into(fmt, raw, at + central, value)
    return bytes(raw)


def _false_size(data: bytes, member: str, size: int) -> bytes:
    """`data` with `member`'s uncompressed size in both its headers replaced by `size`."""
    return _header_field(data, member, 22, 24, "<I", size)


def test_a_zip_with_a_corrupt_member_is_a_422_naming_it(api: Api, tmp_path: Path) -> None:
    good = _dataset_zip(tmp_path)
    r = _upload(api, _corrupt_member(good, "ds/images/00002.exr"))
    assert r.status_code == 422, r.text
    assert "ds/images/00002.exr" in r.json()["detail"]
    r = _upload(api, _false_size(good, "ds/images/00001.exr", 100))
    assert r.status_code == 422, r.text
    assert "ds/images/00001.exr" in r.json()["detail"]
    assert api.client.get("/api/scans", headers=api.auth("viewer")).json()["total"] == 0  # nothing half-stored


@pytest.mark.parametrize(
    ("offsets", "value", "says"),
    [
        ((8, 10), 99, "uses a compression this server cannot read"),  # the method field: 99 is AES
        ((6, 8), 1, "is encrypted"),  # the flags' encryption bit
    ],
)
def test_a_member_zipfile_cannot_read_is_a_422_naming_it(
    api: Api, tmp_path: Path, offsets: tuple[int, int], value: int, says: str
) -> None:
    data = _header_field(_dataset_zip(tmp_path), "ds/images/00003.exr", *offsets, "<H", value)
    r = _upload(api, data)
    assert r.status_code == 422, r.text
    assert "ds/images/00003.exr" in r.json()["detail"]
    assert says in r.json()["detail"]
    assert api.client.get("/api/scans", headers=api.auth("viewer")).json()["total"] == 0


def test_a_zip_bomb_is_refused_before_it_is_unpacked(api: Api, tmp_path: Path) -> None:
    bomb = _dataset_zip(tmp_path, {"padding.bin": bytes(200 << 20)}, zipfile.ZIP_DEFLATED)
    assert len(bomb) < 1 << 20
    r = _upload(api, bomb)
    assert r.status_code == 422, r.text
    assert "padding.bin" in r.json()["detail"]
    assert "more than 100 times" in r.json()["detail"]
    incoming = Path(api.settings.archive) / "incoming"
    assert sum(f.stat().st_size for f in incoming.rglob("*") if f.is_file()) == 0


def test_an_upload_over_the_limit_is_refused_by_its_declared_length(db_url: str, tmp_path: Path) -> None:
    for api in make_api(db_url, tmp_path, workers=False, max_upload_mb=1):
        r = _upload(api, bytes(3 << 20))
        assert r.status_code == 413
        assert "limit of 1 MB" in r.json()["detail"]
        assert "413" in json.dumps(api.client.get("/openapi.json").json()["paths"]["/api/scans/import"]["post"])


def test_an_import_keeps_only_what_the_format_defines(api: Api, tmp_path: Path) -> None:
    forged = json.dumps({"scan_id": 1, "material": "x", "scores": "not a list", "created_at": "now"}).encode()
    files = {"evaluation.json": forged, "reconstruction.json": forged, "notes.txt": b"hello"}
    r = _upload(api, _dataset_zip(tmp_path, files))
    assert r.status_code == 201, r.text
    scan = r.json()
    assert scan["evaluated"] is False
    assert scan["reconstructed"] is False
    assert api.client.get(f"/api/scans/{scan['id']}/evaluation", headers=api.auth("viewer")).status_code == 404
    assert api.client.get(f"/api/scans/{scan['id']}/reconstruction", headers=api.auth("viewer")).status_code == 404
    folder = Path(api.settings.archive) / "scans" / f"{scan['id']:06d}"
    assert sorted(p.name for p in folder.iterdir()) == ["images", "manifest.json"]


def test_an_import_naming_an_archive_temporary_file_is_refused(api: Api, tmp_path: Path) -> None:
    data = _dataset_zip(tmp_path)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        files = {i.filename: z.read(i) for i in z.infolist()}
    manifest = json.loads(files["ds/manifest.json"])
    manifest["samples"][0]["image"] = "images/.trap.exr.tmp"
    files["ds/manifest.json"] = json.dumps(manifest).encode()
    files["ds/images/.trap.exr.tmp"] = files["ds/images/00000.exr"]
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        for name, content in files.items():
            z.writestr(name, content)
    r = _upload(api, out.getvalue())
    assert r.status_code == 422, r.text
    assert "images/.trap.exr.tmp" in r.json()["detail"]


def test_reconciliation_quarantines_an_unfinished_write_and_deletes_nothing(api: Api, tmp_path: Path) -> None:
    scan = _upload(api, _dataset_zip(tmp_path)).json()
    folder = Path(api.settings.archive) / "scans" / f"{scan['id']:06d}"
    (folder / "images" / ".00009.exr.tmp").write_bytes(b"half an image")
    from sqlalchemy.orm import Session

    from btfscan.store.db import make_engine

    engine = make_engine(api.settings.database_url)
    with Session(engine) as s:
        report = Archive(api.settings.archive).reconcile(s)
    engine.dispose()
    assert (folder / "orphans" / ".00009.exr.tmp").read_bytes() == b"half an image"
    assert "images/.00009.exr.tmp" in str(report)


def test_a_key_counts_only_under_its_documented_name(idle_api: Api) -> None:
    key = idle_api.keys["admin"]
    for name in ("%6Bey", "k%65y", "KEY"):
        r = idle_api.client.get(f"/api/me?{name}={key}")
        assert r.status_code == 200
        assert r.json()["role"] is None, name  # anonymous: the key under another name is not the key
    assert idle_api.client.get(f"/api/me?key={key}").json()["role"] == "admin"


def test_keys_are_redacted_from_log_lines_by_their_decoded_name() -> None:
    key = "btf_abcdef0123456789"
    for line in (f"GET /api/me?%6Bey={key} HTTP/1.1", f"GET /x?a=1&k%65y={key}", f"/ws?KEY={key}&job=3"):
        assert key not in redact(line)
        assert "***" in redact(line)
    assert redact("GET /api/scans?q=monkey&keyword=x") == "GET /api/scans?q=monkey&keyword=x"
    record = logging.LogRecord(
        "uvicorn.access", logging.INFO, "", 0, '%s - "%s %s"', ("1.2.3.4", "GET", f"/?%6bey={key}"), None
    )
    RedactKeys().filter(record)
    assert key not in record.getMessage()


def test_a_plan_too_fine_to_check_is_refused_at_once(idle_api: Api) -> None:
    body = {"rig": "sim", "material": "m", "n": 10, "plan": {**PLAN, "resolution": 1e-300}}
    r = idle_api.client.post("/api/jobs/estimate", json=body, headers=idle_api.auth("viewer"))
    assert r.status_code == 422
    assert r.json()["field"] == "plan.resolution"
    body["plan"] = {**PLAN, "start": -80, "stop": 80, "resolution": 0.004}
    r = idle_api.client.post("/api/jobs/estimate", json=body, headers=idle_api.auth("viewer"))
    assert r.status_code == 422
    assert "at most 10,000 points; this one has 40,001" in r.json()["detail"]
    assert len(r.json()["detail"]) < 400  # the plan is named, not repeated back


@pytest.mark.parametrize("material", ["random:null", "random:-4", "random:1.5", "random:", "random:99999999999999"])
def test_a_family_name_that_is_none_of_the_family_is_refused(idle_api: Api, material: str) -> None:
    body = {"rig": "sim", "material": material, "n": 10, "plan": PLAN}
    for path in ("/api/jobs/estimate", "/api/jobs"):
        r = idle_api.client.post(path, json=body, headers=idle_api.auth("operator"))
        assert r.status_code == 422, r.text
        assert r.json()["field"] == "material"
        assert "random:SEED" in r.json()["detail"]
    assert idle_api.client.get("/api/jobs", headers=idle_api.auth("viewer")).json() == []


@pytest.mark.parametrize("body", [b'"\xc9', b"\xff\xfe\x00", b'{"rig": "\xe9"}'])
def test_a_body_that_is_no_text_is_refused_alike_by_submit_and_estimate(idle_api: Api, body: bytes) -> None:
    headers = {**idle_api.auth("viewer"), "Content-Type": "application/json"}  # the fuzzer found the first
    for path in ("/api/jobs/estimate", "/api/jobs"):
        r = idle_api.client.post(path, content=body, headers={**headers, **idle_api.auth("operator")})
        assert r.status_code == 400, (path, r.text)  # both answer as FastAPI does (never a 500)
        assert r.json()["detail"] == "There was an error parsing the body"


def test_a_refused_value_is_never_echoed_back_in_bulk(idle_api: Api) -> None:
    tags = [str(k) for k in range(200_000)]  # about 1.3 MB of request
    body = {"rig": "sim", "material": "m", "n": 10, "plan": PLAN, "tags": tags}
    r = idle_api.client.post("/api/jobs/estimate", json=body, headers=idle_api.auth("viewer"))
    assert r.status_code == 422
    assert r.json()["field"] == "tags"
    assert "(got a list of 200,000 items)" in r.json()["detail"]
    assert len(r.content) < 400
    body = {"rig": "sim", "material": "m" * 150_000, "n": 10, "plan": PLAN}
    r = idle_api.client.post("/api/jobs/estimate", json=body, headers=idle_api.auth("viewer"))
    assert r.status_code == 422
    assert r.json()["field"] == "material"
    assert "150,002 characters" in r.json()["detail"]
    assert len(r.content) < 400
    body = {"rig": "sim", "material": "m", "n": 10, "plan": PLAN, "x" * 100_000: 1}
    r = idle_api.client.post("/api/jobs/estimate", json=body, headers=idle_api.auth("viewer"))
    assert r.status_code == 422
    assert len(r.content) < 400


def test_a_long_plan_is_checked_in_the_work_process_as_it_would_be_here(
    idle_api: Api, monkeypatch: pytest.MonkeyPatch
) -> None:
    pairs = list(HemispherePlan.of("ubo81", "ubo81").on_rig(Kinematics()).pairs)[:3000]
    directions = [
        {"light": {"theta": a.theta, "phi": a.phi}, "view": {"theta": b.theta, "phi": b.phi}} for a, b in pairs
    ]
    long = {"rig": "sim", "material": "m", "n": 30, "plan": {"kind": "directions", "directions": directions}}
    wrong = json.loads(json.dumps(long))
    wrong["plan"]["directions"][2500]["view"]["theta"] = 95
    viewer = idle_api.auth("viewer")
    assert len(json.dumps(long)) > routes_jobs.INLINE_BYTES
    offloaded = [idle_api.client.post("/api/jobs/estimate", json=b, headers=viewer) for b in (long, wrong)]
    monkeypatch.setattr(routes_jobs, "INLINE_BYTES", 1 << 30)  # the same requests checked on a request thread
    here = [idle_api.client.post("/api/jobs/estimate", json=b, headers=viewer) for b in (long, wrong)]
    assert [r.status_code for r in offloaded] == [200, 422]
    assert [r.json() for r in offloaded] == [r.json() for r in here]
    assert offloaded[0].json()["points"] == 3000
    assert offloaded[1].json()["field"] == "plan.directions.2500.view.theta"
    monkeypatch.undo()
    offload = idle_api.client.app.state.btfscan.offload  # type: ignore[attr-defined]
    monkeypatch.setitem(offload.limits, "estimate", 0)  # as if four long plans were being checked
    busy = idle_api.client.post("/api/jobs/estimate", json=long, headers=viewer)
    assert (busy.status_code, busy.headers["retry-after"]) == (503, "2")
    assert "estimating 0 long plans already" in busy.json()["detail"]
    short = {"rig": "sim", "material": "m", "n": 10, "plan": PLAN}
    assert idle_api.client.post("/api/jobs/estimate", json=short, headers=viewer).status_code == 200  # not waiting


def _zip_of(members: list[tuple[str, bytes]]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns of a duplicate name: that is the point
        for name, data in members:
            z.writestr(name, data)
    return out.getvalue()


@pytest.mark.parametrize(
    ("members", "said"),
    [
        ([("ds/" + "a" * 300 + ".exr", b"x")], ": a part of 304 bytes; at most 255"),
        ([("ds/" + "a/" * 5000 + "x", b"x")], "(10,004 characters): a name of at most 1,024 characters"),
        ([("ds/" + "a/" * 100 + "x", b"x")], ": 101 folders deep; at most 32"),
        ([("ds/x", b"x"), ("ds/x/y", b"y")], "'ds/x' is a file, and other members are inside it as a folder"),
        ([("ds/x/y", b"y"), ("ds/x", b"x")], "'ds/x' is in it twice, or as a file and a folder"),
        ([("ds/manifest.json", b"{}"), ("ds/manifest.json", b"{}")], "'ds/manifest.json' is in it twice"),
        (
            [(f"bonn/tl{k % 90:03d} pl{k:03d} tv{k % 80:03d} pv{k:03d}.jpg", b"x") for k in range(150)],
            "150 light and 150 view directions make a plan of 22,500 pairs; at most 10,000",
        ),
    ],
    ids=["long-part", "5000-deep", "deep", "file-then-folder", "folder-then-file", "twice", "bonn-plan"],
)
def test_an_import_with_names_no_file_system_takes_is_a_422_naming_the_entry(
    api: Api, members: list[tuple[str, bytes]], said: str
) -> None:
    r = _upload(api, _zip_of(members))
    assert r.status_code == 422, r.text
    assert said in r.json()["detail"], r.json()["detail"]
    assert api.client.get("/api/scans", headers=api.auth("viewer")).json()["total"] == 0


def test_a_manifest_image_name_no_file_system_takes_is_a_422_naming_the_sample(api: Api, tmp_path: Path) -> None:
    data = _dataset_zip(tmp_path)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        members = [(n, z.read(n)) for n in z.namelist()]
    manifest = json.loads(dict(members)["ds/manifest.json"])
    manifest["samples"][2]["image"] = "images/" + "b" * 300 + ".exr"
    members = [(n, json.dumps(manifest).encode() if n == "ds/manifest.json" else d) for n, d in members]
    r = _upload(api, _zip_of(members))
    assert r.status_code == 422, r.text  # was a 500 (OSError: File name too long)
    assert "the manifest's sample 2: image 'images/bbbb" in r.json()["detail"]


def test_an_error_names_no_object_address_and_no_folder_of_the_server(api: Api) -> None:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:  # a Bonn zip whose images are not images
        for tl, tv in ((0, 0), (0, 15), (15, 0), (15, 15)):
            z.writestr(f"bonn/tl{tl:03d} pl000 tv{tv:03d} pv000.jpg", b"not a picture")
    r = _upload(api, out.getvalue())
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert "not a readable JPEG image" in detail
    assert "0x" not in detail  # was: cannot identify image file <_io.BytesIO object at 0x7f65643dddf0>
    assert "tmp" not in detail


def test_messages_are_scrubbed_of_the_servers_folders_and_addresses(tmp_path: Path) -> None:
    root = str(tmp_path / "archive")
    temp = tempfile.gettempdir()
    cases = {
        f"{root}/scans/000109/0001.exr: not readable": "scans/000109/0001.exr: not readable",
        f"{root}/incoming/tmpab_cd12z/dataset/manifest.json: bad": "manifest.json: bad",
        f"{root}/incoming/lab-pc~4711~889~ab_cd12z/bonn/x.jpg: bad": "x.jpg: bad",  # a scratch folder's
        f"writing {root}/exports/lab-pc~4711~889~k3j4h5l6.zip failed": "writing the export's temporary zip failed",
        "cannot identify image file <_io.BytesIO object at 0x7f65643dddf0>": "cannot identify image file <BytesIO>",
        f"writing {temp}/tmpk3j4h5l6.zip failed": "writing tmpk3j4h5l6.zip failed",
        f"{temp}/elsewhere/partial.zip is gone": "partial.zip is gone",
        "scan 4 has no image 2": "scan 4 has no image 2",
    }
    for raw, shown in cases.items():
        assert scrub(raw, (root,)) == shown, raw


def test_method_and_auth_errors_carry_their_headers(idle_api: Api) -> None:
    r = idle_api.client.post("/api/health")
    assert r.status_code == 405
    assert r.headers["allow"] == "GET"
    r = idle_api.client.get("/api/jobs", headers={"Authorization": "Bearer not-a-key"})
    assert r.status_code == 401
    assert r.headers["www-authenticate"].startswith("Bearer")
    r = idle_api.client.get("/api/jobs")
    assert r.status_code == 401
    assert r.headers["www-authenticate"].startswith("Bearer")


def test_the_served_schema_says_what_is_open_and_names_the_known_sets(idle_api: Api) -> None:
    schema = idle_api.client.get("/openapi.json").json()
    assert {} in schema["paths"]["/api/me"]["get"]["security"]
    assert {} not in schema["paths"]["/api/jobs"]["get"]["security"]  # anonymous reading is off here
    job_in = schema["components"]["schemas"]["JobIn"]["properties"]
    assert job_in["rig"]["enum"] == ["sim"]
    assert job_in["strategy"]["enum"] == sorted(STRATEGIES)
    rig_param = next(p for p in schema["paths"]["/api/rigs/{name}"]["get"]["parameters"] if p["name"] == "name")
    assert rig_param["schema"]["enum"] == ["sim"]
    assert set(STRATEGY_NAMES) == set(STRATEGIES)


def test_reads_are_open_in_the_schema_when_they_are_on_the_server(db_url: str, tmp_path: Path) -> None:
    for api in make_api(db_url, tmp_path, workers=False, anonymous_read=True):
        schema = api.client.get("/openapi.json").json()
        assert {} in schema["paths"]["/api/jobs"]["get"]["security"]
        assert {} not in schema["paths"]["/api/jobs"]["post"]["security"]
        # every operation says who may call it, and every read is marked open, those with path parameters too
        # (`{scan_id:id}` in the route is `{scan_id}` in the schema: they were left marked as needing a key)
        operations = [(m, path, op) for path, ops in schema["paths"].items() for m, op in ops.items()]
        assert {(m, path) for m, path, op in operations if "x-role" not in op} == {
            ("get", "/api/health"),
            ("get", "/api/me"),
            ("post", "/api/session"),  # any valid key
            ("delete", "/api/session"),  # none
        }
        for method, path, op in operations:
            if op.get("x-role") == "viewer":
                assert {} in op["security"], f"{method} {path} reads anonymously but is marked as needing a key"
            elif "x-role" in op:
                assert {} not in op["security"], f"{method} {path}"
        assert schema["paths"]["/api/scans/{scan_id}"]["get"]["x-role"] == "viewer"
        assert api.client.get("/api/scans/1").status_code == 404  # anonymous: answered, as the schema says
        assert schema["paths"]["/api/keys"]["get"]["x-role"] == "admin"


# -- a real server: keep-alive and streaming need a socket ---------------------------------------------------


class LiveServer:
    def __init__(self, app: FastAPI) -> None:
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> int:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the test server did not start")
            time.sleep(0.02)
        return int(self.server.servers[0].sockets[0].getsockname()[1])

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(20)


@pytest.fixture
def live(idle_api: Api) -> Iterator[tuple[int, Api]]:
    app = create_app(idle_api.settings.model_copy(update={"max_upload_mb": 1}))

    @app.get("/api/test-boom", include_in_schema=False)
    def boom() -> None:
        raise RuntimeError("a bug in a route")

    with LiveServer(app) as port:
        yield port, idle_api


def test_after_a_500_the_same_keep_alive_connection_still_works(live: tuple[int, Api]) -> None:
    port, _ = live
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", "/api/test-boom")
    r = conn.getresponse()
    body = json.loads(r.read())
    assert r.status == 500
    assert body["detail"].startswith("internal error (RuntimeError)")
    conn.request("GET", "/api/health")  # the same connection, as a pooled client reuses it
    r = conn.getresponse()
    assert r.status == 200
    assert json.loads(r.read())["status"] == "ok"
    conn.close()


def test_a_streamed_upload_is_refused_as_soon_as_it_passes_the_limit(live: tuple[int, Api]) -> None:
    port, api = live
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    head = (
        "POST /api/scans/import HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n"
        f"Authorization: Bearer {api.keys['operator']}\r\n"
        "Content-Type: multipart/form-data; boundary=b\r\n\r\n"
    )
    part = 'Content-Disposition: form-data; name="file"; filename="a.zip"\r\nContent-Type: application/zip\r\n\r\n'
    preamble = f"--b\r\n{part}".encode()
    sock.sendall(head.encode() + b"%x\r\n%s\r\n" % (len(preamble), preamble))
    chunk = b"x" * (64 << 10)
    sent, total, answer = 0, 64 << 20, b""
    sock.setblocking(False)
    while sent < total and not answer:
        try:
            sock.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
            sent += len(chunk)
        except (BlockingIOError, BrokenPipeError, ConnectionResetError):
            time.sleep(0.01)
        try:
            answer = sock.recv(4096)
        except BlockingIOError:
            pass
        except ConnectionResetError:
            break
    sock.close()
    assert b" 413 " in answer.split(b"\r\n", 1)[0]
    assert sent < 8 << 20  # refused once past 1 MB, long before the 64 MB were sent


def test_a_nul_character_is_a_422_on_either_database(api: Api, tmp_path: Path) -> None:
    """PostgreSQL cannot store or compare a NUL in text: every way one can come in is refused by name."""
    admin, viewer = api.auth("admin"), api.auth("viewer")
    r = api.submit(material="a\x00b")
    assert (r.status_code, r.json()["field"]) == (422, "material")
    r = api.client.post("/api/keys", json={"name": "k\x00", "role": "viewer"}, headers=admin)
    assert (r.status_code, r.json()["field"]) == (422, "name")
    for path in ("/api/scans?q=a%00b", "/api/scans?material=%00", "/api/rigs/s%00m", "/api/jobs?rig=%00"):
        r = api.client.get(path, headers=viewer)
        assert r.status_code == 422, path
        assert "NUL" in r.json()["detail"]
    r = _upload(api, _dataset_zip(tmp_path), material="x\x00")
    assert (r.status_code, r.json()["field"]) == (422, "material")
    assert api.client.get("/api/scans?q=%2500", headers=viewer).status_code == 200  # the text "%00" is fine
