"""A scan submitted by REST runs to completion on the simulated rig and is in the archive with n EXRs whose
checksums match; its images, thumbnails, cylinder and zip come back; the zip imports as a new scan."""

from __future__ import annotations

import hashlib
import io
import json
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from sqlalchemy import update
from sqlalchemy.orm import Session

from btfscan.exr import read_exr
from btfscan.geometry import InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance, white_point
from btfscan.simulation import simulate_scan
from btfscan.store.archive import sha256_file
from btfscan.store.db import make_engine
from btfscan.store.models import Sample
from btfscan.ubo import export_ubo
from tests.api.conftest import Api, make_api


def test_a_submitted_scan_runs_to_the_archive(api: Api) -> None:
    r = api.submit(tags=["demo", "resin"], notes="first light")
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["state"] in ("queued", "running")
    assert job["operator"] == "operator-key"
    assert job["eta_s"] > 0
    done = api.wait(job["id"], "completed")
    assert done["done"] == 6
    assert done["eta_s"] is None

    viewer = api.auth("viewer")
    scan = api.client.get(f"/api/scans/{done['scan_id']}", headers=viewer).json()
    assert scan["samples"] == 6
    assert scan["status"] == "completed"
    assert scan["tags"] == ["demo", "resin"]
    samples = api.client.get(f"/api/scans/{scan['id']}/samples", headers=viewer).json()
    assert [s["order"] for s in samples] == list(range(6))
    assert len({s["t"] for s in samples}) == 6
    # a page watching the scan asks for the new ones only; JSON comes compressed, images as they are
    listed = f"/api/scans/{scan['id']}/samples"
    assert api.client.get(f"{listed}?after=3", headers=viewer).json() == samples[4:]
    assert api.client.get(f"{listed}?after=-1", headers=viewer).json() == samples
    assert api.client.get(f"{listed}?after=5", headers=viewer).json() == []
    refused = api.client.get(f"{listed}?after=-2", headers=viewer)
    assert (refused.status_code, refused.json()["field"]) == (422, "after")
    gzip = {**viewer, "Accept-Encoding": "gzip"}
    packed = api.client.get(listed, headers=gzip)
    assert packed.headers["content-encoding"] == "gzip"
    assert packed.json() == samples  # unpacked by the client
    png = api.client.get(f"{listed}/0/thumbnail.png", headers=gzip)
    assert "content-encoding" not in png.headers
    folder = Path(api.settings.archive) / f"scans/{scan['id']:06d}"
    for s in samples:
        assert sha256_file(folder / s["image"]) == s["sha256"]
        exr = api.client.get(f"/api/scans/{scan['id']}/samples/{s['order']}/image.exr", headers=viewer)
        assert exr.status_code == 200
        assert hashlib.sha256(exr.content).hexdigest() == s["sha256"]

    thumb = api.client.get(f"/api/scans/{scan['id']}/samples/0/thumbnail.png?size=16", headers=viewer)
    assert thumb.headers["content-type"] == "image/png"
    assert Image.open(io.BytesIO(thumb.content)).size == (16, 16)

    # one shared exposure: the largest of the samples' own white points, so every thumbnail is on one scale
    own = [white_point(luminance(read_exr(folder / s["image"]))) for s in samples]
    shared = api.client.get(f"/api/scans/{scan['id']}/exposure", headers=viewer).json()
    assert shared == {"white": pytest.approx(max(own), rel=1e-6), "samples": 6}
    dimmest = int(np.argmin(own))

    def shown(**query: object) -> float:
        q = "&".join(f"{k}={v}" for k, v in {"size": 16, **query}.items())
        r = api.client.get(f"/api/scans/{scan['id']}/samples/{dimmest}/thumbnail.png?{q}", headers=viewer)
        assert r.status_code == 200, r.text
        return float(np.asarray(Image.open(io.BytesIO(r.content))).mean())

    alone, together = shown(), shown(white="scan")
    assert together < alone  # the dimmest sample looks dim beside the brightest, as it is
    assert shown(white=max(own)) == together
    assert shown(white="scan", stops=2) > together
    bad = api.client.get(f"/api/scans/{scan['id']}/samples/0/thumbnail.png?white=bright", headers=viewer)
    assert bad.status_code == 422
    assert bad.json()["field"] == "white"
    assert (
        api.client.get(f"/api/scans/{scan['id']}/samples/0/thumbnail.png?white=-1", headers=viewer).status_code == 422
    )

    png = api.client.get(f"/api/scans/{scan['id']}/cylinder.png?width=64", headers=viewer)
    assert png.status_code == 200
    picture = Image.open(io.BytesIO(png.content))
    assert picture.size == (64, 32)
    assert np.asarray(picture).std() > 0  # an image, not a blank

    exr = api.client.get(f"/api/scans/{scan['id']}/cylinder.exr?width=64", headers=viewer)
    assert exr.status_code == 200
    path = Path(api.settings.archive) / "c.exr"
    path.write_bytes(exr.content)
    assert read_exr(path).shape == (32, 64, 3)

    export = api.client.get(f"/api/scans/{scan['id']}/export.zip", headers=viewer)
    assert export.status_code == 200
    with zipfile.ZipFile(io.BytesIO(export.content)) as z:
        names = z.namelist()
        manifest = json.loads(z.read(f"scan{scan['id']:06d}/manifest.json"))
    assert len([n for n in names if n.endswith(".exr")]) == 6
    assert manifest["material"] == "green-resin"
    assert len(manifest["samples"]) == 6

    imported = api.client.post(
        "/api/scans/import",
        files={"file": ("scan.zip", export.content, "application/zip")},
        data={"notes": "round trip"},
        headers=api.auth("operator"),
    )
    assert imported.status_code == 201, imported.text
    copy = imported.json()
    assert copy["status"] == "imported"
    assert copy["samples"] == 6
    assert copy["notes"] == "round trip"
    again = api.client.get(f"/api/scans/{copy['id']}/samples", headers=viewer).json()
    assert [s["sha256"] for s in again] == [s["sha256"] for s in samples]


def test_the_archive_lists_filters_searches_and_pages(api: Api) -> None:
    ids = []
    for material, tags in (("green-resin", ["a"]), ("steel", ["b"]), ("green-resin", ["b", "glossy"])):
        job = api.submit(material=material, tags=tags, n=2).json()
        ids.append(api.wait(job["id"], "completed")["scan_id"])
    viewer = api.auth("viewer")

    def listed(query: str) -> list[int]:
        r = api.client.get(f"/api/scans?{query}", headers=viewer)
        assert r.status_code == 200, r.text
        return [s["id"] for s in r.json()["items"]]

    assert listed("") == ids[::-1]
    assert listed("sort=created_at") == ids
    assert listed("material=green-resin") == [ids[2], ids[0]]
    assert listed("material=RESIN") == [ids[2], ids[0]]  # part of the name, any case
    assert listed("material=%25") == []  # a LIKE wildcard is a character here
    assert listed("sort=material") == [ids[0], ids[2], ids[1]]
    assert listed("sort=-rig")[0] == ids[2]
    backwards = api.client.get("/api/scans?since=2026-02-01T00:00:00Z&until=2026-01-01T00:00:00Z", headers=viewer)
    assert backwards.status_code == 422
    assert backwards.json()["detail"].startswith("since (2026-02-01T00:00:00+00:00) is after until")
    assert listed("tag=b") == [ids[2], ids[1]]
    assert listed("q=GLOSS") == [ids[2]]
    assert listed("rig=sim&status=completed&limit=1&offset=1") == [ids[1]]
    assert listed("rig=SI") == ids[::-1]  # part of the rig's name, any case, as the material
    assert listed("rig=%25") == []
    assert listed("rig=other") == []
    page = api.client.get("/api/scans?limit=2", headers=viewer).json()
    assert (page["total"], page["limit"], len(page["items"])) == (3, 2, 2)
    assert listed("since=2999-01-01T00:00:00Z") == []
    bad = api.client.get("/api/scans?sort=size", headers=viewer)
    assert bad.status_code == 422
    assert bad.json()["field"] == "sort"


def test_bad_dataset_zips_are_refused_and_nothing_is_stored(api: Api) -> None:
    operator = api.auth("operator")

    def upload(data: bytes) -> tuple[int, str]:
        r = api.client.post("/api/scans/import", files={"file": ("x.zip", data, "application/zip")}, headers=operator)
        return r.status_code, r.json()["detail"]

    assert upload(b"not a zip") == (422, "file: 'x.zip' is not a zip archive")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        z.writestr("../evil.txt", "x")
    code, detail = upload(buffer.getvalue())
    assert code == 422
    assert "points outside the dataset" in detail
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        z.writestr("data/readme.txt", "no manifest")
    assert upload(buffer.getvalue())[1].startswith("file: the zip holds no manifest.json")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        z.writestr("d/manifest.json", json.dumps({"format": "btf-scan", "version": 1, "material": "x"}))
    code, detail = upload(buffer.getvalue())
    assert code == 422
    assert "samples" in detail
    assert api.client.get("/api/scans", headers=api.auth("viewer")).json()["total"] == 0
    assert (
        not any((Path(api.settings.archive) / "scans").glob("*"))
        if (Path(api.settings.archive) / "scans").exists()
        else True
    )


def test_a_plan_of_explicit_directions(api: Api) -> None:
    pairs = [((30, 0), (10, 0)), ((45, 90), (20, 270)), ((50, 0), (30, 180)), ((40, 45), (15, 135))]
    plan = {
        "kind": "directions",
        "directions": [{"light": {"theta": a, "phi": b}, "view": {"theta": c, "phi": d}} for (a, b), (c, d) in pairs],
    }
    job = api.submit(plan=plan, n=4).json()
    done = api.wait(job["id"], "completed")
    samples = api.client.get(f"/api/scans/{done['scan_id']}/samples", headers=api.auth("viewer")).json()
    got = sorted(((s["theta_l"], s["phi_l"]), (s["theta_v"], s["phi_v"])) for s in samples)
    assert got == sorted(pairs)
    assert sorted(s["t"] for s in samples) == [0, 1, 2, 3]
    cylinder = api.client.get(f"/api/scans/{done['scan_id']}/cylinder.png", headers=api.auth("viewer"))
    assert cylinder.status_code == 409
    assert "not on an in-plane path" in cylinder.json()["detail"]
    sphere = api.client.get(f"/api/scans/{done['scan_id']}/sphere.png", headers=api.auth("viewer"))
    assert sphere.status_code == 409
    assert "not a hemisphere scan" in sphere.json()["detail"]

    same = {
        "kind": "directions",
        "directions": [plan["directions"][0], {**plan["directions"][1], "light": {"theta": 20, "phi": 270}}],
    }
    r = api.submit(plan=same, n=2)
    assert r.status_code == 422
    assert r.json()["field"] == "plan.directions"  # named as the list gives it, not as a path's t
    view = plan["directions"][1]["view"]
    where = f"pair 2 (light theta 20, phi 270; view theta {view['theta']:g}, phi {view['phi']:g}) is unreachable on rig"
    assert where in r.json()["detail"]
    assert "t = " not in r.json()["detail"]
    # an in-plane path whose light offset takes the light below the horizon: refused for its light offset
    r = api.submit(plan={"kind": "in-plane", "start": -79, "stop": 79, "resolution": 1, "light_offset": -20})
    assert (r.status_code, r.json()["field"]) == (422, "plan.light_offset")
    assert "-20 puts the light below the horizon at the path's start (t = -79: light at -99)" in r.json()["detail"]
    r = api.submit(plan={"kind": "in-plane", "start": -95, "stop": 79, "resolution": 1, "light_offset": 10})
    assert (r.status_code, r.json()["field"]) == (422, "plan.start")
    low = {"kind": "directions", "directions": [{"light": {"theta": 95, "phi": 0}, "view": {"theta": 0, "phi": 0}}] * 2}
    r = api.submit(plan=low, n=2)
    assert (r.status_code, r.json()["field"]) == (422, "plan.directions.0.light.theta")


def test_a_hemisphere_scan(api: Api) -> None:
    rings = {"theta_step": 30.0, "theta_max": 60.0}  # 17 directions: 289 pairs, 17 with the light on the view
    plan = {"kind": "hemisphere", "lights": rings, "views": rings}
    body = {"rig": "sim", "plan": plan, "strategy": "adaptive", "n": 20, "material": "green-resin"}
    estimate = api.client.post("/api/jobs/estimate", json=body, headers=api.auth("viewer")).json()
    assert (estimate["points"], estimate["excluded_count"], len(estimate["excluded"])) == (272, 17, 17)
    first = estimate["excluded"][0]
    assert first["light"] == first["view"]
    assert "5 deg from the camera" in first["reason"]
    assert estimate["seconds"] > 0
    job = api.submit(plan=plan, n=20).json()
    assert job["plan"] == plan
    done = api.wait(job["id"], "completed")
    samples = api.client.get(f"/api/scans/{done['scan_id']}/samples", headers=api.auth("viewer")).json()
    pairs = {(s["theta_l"], s["phi_l"], s["theta_v"], s["phi_v"]) for s in samples}
    assert len(pairs) == 20
    assert all(s["theta_l"] in (0, 30, 60) and s["theta_v"] in (0, 30, 60) for s in samples)
    assert all((s["theta_l"], s["phi_l"]) != (s["theta_v"], s["phi_v"]) for s in samples)  # none left out is taken
    plan_out = api.client.get(f"/api/jobs/{job['id']}/plan", headers=api.auth("viewer")).json()
    assert (plan_out["plan"], plan_out["points"], len(plan_out["excluded"])) == (plan, 272, 17)

    viewer = api.auth("viewer")
    sphere = api.client.get(f"/api/scans/{done['scan_id']}/sphere.png?light=45,90&size=96", headers=viewer)
    assert (sphere.status_code, sphere.headers["content-type"]) == (200, "image/png")
    picture = np.asarray(Image.open(io.BytesIO(sphere.content)))
    assert picture.shape[:2] == (96, 96)
    assert picture[48, 48].any()  # the lit centre
    assert not picture[0, 0].any()  # outside the sphere
    exr = api.client.get(f"/api/scans/{done['scan_id']}/sphere.exr?light=0,0&size=32", headers=viewer)
    assert exr.status_code == 200
    offload = api.client.app.state.btfscan.offload  # type: ignore[attr-defined]
    renders = offload.limits["sphere"]
    offload.limits["sphere"] = 0  # as if as many renders as it takes at once were under way
    try:
        busy = api.client.get(f"/api/scans/{done['scan_id']}/sphere.png?light=20,40&size=64", headers=viewer)
        assert (busy.status_code, busy.headers["retry-after"]) == (503, "2")
        assert "rendering 0 sphere previews already" in busy.json()["detail"]
    finally:
        offload.limits["sphere"] = renders

    async def no_render(*_: object, **__: object) -> bytes:
        raise AssertionError("rendered again")

    offload.run = no_render
    try:
        again = api.client.get(f"/api/scans/{done['scan_id']}/sphere.png?light=45,90&size=96", headers=viewer)
        assert (again.status_code, again.content) == (200, sphere.content)  # made before: sent as it was
    finally:
        del offload.run
    bad = api.client.get(f"/api/scans/{done['scan_id']}/sphere.png?light=95,0", headers=viewer)
    assert (bad.status_code, bad.json()["field"]) == (422, "light")

    for bad, field in (
        ({**plan, "views": "ubo80"}, "plan.hemisphere.views"),
        ({**plan, "lights": {"theta_step": -1, "theta_max": 60}}, "plan.hemisphere.lights"),
        ({**plan, "views": {"theta_step": 10, "theta_max": 90}, "lights": "ubo81"}, "plan"),
    ):
        r = api.submit(plan=bad, n=2)
        assert r.status_code == 422, bad
        assert r.json()["field"].startswith(field), r.json()
    r = api.submit(plan=plan, n=273)
    assert (r.status_code, r.json()["field"]) == (422, "n")
    assert "between 1 and 272" in r.json()["detail"]


def test_a_bonn_database_zip_is_imported_and_exported_in_its_layout(api: Api, tmp_path: Path) -> None:
    dense = simulate_scan("random:3", tmp_path / "dense", 8, path=HemispherePlan.of("rings:30,60"))
    buffer = io.BytesIO()
    export_ubo(dense, buffer, "jpeg", folder="random3")
    op = api.auth("operator")
    files = {"file": ("random3.zip", buffer.getvalue(), "application/zip")}
    r = api.client.post("/api/scans/import", files=files, headers=op)
    assert r.status_code == 201, r.text
    scan = r.json()
    assert scan["material"] == "random3"
    assert scan["n"] == 289
    assert scan["plan"]["kind"] == "hemisphere"
    stored = api.client.get(f"/api/scans/{scan['id']}/samples", headers=op).json()
    assert {(s["theta_l"], s["phi_l"], s["theta_v"], s["phi_v"]) for s in stored} == {
        (s.light.theta, s.light.phi, s.view.theta, s.view.phi) for s in dense.samples
    }

    out = api.client.get(f"/api/scans/{scan['id']}/export?format=ubo2003", headers=op)
    assert out.status_code == 200
    with zipfile.ZipFile(io.BytesIO(out.content)) as z:
        names = z.namelist()
        assert f"scan{scan['id']:06d}/tl030 pl060 tv060 pv036.exr" in names
        assert len([n for n in names if n.endswith(".exr")]) == 289
    again = api.client.post(
        "/api/scans/import", files={"file": ("again.zip", out.content, "application/zip")}, headers=op
    )
    assert again.status_code == 201, again.text
    assert again.json()["n"] == 289
    second = again.json()["id"]
    dataset = api.client.get(f"/api/scans/{scan['id']}/export?format=dataset", headers=op)
    assert dataset.status_code == 200
    with zipfile.ZipFile(io.BytesIO(dataset.content)) as z:
        source = json.loads(z.read(next(n for n in z.namelist() if n.endswith("manifest.json"))))["source"]
    assert source["format"] == "ubo2003"  # what the imported images were, kept with the scan
    assert source["file"] == "random3.zip"
    assert source["images"].startswith("8-bit sRGB JPEG, linearised on import (IEC 61966-2-1), times ")
    folder = api.client.app.state.btfscan.archive.resolve(f"scans/{scan['id']:06d}")  # type: ignore[attr-defined]
    assert json.loads((folder / "manifest.json").read_text())["source"] == source
    moved = api.client.post(
        "/api/scans/import", files={"file": ("moved.zip", dataset.content, "application/zip")}, headers=op
    )
    assert moved.status_code == 201, moved.text
    back = api.client.get(f"/api/scans/{moved.json()['id']}/export?format=dataset", headers=op)
    with zipfile.ZipFile(io.BytesIO(back.content)) as z:
        assert json.loads(z.read(next(n for n in z.namelist() if n.endswith("manifest.json"))))["source"] == source

    broken = io.BytesIO()
    with zipfile.ZipFile(broken, "w") as z:
        z.writestr("m/tl000 pl000 tv000 pv000.jpg", b"not a jpeg")
        z.writestr("m/tl000 pl000 tv000 pv000 copy.jpg", b"")
    r = api.client.post(
        "/api/scans/import", files={"file": ("m.zip", broken.getvalue(), "application/zip")}, headers=op
    )
    assert (r.status_code, r.json()["field"]) == (422, "file")
    assert "'m/tl000 pl000 tv000 pv000 copy.jpg': an image not named" in r.json()["detail"]
    listed = api.client.get("/api/scans", headers=op).json()
    assert listed["total"] == 3  # nothing of the refused zip was stored
    bad = api.client.get(f"/api/scans/{scan['id']}/export?format=bonn", headers=op)
    assert bad.status_code == 422

    started = api.client.post(f"/api/scans/{scan['id']}/evaluation", headers=op)  # no body: the defaults
    assert started.status_code == 202, started.text
    twice = api.client.post(f"/api/scans/{scan['id']}/evaluation", json={}, headers=op)
    assert twice.status_code in (202, 409)  # 409 while the first runs, else a new one
    ev = evaluated(api, scan["id"])
    assert (ev["state"], ev["score"]) == ("done", "sphere"), ev
    assert sorted({s["n"] for s in ev["scores"]}) == [6, 14, 29]  # 2, 5 and 10 % of the 289 pairs
    assert all(0 < s["ssim"] <= 1 and 0 <= s["unsampled"] <= 1 and len(s["per_light"]) == 3 for s in ev["scores"])

    image = next((Path(api.settings.archive) / f"scans/{second:06d}" / "images").glob("*.exr"))
    image.write_bytes(b"not an EXR any more")  # found only when the images are read, on the evaluation's thread
    started = api.client.post(f"/api/scans/{second}/evaluation", json={}, headers=op)
    assert started.status_code == 202, started.text
    failed = evaluated(api, second)
    assert failed["state"] == "failed"
    assert f"the scan/images/{image.name}" in failed["error"]
    assert str(api.settings.archive) not in failed["error"]  # no server path reaches a client


def zipped(folder: Path) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                z.write(f, f"dense/{f.relative_to(folder)}")
    return buffer.getvalue()


def evaluated(api: Api, scan_id: int, timeout: float = 120.0) -> dict[str, Any]:
    """The scan's evaluation once it has ended (polled, as the dashboard does)."""
    deadline = time.monotonic() + timeout
    while True:
        ev: dict[str, Any] = api.client.get(f"/api/scans/{scan_id}/evaluation", headers=api.auth("viewer")).json()
        if ev["state"] != "running":
            return ev
        assert time.monotonic() < deadline, f"the evaluation of scan {scan_id} is still running: {ev}"
        time.sleep(0.05)


def test_an_imported_dense_scan_is_evaluated(api: Api, tmp_path: Path) -> None:
    simulate_scan("stainless-sus2b", tmp_path / "dense", size=16, path=InPlanePath(-30, 30, 2, -10))
    operator, viewer = api.auth("operator"), api.auth("viewer")
    r = api.client.post(
        "/api/scans/import", files={"file": ("dense.zip", zipped(tmp_path / "dense"))}, headers=operator
    )
    assert r.status_code == 201, r.text
    scan = r.json()
    assert (scan["material"], scan["samples"], scan["plan"]["start"]) == ("stainless-sus2b", 31, -30.0)
    assert api.client.get(f"/api/scans/{scan['id']}/evaluation", headers=viewer).status_code == 404
    body = {"strategies": ["adaptive", "uniform"], "ns": [5, 10]}
    started = api.client.post(f"/api/scans/{scan['id']}/evaluation", json=body, headers=operator)
    assert started.status_code == 202, started.text  # at once; the work is on a thread of its own
    assert (started.json()["state"], started.json()["of"], started.json()["score"]) == ("running", 4, "cylinder")
    ev = evaluated(api, scan["id"])
    scores = {(s["strategy"], s["n"]): s for s in ev["scores"]}
    assert set(scores) == {("adaptive", 5), ("adaptive", 10), ("uniform", 5), ("uniform", 10)}
    assert all(0 < s["ssim"] <= 1 and len(s["samples"]) == s["n"] for s in scores.values())
    assert scores[("uniform", 10)]["ssim"] > scores[("uniform", 5)]["ssim"]
    assert (ev["done"], ev["of"]) == (4, 4)
    assert api.client.get(f"/api/scans/{scan['id']}/evaluation", headers=viewer).json() == ev
    assert api.client.post(f"/api/scans/{scan['id']}/evaluation", json=body, headers=viewer).status_code == 403
    bad = api.client.post(f"/api/scans/{scan['id']}/evaluation", json={"ns": [99]}, headers=operator)
    assert (bad.status_code, bad.json()["field"]) == (422, "ns")

    sparse = api.wait(api.submit(n=3).json()["id"], "completed")["scan_id"]
    refused = api.client.post(f"/api/scans/{sparse}/evaluation", json=body, headers=operator)
    assert refused.status_code == 409, refused.text
    assert "is not dense: it has 3 of the 31 points" in refused.json()["detail"]


def test_files_outside_the_archive_are_never_served(api: Api) -> None:
    done = api.wait(api.submit(n=2).json()["id"], "completed")
    engine = make_engine(api.settings.database_url)
    with Session(engine) as s:  # a row that was tampered with points outside the archive
        s.execute(update(Sample).where(Sample.order == 0).values(image="../../../../etc/passwd"))
        s.commit()
    engine.dispose()
    viewer = api.auth("viewer")
    for path in ("samples/0/image.exr", "samples/0/thumbnail.png", "export.zip", "cylinder.png"):
        r = api.client.get(f"/api/scans/{done['scan_id']}/{path}", headers=viewer)
        assert r.status_code == 400, path
        assert "points outside the archive" in r.json()["detail"]
        assert b"root:" not in r.content


def test_a_scan_on_the_embedded_default_rig(db_url: str, tmp_path: Path) -> None:
    """The rig `make run` serves: 512 px, motion at a tenth of real time."""
    if db_url.startswith("postgresql"):
        pytest.skip("the default rig is the embedded SQLite deployment")
    server = make_api(db_url, tmp_path, default_rig=True)
    api = next(server)
    try:
        body = {"rig": "sim", "material": "green-resin", "n": 3}
        job = api.client.post("/api/jobs", json=body, headers=api.auth("operator")).json()
        assert job["plan"]["start"] == -79.0
        done = api.wait(job["id"], "completed", timeout=120)
        scan = api.client.get(f"/api/scans/{done['scan_id']}", headers=api.auth("viewer")).json()
        assert scan["samples"] == 3
        image = read_exr(Path(api.settings.archive) / f"scans/{scan['id']:06d}/images/00000.exr")
        assert image.shape == (512, 512, 3)
    finally:
        server.close()


def test_a_scan_is_scored_against_a_dense_scan_of_its_material(api: Api, tmp_path: Path) -> None:
    """The comparison view's numbers: the cylinder from a scan's samples against a dense scan's own."""
    simulate_scan("stainless-sus2b", tmp_path / "dense", size=32, path=InPlanePath(-30, 30, 2, -10))
    viewer = api.auth("viewer")
    r = api.client.post(
        "/api/scans/import", files={"file": ("d.zip", zipped(tmp_path / "dense"))}, headers=api.auth("operator")
    )
    dense = r.json()["id"]
    few, more = (
        api.wait(api.submit(material="stainless-sus2b", strategy="uniform", n=n).json()["id"], "completed")["scan_id"]
        for n in (4, 16)
    )

    def scored(scan: int, reference: int) -> Any:
        return api.client.get(f"/api/scans/{scan}/score?reference={reference}", headers=viewer)

    itself = scored(dense, dense).json()
    assert itself["ssim"] == pytest.approx(1.0)
    a, b = scored(few, dense).json(), scored(more, dense).json()
    assert (a["samples"], b["samples"]) == (4, 16)
    assert 0 < a["ssim"] < b["ssim"] < 1  # more samples of the same material stand in better
    not_dense = scored(dense, few)
    assert not_dense.status_code == 409
    assert "is not dense: 4 of its path's 31 points" in not_dense.json()["detail"]
    assert scored(few, 999).status_code == 404
    plan = {"kind": "in-plane", "start": -30, "stop": 30, "resolution": 2, "light_offset": -14}  # another path
    elsewhere = api.wait(api.submit(strategy="uniform", n=3, plan=plan).json()["id"], "completed")["scan_id"]
    off = scored(elsewhere, dense)
    assert off.status_code == 409
    assert f"is not on scan {dense}'s path" in off.json()["detail"]
    assert "deg, view" in off.json()["detail"]  # the sample named by its angles


def test_a_quality_target_through_the_api_is_kept_and_refused_where_it_cannot_apply(api: Api) -> None:
    path = api.submit(until=0.98)
    assert path.status_code == 422
    assert path.json()["field"] == "until"
    assert "only with a hemisphere plan" in path.json()["detail"]
    for bad in (0, 1.5, "high"):
        r = api.submit(until=bad)
        assert r.status_code == 422, r.text
        assert "until" in r.text
    rings = {"theta_step": 30.0, "theta_max": 60.0}
    hemisphere = {"kind": "hemisphere", "lights": rings, "views": rings}
    r = api.submit(plan=hemisphere, n=24, until=1.0)  # never reached: the whole n, an estimate after each batch
    assert r.status_code == 201, r.text
    assert r.json()["until"] == 1.0
    done = api.wait(r.json()["id"], "completed")
    scan = api.client.get(f"/api/scans/{done['scan_id']}", headers=api.auth("viewer")).json()
    assert scan["samples"] == 24
    assert scan["until"] == 1.0
    assert [e["samples"] for e in scan["estimates"]] == [23]  # from the samples before the last batch's last
    assert set(scan["estimates"][0]) == {"samples", "sphere", "method", "views_measured"}


def _until_done(api: Api, scan_id: int, timeout: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        r = api.client.get(f"/api/scans/{scan_id}/reconstruction", headers=api.auth("viewer"))
        assert r.status_code == 200, r.text
        if r.json()["state"] != "running":
            return dict(r.json())
        assert time.monotonic() < deadline, "the reconstruction did not end"
        time.sleep(0.1)


def test_a_hemisphere_scan_is_reconstructed_in_the_background_and_downloaded_whole(api: Api) -> None:
    op, viewer = api.auth("operator"), api.auth("viewer")
    rings = {"theta_step": 30.0, "theta_max": 60.0}
    r = api.submit(plan={"kind": "hemisphere", "lights": rings, "views": rings}, n=30)
    scan_id = api.wait(r.json()["id"], "completed")["scan_id"]
    url = f"/api/scans/{scan_id}/reconstruction"
    assert api.client.get(url, headers=viewer).status_code == 404  # not made yet, and says how
    assert api.client.get(f"{url}/export", headers=viewer).status_code == 409
    assert api.client.post(url, json={"method": "auto"}, headers=viewer).status_code == 403
    started = api.client.post(url, json={}, headers=op)
    assert started.status_code == 202, started.text
    assert started.json()["state"] == "running"
    assert (started.json()["samples"], started.json()["pairs"]) == (30, 289)  # every plan pair, the 17 unreachable too
    done = _until_done(api, scan_id)
    assert done["state"] == "done", done
    assert api.client.get(f"/api/scans/{scan_id}", headers=viewer).json()["reconstructed"] is True
    assert done["made_by"] in ("interpolation", "prior")  # these rings are ubo81 directions: the prior covers them
    assert done["done"] == 289

    got = api.client.get(f"{url}/export", headers=viewer)
    assert got.status_code == 200
    with zipfile.ZipFile(io.BytesIO(got.content)) as z:
        root = f"scan{scan_id:06d}-reconstructed"
        manifest = json.loads(z.read(f"{root}/manifest.json"))
        assert len(manifest["samples"]) == 289
        assert sum(s["measured"] for s in manifest["samples"]) == 30
        assert manifest["reconstruction"]["made_by"] == done["made_by"]
        assert len([n for n in z.namelist() if n.endswith(".exr")]) == 289
    bonn = api.client.get(f"{url}/export?format=ubo2003&images=jpeg", headers=viewer)
    assert bonn.status_code == 200
    with zipfile.ZipFile(io.BytesIO(bonn.content)) as z:
        assert len([n for n in z.namelist() if n.endswith(".jpg")]) == 289
    # the scan itself is as it was: its own samples, and its own export
    assert api.client.get(f"/api/scans/{scan_id}", headers=viewer).json()["samples"] == 30
    with zipfile.ZipFile(io.BytesIO(api.client.get(f"/api/scans/{scan_id}/export.zip", headers=viewer).content)) as z:
        assert len([n for n in z.namelist() if n.endswith(".exr")]) == 30


def test_a_reconstruction_is_refused_where_there_is_nothing_to_reconstruct(api: Api) -> None:
    op = api.auth("operator")
    scan_id = api.wait(api.submit().json()["id"], "completed")["scan_id"]  # the in-plane path
    r = api.client.post(f"/api/scans/{scan_id}/reconstruction", json={}, headers=op)
    assert r.status_code == 409
    assert "not a hemisphere scan" in r.json()["detail"]
    bad = api.client.post(f"/api/scans/{scan_id}/reconstruction", json={"method": "nearest"}, headers=op)
    assert bad.status_code == 422
    rings = {"theta_step": 20.0, "theta_max": 40.0}  # 20 and 40 degrees are not ubo81's: the prior cannot
    r = api.submit(plan={"kind": "hemisphere", "lights": rings, "views": rings}, n=5)
    scan_id = api.wait(r.json()["id"], "completed")["scan_id"]
    prior = api.client.post(f"/api/scans/{scan_id}/reconstruction", json={"method": "prior"}, headers=op)
    assert prior.status_code == 422
    assert prior.json()["field"] == "method"
    assert "is not one of them" in prior.json()["detail"]


def test_a_jobs_scan_is_reserved_when_it_is_queued(db_url: str, tmp_path: Path) -> None:
    """`submit` names the scan the job will write; nothing can be made of that scan until it begins; a cancel
    while queued closes it; and the worker writes into that very scan."""
    for api in make_api(db_url, tmp_path, workers=False):
        operator, viewer = api.auth("operator"), api.auth("viewer")
        first, second = api.submit(n=2).json(), api.submit(n=2).json()
        assert first["scan_id"] is not None
        assert second["scan_id"] == first["scan_id"] + 1
        scan = api.client.get(f"/api/scans/{first['scan_id']}", headers=viewer).json()
        assert (scan["status"], scan["job_id"], scan["samples"], scan["started_at"]) == ("queued", first["id"], 0, None)
        assert first["scan_id"] in [s["id"] for s in api.client.get("/api/scans", headers=viewer).json()["items"]]
        for refused in (
            api.client.get(f"/api/scans/{first['scan_id']}/export.zip", headers=viewer),
            api.client.get(f"/api/scans/{first['scan_id']}/export?format=ubo2003", headers=viewer),
            api.client.post(f"/api/scans/{first['scan_id']}/evaluation", json={}, headers=operator),
            api.client.post(f"/api/scans/{first['scan_id']}/reconstruction", json={}, headers=operator),
        ):
            assert refused.status_code == 409, refused.text
            assert f"scan {first['scan_id']} is queued" in refused.json()["detail"]
        cancelled = api.client.post(f"/api/jobs/{second['id']}/cancel", headers=operator)
        assert cancelled.status_code == 200, cancelled.text
        closed = api.client.get(f"/api/scans/{second['scan_id']}", headers=viewer).json()
        assert closed["status"] == "cancelled"
        assert closed["finished_at"] is not None
        assert (Path(api.settings.archive) / f"scans/{second['scan_id']:06d}/manifest.json").is_file()
    for api in make_api(db_url, tmp_path):  # the same database, now with its worker
        done = api.wait(first["id"], "completed")
        assert done["scan_id"] == first["scan_id"]
        scan = api.client.get(f"/api/scans/{first['scan_id']}", headers=api.auth("viewer")).json()
        assert (scan["status"], scan["samples"]) == ("completed", 2)
        assert scan["started_at"] is not None
        assert api.client.get("/api/scans", headers=api.auth("viewer")).json()["total"] == 2
