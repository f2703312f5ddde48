"""A Python client of the btfscan server (httpx), for scripts and for the `btfscan submit|jobs|wait|download`
commands. A job's scan is reserved when it is queued, so `submit` returns both ids:

    >>> from pathlib import Path
    >>> from btfscan.client import Client
    >>> with Client() as c:  # the server and key from $BTFSCAN_SERVER and $BTFSCAN_KEY, or Client(server, key)
    ...     job = c.submit(rig="sim", material="green-resin", n=4)
    ...     states = [e["state"] for e in c.events(job["id"]) if e["kind"] == "job"]  # until the job ends
    ...     folder = c.download(job["scan_id"], Path("scans"))
    >>> states[-1], folder == Path("scans") / f"scan{job['scan_id']:06d}"
    ('completed', True)
    >>> len(list((folder / "images").glob("*.exr")))
    4

(`tests/api/test_serve.py` runs this example against a live server.)

Contract: every method returns the server's JSON (typed as in the OpenAPI schema) or raises `ClientError`
with the server's message, status and field. `download` verifies each image's SHA-256 against the manifest.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, cast
from urllib.parse import urlencode, urlsplit, urlunsplit

import httpx

DEFAULT_SERVER = "http://127.0.0.1:8000"
FINAL = ("completed", "failed", "cancelled")


class ClientError(RuntimeError):
    """What the server refused (its `status`, its message as `detail`, the request `field` it names), or status
    0 when it could not be reached or sent something broken."""

    def __init__(self, status: int, detail: str, field: str | None = None) -> None:
        super().__init__(f"{detail} (HTTP {status})" if status else detail)
        self.status, self.detail, self.field = status, detail, field


class Client:
    """A session with one server. `server` (default `$BTFSCAN_SERVER`, else http://127.0.0.1:8000) and `key` (an
    API key, default `$BTFSCAN_KEY`; none: anonymous reading, where the server allows it); `timeout` in seconds
    per request. Use it in a `with` block, or `close()` it."""

    def __init__(self, server: str | None = None, key: str | None = None, timeout: float = 60.0) -> None:
        self.server = (server or os.environ.get("BTFSCAN_SERVER") or DEFAULT_SERVER).rstrip("/")
        self.key = key if key is not None else os.environ.get("BTFSCAN_KEY")
        headers = {"Authorization": f"Bearer {self.key}"} if self.key else {}
        self.http = httpx.Client(base_url=self.server, headers=headers, timeout=timeout)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection pool."""
        self.http.close()

    def _call(self, method: str, path: str, **kwargs: Any) -> Any:
        try:
            r = self.http.request(method, path, **kwargs)
        except httpx.HTTPError as e:
            raise ClientError(0, f"cannot reach the btfscan server at {self.server}: {e}") from None
        if r.is_success:
            return r.json() if r.headers.get("content-type", "").startswith("application/json") else r.content
        try:
            body = r.json()
            raise ClientError(r.status_code, str(body.get("detail", r.text)), body.get("field"))
        except (ValueError, AttributeError):
            raise ClientError(r.status_code, r.text or r.reason_phrase) from None

    # jobs
    def submit(self, **job: Any) -> dict[str, Any]:
        """Queue a scan job (`POST /api/jobs`; the fields of `JobIn`: `rig`, `plan`, `n`, `strategy`, `material`,
        ...); the job as queued, with its `id` and the `scan_id` it will write."""
        return cast(dict[str, Any], self._call("POST", "/api/jobs", json=job))

    def estimate(self, **job: Any) -> dict[str, Any]:
        """What that job would take (`POST /api/jobs/estimate`: its duration and travel), without queueing it."""
        return cast(dict[str, Any], self._call("POST", "/api/jobs/estimate", json=job))

    def jobs(self, rig: str | None = None, state: list[str] | None = None, limit: int = 100) -> list[dict[str, Any]]:
        """The queue and the jobs that ran, newest first: of one `rig`, in the given `state`s, at most `limit`."""
        params: dict[str, Any] = {"limit": limit}
        if rig:
            params["rig"] = rig
        if state:
            params["state"] = state
        return cast(list[dict[str, Any]], self._call("GET", "/api/jobs", params=params))

    def job(self, job_id: int) -> dict[str, Any]:
        """One job: its state, `done` of `n`, its `error` if any, its scan."""
        return cast(dict[str, Any], self._call("GET", f"/api/jobs/{job_id}"))

    def act(self, job_id: int, action: str) -> dict[str, Any]:
        """`action` the job: "cancel", "pause" or "resume"; the job after it (a running job's pause or cancel
        answers once its sample in flight is stored, up to 15 s; `pausing` true if it is not yet)."""
        return cast(dict[str, Any], self._call("POST", f"/api/jobs/{job_id}/{action}"))

    # rigs
    def rigs(self) -> list[dict[str, Any]]:
        """The configured rigs: state (offline with the reason, idle, scanning, error, stopped), position, job."""
        return cast(list[dict[str, Any]], self._call("GET", "/api/rigs"))

    def stop(self, rig: str) -> dict[str, Any]:
        """Emergency stop of `rig`: its axes stop at once and its running job pauses; the rig is held until
        reset or homed."""
        return cast(dict[str, Any], self._call("POST", f"/api/rigs/{rig}/stop"))

    # archive
    def scans(self, **filters: Any) -> dict[str, Any]:
        """The archive, a page at a time (`GET /api/scans`: `q`, `rig`, `material`, `status`, `sort`, `limit`,
        `offset`, ...): `{"items", "total", "limit", "offset"}`."""
        return cast(dict[str, Any], self._call("GET", "/api/scans", params=filters))

    def scan(self, scan_id: int) -> dict[str, Any]:
        """One scan: its job, rig, material, plan, status and notes."""
        return cast(dict[str, Any], self._call("GET", f"/api/scans/{scan_id}"))

    def samples(self, scan_id: int) -> list[dict[str, Any]]:
        """The scan's samples in the order they were taken: directions, axes, exposures, registration."""
        return cast(list[dict[str, Any]], self._call("GET", f"/api/scans/{scan_id}/samples"))

    def download(self, scan_id: int, into: Path) -> Path:
        """The scan as a dataset folder under `into` (checksums verified); returns the folder."""
        into.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile() as tmp:
            try:
                with self.http.stream("GET", f"/api/scans/{scan_id}/export.zip") as r:
                    if not r.is_success:
                        r.read()
                        detail = r.json().get("detail", r.text) if r.content else r.reason_phrase
                        raise ClientError(r.status_code, str(detail))
                    for block in r.iter_bytes(1 << 20):
                        tmp.write(block)
            except httpx.HTTPError as e:
                raise ClientError(0, f"cannot reach the btfscan server at {self.server}: {e}") from None
            tmp.seek(0)
            with zipfile.ZipFile(tmp) as z:
                root = Path(z.namelist()[0]).parts[0]
                for name in z.namelist():
                    if Path(name).is_absolute() or ".." in Path(name).parts:
                        raise ClientError(0, f"the server sent a zip member outside the folder: {name!r}")
                z.extractall(into)
        folder = into / root
        manifest = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
        for s in manifest["samples"]:
            digest = hashlib.sha256((folder / s["image"]).read_bytes()).hexdigest()
            if s.get("sha256") and digest != s["sha256"]:
                raise ClientError(0, f"{folder / s['image']}: SHA-256 {digest} does not match the manifest's")
        return folder

    def import_scan(
        self, path: Path, material: str | None = None, notes: str = "", tags: list[str] | tuple[str, ...] = ()
    ) -> dict[str, Any]:
        """A dataset folder or zip (as `download` and `export.zip` give), or a Bonn database zip or folder, as a new
        scan of the server's archive (`POST /api/scans/import`, which checks every image); the new scan. A folder
        is zipped on the way, under its own name."""
        form = {"notes": notes, "tags": ",".join(tags), **({"material": material} if material else {})}
        with contextlib.ExitStack() as stack:
            upload: BinaryIO
            if path.is_dir():
                upload = stack.enter_context(tempfile.TemporaryFile())
                with zipfile.ZipFile(upload, "w", zipfile.ZIP_STORED) as z:  # EXR and JPEG are compressed already
                    for file in sorted(p for p in path.rglob("*") if p.is_file()):
                        z.write(file, Path(path.name) / file.relative_to(path))
                upload.seek(0)
                name = f"{path.name}.zip"
            else:
                upload = stack.enter_context(open(path, "rb"))
                name = path.name
            files = {"file": (name, upload, "application/zip")}
            return cast(dict[str, Any], self._call("POST", "/api/scans/import", data=form, files=files))

    # live events
    def events(self, job_id: int | None = None, after: int | None = None) -> Iterator[dict[str, Any]]:
        """The server's events (for one job: its whole history first), until the job ends. The key goes as the
        socket's first message (`auth=message`), not in its address, which proxies and logs keep."""
        from websockets.exceptions import ConnectionClosedError, InvalidStatus, WebSocketException
        from websockets.sync.client import connect

        parts = urlsplit(self.server)
        query: dict[str, Any] = {"auth": "message"}
        if job_id is not None:
            query["job"] = job_id
        if after is not None:
            query["after"] = after
        scheme = "wss" if parts.scheme == "https" else "ws"
        url = urlunsplit((scheme, parts.netloc, parts.path + "/api/events", urlencode(query), ""))
        try:
            with connect(url, open_timeout=10) as ws:
                ws.send(json.dumps({"key": self.key or None}))
                for raw in ws:
                    event = json.loads(raw)
                    yield event
                    if job_id is not None and event.get("kind") == "job" and event.get("state") in FINAL:
                        return
        except InvalidStatus as e:
            raise ClientError(e.response.status_code, "the server refused the event stream") from None
        except ConnectionClosedError as e:
            refused = e.rcvd is not None and e.rcvd.code in (4401, 4403)  # the key, after its first message
            if refused and e.rcvd is not None:
                raise ClientError(e.rcvd.code - 4000, f"the server refused the event stream: {e.rcvd.reason}") from None
            raise ClientError(0, f"the event stream from {self.server} failed: {e}") from None
        except (OSError, WebSocketException) as e:
            raise ClientError(0, f"the event stream from {self.server} failed: {e}") from None
