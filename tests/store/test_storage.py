"""The archive's two storages keep one contract: the local folder and S3 over HTTP (moto's server, credentials
checked) store, read, list and move files alike, refuse keys outside the archive, and say what is wrong with an
address, a bucket or credentials before anything is taken."""

from __future__ import annotations

from pathlib import Path

import boto3
import pytest

from btfscan.store.storage import LocalStorage, S3Storage, Storage, StorageError, StorageUnavailable, open_storage
from tests.conftest import Bucket


@pytest.fixture(params=["local", "s3"])
def storage(request: pytest.FixtureRequest, tmp_path: Path) -> Storage:
    if request.param == "local":
        return LocalStorage(tmp_path / "archive")
    bucket: Bucket = request.getfixturevalue("s3")
    return open_storage(bucket.url)


def test_both_storages_keep_one_contract(storage: Storage, tmp_path: Path) -> None:
    storage.check()
    assert list(storage.entries("scans/")) == []
    storage.put_bytes("scans/000001/images/00000.exr", b"first")
    source = tmp_path / "source.bin"
    source.write_bytes(b"second" * 1000)
    storage.put_file("scans/000001/images/00001.exr", source)
    storage.put_bytes("scans/000002/manifest.json", b"{}")
    assert storage.get_bytes("scans/000001/images/00000.exr") == b"first"
    copy = tmp_path / "copies" / "one.exr"
    storage.get_file("scans/000001/images/00001.exr", copy)
    assert copy.read_bytes() == b"second" * 1000
    assert not list(copy.parent.glob(".*"))  # written by a temporary name, renamed whole
    listed = list(storage.entries("scans/000001/"))
    assert [(e.key, e.size) for e in listed] == [
        ("scans/000001/images/00000.exr", 5),
        ("scans/000001/images/00001.exr", 6000),
    ]
    assert all(e.modified > 0 for e in listed)
    assert storage.exists("scans/000002/manifest.json")
    assert not storage.exists("scans/000002/images/00000.exr")
    storage.move("scans/000001/images/00000.exr", "scans/000001/orphans/00000.exr")
    assert not storage.exists("scans/000001/images/00000.exr")
    assert storage.get_bytes("scans/000001/orphans/00000.exr") == b"first"
    with pytest.raises(FileNotFoundError):
        storage.get_bytes("scans/000009/images/00000.exr")
    for bad in ("../outside", "/etc/passwd", "scans//x", "scans/../../x", ""):
        with pytest.raises(StorageError):
            storage.put_bytes(bad, b"x")


def test_an_archive_in_a_bucket_keeps_to_its_prefix(s3: Bucket) -> None:
    mine, other = open_storage(s3.url), open_storage(f"s3://{s3.name}/another-lab")
    mine.put_bytes("scans/000001/manifest.json", b"{}")
    assert list(other.entries("")) == []
    keys = [o["Key"] for o in boto3.client("s3").list_objects_v2(Bucket=s3.name)["Contents"]]
    assert keys == ["lab/scans/000001/manifest.json"]


def test_wrong_addresses_buckets_and_credentials_are_named(s3: Bucket, monkeypatch: pytest.MonkeyPatch) -> None:
    for url, words in [
        ("s3://", "names no bucket"),
        ("s3://Lab_Archive/x", "is not a bucket name"),
        ("s3://lab/../x", "is not a path inside the archive"),
        ("gs://lab/x", "gs:// is not supported"),
    ]:
        with pytest.raises(StorageError, match=words):
            open_storage(url)
    with pytest.raises(StorageError, match=r"there is no bucket 'no-such-bucket'"):
        open_storage("s3://no-such-bucket/lab").check()
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "not-the-secret")
    with pytest.raises(StorageError, match=r"the credentials were refused \(403\); check AWS_ACCESS_KEY_ID"):
        open_storage(s3.url).check()
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")  # nothing listens on the discard port
    with pytest.raises(StorageUnavailable, match=r"s3://.* at http://127.0.0.1:9: check failed"):
        S3Storage(s3.url).check()
