"""An archive in S3-compatible object storage (moto's server over HTTP, credentials checked), on both databases:
a scan's images land in the bucket before their rows, a server with an empty working copy serves them, the
export zip and its import go through the bucket, a restart reconciles (an object with no row quarantined, a
row with no object marks its scan damaged, nothing deleted), and wrong credentials stop the server at start."""

from __future__ import annotations

import contextlib
import hashlib
import io
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import boto3
import pytest

from btfscan.cli import main
from btfscan.store.db import upgrade
from tests.api.conftest import Api, make_api
from tests.conftest import Bucket, Proxy


def objects(s3: Bucket, prefix: str = "") -> dict[str, bytes]:
    client = boto3.client("s3", endpoint_url=s3.server.endpoint)  # straight to the server, past any proxy
    listed = client.list_objects_v2(Bucket=s3.name, Prefix=f"lab/{prefix}").get("Contents", [])
    return {o["Key"][4:]: client.get_object(Bucket=s3.name, Key=o["Key"])["Body"].read() for o in listed}


@contextlib.contextmanager
def server(db_url: str, tmp_path: Path, s3: Bucket, cache: str, **settings: object) -> Iterator[Api]:
    """A server on the bucket, with a working copy of its own (another machine's, as it were)."""
    (tmp_path / cache).mkdir(exist_ok=True)
    yield from make_api(db_url, tmp_path / cache, archive=s3.url, archive_cache=tmp_path / cache / "copy", **settings)


def test_a_scan_is_stored_in_the_bucket_and_served_from_it(db_url: str, tmp_path: Path, s3: Bucket) -> None:
    with server(db_url, tmp_path, s3, "rig-computer") as api:
        scan_id = api.wait(api.submit(n=5).json()["id"], "completed")["scan_id"]
        viewer = api.auth("viewer")
        samples = api.client.get(f"/api/scans/{scan_id}/samples", headers=viewer).json()
        exported = api.client.get(f"/api/scans/{scan_id}/export.zip", headers=viewer)
        assert exported.status_code == 200, exported.text
    folder = f"scans/{scan_id:06d}"
    stored = objects(s3, f"{folder}/")
    assert sorted(stored) == sorted([f"{folder}/{s['image']}" for s in samples] + [f"{folder}/manifest.json"])
    for s in samples:  # the bucket's bytes are the ones whose checksum the row has
        assert hashlib.sha256(stored[f"{folder}/{s['image']}"]).hexdigest() == s["sha256"]

    # another machine: the same database and bucket, nothing in its working copy
    with server(db_url, tmp_path, s3, "archive-server", workers=False) as api:
        image = api.client.get(f"/api/scans/{scan_id}/samples/2/image.exr", headers=viewer)
        assert image.status_code == 200
        assert hashlib.sha256(image.content).hexdigest() == samples[2]["sha256"]
        thumb = api.client.get(f"/api/scans/{scan_id}/samples/0/thumbnail.png", headers=viewer)
        assert (thumb.status_code, thumb.content[:4]) == (200, b"\x89PNG")
        assert api.client.get(f"/api/scans/{scan_id}/cylinder.png", headers=viewer).status_code == 200
        again = api.client.get(f"/api/scans/{scan_id}/export.zip", headers=viewer)
        assert zip_files(again.content) == zip_files(exported.content)
        files = {"file": ("scan.zip", exported.content, "application/zip")}
        imported = api.client.post("/api/scans/import", files=files, headers=api.auth("operator"))
        assert imported.status_code == 201, imported.text
        copy = imported.json()["id"]
    assert len(objects(s3, f"scans/{copy:06d}/images/")) == 5
    assert f"scans/{copy:06d}/manifest.json" in objects(s3, f"scans/{copy:06d}/")


def zip_files(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return {n: z.read(n) for n in z.namelist()}


def test_a_restart_reconciles_the_bucket_and_deletes_nothing(db_url: str, tmp_path: Path, s3: Bucket) -> None:
    with server(db_url, tmp_path, s3, "before") as api:
        scan_id = api.wait(api.submit(n=4).json()["id"], "completed")["scan_id"]
    client, folder = boto3.client("s3"), f"lab/scans/{scan_id:06d}"
    client.put_object(Bucket=s3.name, Key=f"{folder}/images/00099.exr", Body=b"a crashed worker's image")
    client.delete_object(Bucket=s3.name, Key=f"{folder}/images/00001.exr")
    with server(db_url, tmp_path, s3, "after") as api:
        deadline = time.monotonic() + 30
        while (scan := api.client.get(f"/api/scans/{scan_id}", headers=api.auth("viewer")).json())[
            "status"
        ] != "damaged":
            assert time.monotonic() < deadline, f"the rig's worker did not check its scans at start: {scan}"
            time.sleep(0.05)  # its worker checks the rig's scans as it starts
    assert "missing images: images/00001.exr" in scan["notes"]
    stored = objects(s3, f"scans/{scan_id:06d}/")
    assert stored[f"scans/{scan_id:06d}/orphans/00099.exr"] == b"a crashed worker's image"
    assert f"scans/{scan_id:06d}/images/00099.exr" not in stored
    assert len([k for k in stored if "/images/" in k]) == 3


def test_wrong_credentials_stop_the_server_and_a_worker_at_start(
    tmp_path: Path, s3: Bucket, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"sqlite:///{tmp_path / 'lab.db'}"
    upgrade(url)
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "not-the-secret")
    assert main(["serve", "--url", url, "--archive", s3.url, "--port", "9"]) == 2
    assert "the credentials were refused (403)" in capsys.readouterr().err
    assert main(["worker", "--rig", "sim", "--url", url, "--archive", s3.url, "--once"]) == 2
    assert "the credentials were refused (403)" in capsys.readouterr().err
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", s3.server.secret)
    assert main(["serve", "--url", url, "--archive", f"s3://{s3.name[:-1]}x/lab", "--port", "9"]) == 2
    assert "there is no bucket" in capsys.readouterr().err
    for command in (["rig", "--archive", s3.url, "status"], ["calibrate", "dark", "--archive", s3.url]):
        with pytest.raises(SystemExit):  # argparse's refusal: exit 2, before any rig is opened
            main(command)
        assert "is not a folder: `btfscan rig` and `btfscan calibrate` keep calibrations" in capsys.readouterr().err
    assert not (Path.cwd() / "s3:").exists()  # no folder named after the address


def test_a_bucket_that_stops_answering_pauses_the_scan_and_loses_nothing(
    db_url: str, tmp_path: Path, s3: Bucket, monkeypatch: pytest.MonkeyPatch
) -> None:
    host, port = s3.server.endpoint.removeprefix("http://").split(":")
    proxy = Proxy((host, int(port)))
    monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.endpoint)  # the server and its worker reach the bucket through it
    try:
        with server(db_url, tmp_path, s3, "rig-computer", time_scale=0.02) as api:
            job = api.submit(n=24, strategy="uniform").json()
            deadline = time.monotonic() + 60
            while api.client.get(f"/api/jobs/{job['id']}", headers=api.auth("viewer")).json()["done"] < 3:
                assert time.monotonic() < deadline
                time.sleep(0.02)
            proxy.cut()
            paused = api.wait(job["id"], "paused", timeout=60)
            assert paused["error"].startswith("archive: ")
            assert "resume the job once the archive answers again" in paused["error"]
            assert f"s3://{s3.name}/lab" in paused["error"]
            viewer = api.auth("viewer")
            scan = api.client.get(f"/api/scans/{paused['scan_id']}", headers=viewer).json()
            assert scan["status"] == "paused"
            rows = api.client.get(f"/api/scans/{scan['id']}/samples", headers=viewer).json()
            folder = f"scans/{scan['id']:06d}"
            stored = objects(s3, f"{folder}/images/")
            for r in rows:  # every row has its image in the bucket, with its checksum
                assert hashlib.sha256(stored[f"{folder}/{r['image']}"]).hexdigest() == r["sha256"]
            proxy.mend()
            resumed = api.client.post(f"/api/jobs/{job['id']}/resume", headers=api.auth("operator"))
            assert resumed.status_code == 200, resumed.text
            done = api.wait(job["id"], "completed", timeout=120)
            rows = api.client.get(f"/api/scans/{scan['id']}/samples", headers=viewer).json()
        assert done["done"] == 24
        assert [r["order"] for r in rows] == list(range(24))  # none lost, none twice
        assert len({(r["theta_l"], r["theta_v"]) for r in rows}) == 24
        stored = objects(s3, f"{folder}/images/")
        assert sorted(stored) == sorted(f"{folder}/{r['image']}" for r in rows)
        for r in rows:
            assert hashlib.sha256(stored[f"{folder}/{r['image']}"]).hexdigest() == r["sha256"]
    finally:
        proxy.close()


def test_an_archive_migrates_from_a_folder_to_a_bucket_and_back_with_checksums(
    tmp_path: Path, s3: Bucket, capsys: pytest.CaptureFixture[str]
) -> None:
    url, folder = f"sqlite:///{tmp_path / 'lab.db'}", tmp_path / "archive"
    with contextlib.contextmanager(make_api)(url, tmp_path) as api:  # a lab's archive folder, as it is today
        scan_id = api.wait(api.submit(n=4).json()["id"], "completed")["scan_id"]
        samples = api.client.get(f"/api/scans/{scan_id}/samples", headers=api.auth("viewer")).json()
    (folder / "exports").mkdir(exist_ok=True)
    (folder / "exports" / "half-sent.zip").write_bytes(b"scratch")  # one machine's scratch: not copied
    files = sorted(
        p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file() and "exports" not in p.parts
    )
    assert main(["archive", "migrate", str(folder), s3.url]) == 0
    out = capsys.readouterr().out
    assert f"{len(files)} file(s) copied" in out
    assert "every copy read back with its SHA-256 matching" in out
    assert sorted(objects(s3)) == files
    assert main(["archive", "migrate", str(folder), s3.url]) == 0  # again: nothing copied twice
    assert f"0 file(s) copied (0.0 MB), {len(files)} already there" in capsys.readouterr().out

    # the same database on the bucket: every image where its row says, with its checksum
    with server(url, tmp_path, s3, "after-migration", workers=False) as api:
        for s in samples:
            image = api.client.get(f"/api/scans/{scan_id}/samples/{s['order']}/image.exr", headers=api.auth("viewer"))
            assert hashlib.sha256(image.content).hexdigest() == s["sha256"]

    changed = f"lab/scans/{scan_id:06d}/images/00002.exr"
    boto3.client("s3", endpoint_url=s3.server.endpoint).put_object(Bucket=s3.name, Key=changed, Body=b"other bytes")
    assert main(["archive", "migrate", str(folder), s3.url]) == 2  # named, and not overwritten
    said = capsys.readouterr()
    assert f"1 file(s) differ at the destination and were not overwritten: scans/{scan_id:06d}/images/00002.exr" in (
        said.out
    )
    assert "holds 1 file(s) unlike the source's" in said.err
    assert objects(s3)[changed[4:]] == b"other bytes"
    back = tmp_path / "back"
    assert main(["archive", "migrate", s3.url, str(back)]) == 0
    assert sorted(p.relative_to(back).as_posix() for p in back.rglob("*") if p.is_file()) == files


def test_a_slow_bucket_slows_the_scan_and_loses_nothing(
    db_url: str, tmp_path: Path, s3: Bucket, monkeypatch: pytest.MonkeyPatch
) -> None:
    host, port = s3.server.endpoint.removeprefix("http://").split(":")
    proxy = Proxy((host, int(port)))
    proxy.delay = 0.1  # each piece of each request and answer: a link of a tenth of a second's latency
    monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.endpoint)
    try:
        with server(db_url, tmp_path, s3, "far-away") as api:
            done = api.wait(api.submit(n=4).json()["id"], "completed", timeout=120)
            rows = api.client.get(f"/api/scans/{done['scan_id']}/samples", headers=api.auth("viewer")).json()
        folder = f"scans/{done['scan_id']:06d}"
        stored = objects(s3, f"{folder}/images/")
        assert sorted(stored) == sorted(f"{folder}/{r['image']}" for r in rows)
        assert [r["order"] for r in rows] == list(range(4))
    finally:
        proxy.close()
