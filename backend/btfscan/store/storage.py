"""Where an archive's files live: a local folder (the embedded default) or S3-compatible object storage.

Contract: keys are relative POSIX paths (`scans/000012/images/00003.exr`). `put_file` makes an object whole or
not at all (a local file by temporary name, fsync and rename; an S3 object by one PUT); `get_file` writes a
local copy the same way; `entries(prefix)` lists the objects under a prefix with their size and time; `move`
is a copy, then a removal of the source only once the copy is there. Every failure to reach the storage is a
`StorageUnavailable` naming where and why (a scan pauses on it, nothing stored is lost); refused credentials,
a missing bucket or a malformed address are a `StorageError` at `check()`, which the server and workers call
before they take anything.

S3: `s3://bucket/prefix`, the endpoint and credentials from the standard variables (`AWS_ENDPOINT_URL`,
`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, `AWS_PROFILE`) as boto3 reads them.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Protocol

CONNECT_TIMEOUT_S = 5.0  # a bucket that does not answer: the sample pauses the scan instead of waiting on
READ_TIMEOUT_S = 30.0  # an image of a few MB on a slow link still arrives within this
ATTEMPTS = 3  # botocore's retries (with back-off) of a throttled or failed request, before it is a pause


class StorageError(ValueError):
    """The archive's storage cannot be used as given (the address, the credentials, the bucket)."""


class StorageUnavailable(OSError):
    """The storage did not answer or failed a request that may succeed later (network, a slow or busy server)."""


@dataclass(frozen=True)
class Entry:
    key: str
    size: int
    modified: float  # seconds since the epoch


class Storage(Protocol):
    url: str  # where, as the user gave it (a folder's absolute path, or s3://bucket/prefix)

    def check(self) -> None: ...
    def put_file(self, key: str, source: Path) -> None: ...
    def put_bytes(self, key: str, data: bytes) -> None: ...
    def get_file(self, key: str, target: Path) -> None: ...
    def get_bytes(self, key: str) -> bytes: ...
    def exists(self, key: str) -> bool: ...
    def entries(self, prefix: str) -> Iterator[Entry]: ...
    def move(self, source: str, target: str) -> None: ...


def check_key(key: str) -> str:
    """`key` if it names a file inside the archive (relative, no `..`, no empty part), else `StorageError`."""
    path = PurePosixPath(key)
    if not key or path.is_absolute() or any(p in ("", ".", "..") for p in key.split("/")):
        raise StorageError(f"{key!r} is not a path inside the archive")
    return key


def _atomic_copy(write: Any, target: Path) -> None:
    """`write(tmp)` writes the file to a temporary name beside `target`; it becomes `target` once on disk."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp")
    write(tmp)
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, target)


class LocalStorage:
    """The archive folder itself: its objects are its files."""

    def __init__(self, root: Path) -> None:
        self.root = root.resolve()
        self.url = str(self.root)

    def path(self, key: str) -> Path:
        target = (self.root / check_key(key)).resolve()
        if not target.is_relative_to(self.root):
            raise StorageError(f"{key!r} points outside the archive")
        return target

    def check(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StorageError(f"archive folder {self.root}: {e.strerror or e}") from None

    def put_file(self, key: str, source: Path) -> None:
        target = self.path(key)
        if source.resolve() != target:
            _atomic_copy(lambda tmp: shutil.copyfile(source, tmp), target)

    def put_bytes(self, key: str, data: bytes) -> None:
        _atomic_copy(lambda tmp: tmp.write_bytes(data), self.path(key))

    def get_file(self, key: str, target: Path) -> None:
        source = self.path(key)
        if source != target.resolve():
            _atomic_copy(lambda tmp: shutil.copyfile(source, tmp), target)
        elif not source.is_file():
            raise FileNotFoundError(key)

    def get_bytes(self, key: str) -> bytes:
        return self.path(key).read_bytes()

    def exists(self, key: str) -> bool:
        return self.path(key).is_file()

    def entries(self, prefix: str) -> Iterator[Entry]:
        top = self.path(prefix.rstrip("/")) if prefix.strip("/") else self.root
        if not top.is_dir():
            return
        for p in sorted(top.rglob("*")):
            if p.is_file() and not p.is_symlink():
                st = p.stat()
                yield Entry(p.relative_to(self.root).as_posix(), st.st_size, st.st_mtime)

    def move(self, source: str, target: str) -> None:
        to = self.path(target)
        to.parent.mkdir(parents=True, exist_ok=True)
        self.path(source).replace(to)


class S3Storage:
    """A bucket (and a prefix in it) of S3-compatible object storage (AWS, MinIO, Ceph, Garage)."""

    def __init__(self, url: str, client: Any = None) -> None:
        bucket, prefix = parse_s3(url)
        self.url, self.bucket, self.prefix = url, bucket, prefix
        self._client = client

    @property
    def client(self) -> Any:
        if self._client is None:
            import boto3
            from botocore.config import Config

            config = Config(
                connect_timeout=CONNECT_TIMEOUT_S,
                read_timeout=READ_TIMEOUT_S,
                retries={"max_attempts": ATTEMPTS, "mode": "standard"},
            )
            region = os.environ.get("AWS_REGION") or None  # the standard variable botocore may not read itself
            self._client = boto3.session.Session().client("s3", config=config, region_name=region)
        return self._client

    def _key(self, key: str) -> str:
        return f"{self.prefix}{check_key(key)}"

    def _where(self) -> str:
        endpoint = getattr(getattr(self._client, "meta", None), "endpoint_url", None)
        return f"{self.url}" + (f" at {endpoint}" if endpoint else "")

    def _call(self, what: str, fn: Any, **kwargs: Any) -> Any:
        """An S3 request; a network failure is `StorageUnavailable`, a refusal `StorageError` (a missing key
        `FileNotFoundError`)."""
        from botocore.exceptions import BotoCoreError, ClientError, NoCredentialsError

        try:
            return fn(**kwargs)
        except NoCredentialsError:
            raise StorageError(
                f"{self._where()}: no credentials (set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY, or AWS_PROFILE)"
            ) from None
        except ClientError as e:
            code = str(e.response.get("Error", {}).get("Code", ""))
            status = int(e.response.get("ResponseMetadata", {}).get("HTTPStatusCode", 0) or 0)
            if code in ("NoSuchKey", "404", "NotFound") and what != "check":
                raise FileNotFoundError(f"{self.url}: {kwargs.get('Key', '')} is not in the bucket") from None
            if status >= 500 or code in ("SlowDown", "RequestTimeout", "ServiceUnavailable", "InternalError"):
                raise StorageUnavailable(f"{self._where()}: {what} failed ({code or status}); try again") from None
            raise StorageError(f"{self._where()}: {what} refused: {_refusal(code, e)}") from None
        except BotoCoreError as e:  # the endpoint cannot be reached, a connection broke, a timeout
            raise StorageUnavailable(f"{self._where()}: {what} failed: {e}") from None

    def check(self) -> None:
        """The bucket is there and these credentials may read it: `StorageError` saying which is not so
        (`StorageUnavailable` if the endpoint does not answer)."""
        from botocore.exceptions import ClientError

        try:
            self._call("check", self._head)
        except StorageError as e:
            cause = e.__context__
            code = str(cause.response.get("Error", {}).get("Code", "")) if isinstance(cause, ClientError) else ""
            if code in ("404", "NoSuchBucket", "NotFound"):
                raise StorageError(f"{self._where()}: there is no bucket {self.bucket!r}") from None
            if code in ("403", "AccessDenied", "InvalidAccessKeyId", "SignatureDoesNotMatch", "Forbidden"):
                raise StorageError(
                    f"{self._where()}: the credentials were refused ({code}); check AWS_ACCESS_KEY_ID and "
                    "AWS_SECRET_ACCESS_KEY (or AWS_PROFILE) and what the bucket allows them"
                ) from None
            raise

    def _head(self) -> None:
        self.client.head_bucket(Bucket=self.bucket)
        # a listing too: a server may let anyone HEAD a bucket that these credentials may not read
        self.client.list_objects_v2(Bucket=self.bucket, Prefix=self.prefix, MaxKeys=1)

    def put_file(self, key: str, source: Path) -> None:
        with open(source, "rb") as f:
            self._call(f"storing {key}", self.client.put_object, Bucket=self.bucket, Key=self._key(key), Body=f)

    def put_bytes(self, key: str, data: bytes) -> None:
        self._call(f"storing {key}", self.client.put_object, Bucket=self.bucket, Key=self._key(key), Body=data)

    def get_file(self, key: str, target: Path) -> None:
        def fetch(tmp: Path) -> None:
            answer = self._call(f"reading {key}", self.client.get_object, Bucket=self.bucket, Key=self._key(key))
            try:
                with open(tmp, "wb") as out:
                    shutil.copyfileobj(answer["Body"], out, 1 << 20)
            except OSError as e:  # the connection broke while the body came
                tmp.unlink(missing_ok=True)
                raise StorageUnavailable(f"{self._where()}: reading {key} failed: {e}") from None

        _atomic_copy(fetch, target)

    def get_bytes(self, key: str) -> bytes:
        answer = self._call(f"reading {key}", self.client.get_object, Bucket=self.bucket, Key=self._key(key))
        return bytes(answer["Body"].read())

    def exists(self, key: str) -> bool:
        try:
            self._call("reading", self.client.head_object, Bucket=self.bucket, Key=self._key(key))
        except FileNotFoundError:
            return False
        return True

    def entries(self, prefix: str) -> Iterator[Entry]:
        start = f"{self.prefix}{prefix}"
        pages = self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=start)
        listing = iter(pages)
        while True:
            page = self._call(f"listing {prefix or '/'}", lambda: next(listing, None))
            if page is None:
                return
            for o in page.get("Contents", []):
                key = str(o["Key"])[len(self.prefix) :]
                yield Entry(key, int(o["Size"]), o["LastModified"].timestamp())

    def move(self, source: str, target: str) -> None:
        copy = {"Bucket": self.bucket, "Key": self._key(source)}
        self._call(
            f"copying {source}", self.client.copy_object, Bucket=self.bucket, Key=self._key(target), CopySource=copy
        )
        self._call(f"removing {source}", self.client.delete_object, Bucket=self.bucket, Key=self._key(source))


def _refusal(code: str, e: Exception) -> str:
    return f"{code}: {e}" if code else str(e)


def parse_s3(url: str) -> tuple[str, str]:
    """(bucket, prefix ending in '/' or empty) of `s3://bucket/prefix`; `StorageError` naming what is wrong."""
    rest = url[len("s3://") :] if url.startswith("s3://") else None
    if rest is None:
        raise StorageError(f"{url!r} is not an s3:// address")
    bucket, _, prefix = rest.partition("/")
    if not bucket:
        raise StorageError(f"{url!r} names no bucket (s3://BUCKET/PREFIX)")
    if not (3 <= len(bucket) <= 63) or not all(c.islower() or c.isdigit() or c in ".-" for c in bucket):
        raise StorageError(f"{url!r}: {bucket!r} is not a bucket name (3-63 lower-case letters, digits, '.', '-')")
    prefix = prefix.strip("/")
    if prefix:
        check_key(prefix)
    return bucket, f"{prefix}/" if prefix else ""


def is_remote(where: str | Path) -> bool:
    """Whether an archive address names object storage (s3://...) rather than a folder."""
    return str(where).startswith("s3://")


def open_storage(where: str | Path) -> Storage:
    """The storage an archive address names: `s3://bucket/prefix`, or a folder. Other schemes are refused (a
    folder named `gs:` or `s3:` made by mistake in the working directory helps no one)."""
    text = str(where)
    if is_remote(text):
        return S3Storage(text)
    scheme = text.split("://", 1)[0] if "://" in text else ""
    if scheme:
        raise StorageError(f"{text!r}: archives are a folder or s3://bucket/prefix; {scheme}:// is not supported")
    return LocalStorage(Path(text))


SKIPPED_TOP = ("incoming", "exports")  # scratch: imports being unpacked, exports being sent (one machine's)


@dataclass
class Migration:
    copied: int = 0
    present: int = 0  # already at the destination with the same checksum
    bytes: int = 0
    conflicts: list[str] = field(default_factory=list)  # at the destination with other contents: left as they are

    def __str__(self) -> str:
        text = (
            f"{self.copied} file(s) copied ({self.bytes / 1e6:.1f} MB), {self.present} already there; "
            "every copy read back with its SHA-256 matching"
        )
        if self.conflicts:
            shown = ", ".join(self.conflicts[:10]) + (" ..." if len(self.conflicts) > 10 else "")
            text += f"; {len(self.conflicts)} file(s) differ at the destination and were not overwritten: {shown}"
        return text


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def migrate(source: Storage, target: Storage, say: Any = None) -> Migration:
    """Copy every file of the archive `source` to `target` (a folder or a bucket, either way), each read back
    from `target` and its SHA-256 compared with the source's before the next; a file already there with the
    same checksum is left (a migration stopped half-way is run again), one with other contents is not
    overwritten but named. Scratch folders and temporary files are not copied. `StorageError` on a mismatch."""
    source.check()
    target.check()
    done = Migration()
    entries = [
        e
        for e in source.entries("")
        if e.key.split("/", 1)[0] not in SKIPPED_TOP and not PurePosixPath(e.key).name.startswith(".")
    ]
    for i, entry in enumerate(entries):
        data = source.get_bytes(entry.key)
        digest = _sha256(data)
        if target.exists(entry.key):
            if _sha256(target.get_bytes(entry.key)) == digest:
                done.present += 1
            else:
                done.conflicts.append(entry.key)
            continue
        target.put_bytes(entry.key, data)
        if _sha256(target.get_bytes(entry.key)) != digest:
            raise StorageError(f"{target.url}: {entry.key} read back with another checksum than the source's")
        done.copied += 1
        done.bytes += len(data)
        if say is not None and (i + 1) % 100 == 0:
            say(f"{i + 1} of {len(entries)} files")
    return done
