"""`btfscan serve` as a real process on a real port, driven by the command-line client: keys, submit --wait,
jobs, download; an outdated schema is refused before the port is bound."""

from __future__ import annotations

import doctest
import os
import signal
import socket
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

import btfscan.client
from btfscan.client import Client, ClientError
from btfscan.dataset import load_dataset
from btfscan.store.db import upgrade
from tests.api.conftest import RIGS

EXE = str(Path(sys.executable).parent / "btfscan")


def run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=180, env=env)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Served:
    """A `btfscan serve` process: its URL; once stopped, its exit code and its log."""

    url: str
    returncode: int | None = None
    log: str = ""


@contextmanager
def served(db_url: str, tmp_path: Path, config: Path, log_level: str = "info") -> Iterator[Served]:
    """`btfscan serve` on a free port until its workers are up; stopped with SIGTERM afterwards."""
    port = free_port()
    cmd = [EXE, "serve", "--port", str(port), "--url", db_url, "--archive", str(tmp_path / "archive")]
    result = Served(f"http://127.0.0.1:{port}")
    with open(tmp_path / "server.log", "w+b") as log:
        server = subprocess.Popen([*cmd, "--config", str(config), "--log-level", log_level], stderr=log)
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if httpx.get(f"{result.url}/api/health").json()["workers"]:
                        break
                except httpx.HTTPError:
                    pass
                assert time.monotonic() < deadline, "the server did not come up"
                time.sleep(0.1)
            yield result
        finally:
            server.send_signal(signal.SIGTERM)
            result.returncode = server.wait(timeout=60)
            log.seek(0)
            result.log = log.read().decode()


def test_the_clients_documented_example_runs(db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The example at the top of `btfscan.client`, as a doctest against a live server."""
    upgrade(db_url)
    keyfile = tmp_path / "admin.key"
    assert run("keys", "--url", db_url, "ensure", "--file", str(keyfile)).returncode == 0
    config = tmp_path / "rigs.toml"
    config.write_text(RIGS.format(time_scale=0), encoding="utf-8")
    with served(db_url, tmp_path, config) as server:
        monkeypatch.setenv("BTFSCAN_SERVER", server.url)
        monkeypatch.setenv("BTFSCAN_KEY", keyfile.read_text().strip())
        monkeypatch.chdir(tmp_path)
        # an imported scan first, so the job's id (1) and its scan's (2) differ as they do in a lab's archive
        scan = tmp_path / "made"
        path = ["--start", "-30", "--stop", "30", "--resolution", "10"]
        assert run("simulate", "green-resin", str(scan), "--size", "16", *path).returncode == 0
        with zipfile.ZipFile(tmp_path / "made.zip", "w") as z:
            for f in sorted(scan.rglob("*")):
                z.write(f, Path("made") / f.relative_to(scan))
        imported = httpx.post(
            f"{server.url}/api/scans/import",
            files={"file": ("made.zip", (tmp_path / "made.zip").read_bytes(), "application/zip")},
            headers={"Authorization": f"Bearer {keyfile.read_text().strip()}"},
        )
        assert imported.status_code == 201, imported.text
        result = doctest.testmod(btfscan.client, optionflags=doctest.ELLIPSIS, raise_on_error=False, report=True)
    assert result.attempted >= 4
    assert result.failed == 0
    assert (tmp_path / "scans" / "scan000002").is_dir()


def test_serve_refuses_an_outdated_schema(tmp_path: Path) -> None:
    r = run("serve", "--url", f"sqlite:///{tmp_path / 'new.db'}", "--port", str(free_port()))
    assert r.returncode == 2
    assert "run `btfscan db upgrade`" in r.stderr


# the client's tour on the lab's shared database only (a minute per database): the embedded SQLite one is what
# the README's tour runs (tests/test_docs.py), and every route is tested on both by the API tests
@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_the_server_and_the_command_line_client(db_url: str, tmp_path: Path) -> None:
    upgrade(db_url)
    keyfile = tmp_path / "admin.key"
    made = run("keys", "--url", db_url, "ensure", "--file", str(keyfile))
    assert made.returncode == 0, made.stderr
    assert "made a local admin key" in made.stdout
    assert oct(keyfile.stat().st_mode & 0o777) == "0o600"
    assert "the local admin key is in" in run("keys", "--url", db_url, "ensure", "--file", str(keyfile)).stdout
    viewer = run("keys", "--url", db_url, "create", "--role", "viewer").stdout.strip().splitlines()[-1]
    operator = keyfile.read_text().strip()

    config = tmp_path / "rigs.toml"
    config.write_text(RIGS.format(time_scale=0), encoding="utf-8")
    with served(db_url, tmp_path, config) as server:
        assert httpx.get(f"{server.url}/api/health").json()["workers"] == ["worker-sim"]
        env = {**os.environ, "BTFSCAN_SERVER": server.url, "BTFSCAN_KEY": operator}
        path = ["--start", "-30", "--stop", "30", "--resolution", "2", "--light-offset", "-10"]
        done = run("submit", "--material", "green-resin", "-n", "4", *path, "--tag", "cli", "--wait", env=env)
        assert done.returncode == 0, done.stderr
        assert "job 1 is queued on rig sim" in done.stdout
        assert done.stdout.rstrip().endswith("job 1 completed; scan 1")
        bad = run("submit", "--material", "x", "-n", "99", *path, env=env)
        assert bad.returncode == 2
        assert "n: 99 is not allowed; between 1 and 31" in bad.stderr
        # an imported scan takes scan id 2, so from here on a job's id and its scan's differ
        got = run("download", "1", "--out", str(tmp_path / "first"), env=env)
        assert got.returncode == 0, got.stderr
        assert "scan 1 (job 1, green-resin, completed)" in got.stdout
        exported = httpx.get(f"{server.url}/api/scans/1/export.zip", headers={"Authorization": f"Bearer {operator}"})
        imported = httpx.post(
            f"{server.url}/api/scans/import",
            files={"file": ("scan.zip", exported.content, "application/zip")},
            data={"material": "copied-resin"},
            headers={"Authorization": f"Bearer {operator}"},
        )
        assert imported.status_code == 201, imported.text
        assert imported.json()["id"] == 2
        hemisphere = ["--plan", "rings:30,60"]
        done = run("submit", "--material", "green-resin", "-n", "5", *hemisphere, "--wait", env=env)
        assert done.returncode == 0, done.stderr
        assert "job 2 is queued on rig sim" in done.stdout
        assert "it writes scan 3" in done.stdout  # known at once: the scan is reserved with the job
        assert done.stdout.rstrip().endswith("job 2 completed; scan 3")
        bad = run("submit", "--material", "x", "-n", "5", "--until", "0.98", *path, env=env)
        assert bad.returncode == 2
        assert "until: 0.98 is not allowed; only with a hemisphere plan" in bad.stderr
        bad = run("submit", "--material", "x", "-n", "5", "--plan", "rings:30", env=env)
        assert bad.returncode == 2
        assert "--lights: 'rings:30' is not rings:THETA_STEP,THETA_MAX" in bad.stderr
        refused = run("submit", "--material", "x", *path, "--key", viewer, env=env)
        assert refused.returncode == 2
        assert "needs the operator role" in refused.stderr
        listed = run("jobs", env=env).stdout.splitlines()
        assert listed[0].split() == ["job", "scan", "state", "rig", "done", "material"]
        assert listed[1].split() == ["1", "1", "completed", "sim", "4/4", "green-resin"]
        assert listed[2].split() == ["2", "3", "completed", "sim", "5/5", "green-resin"]
        got = run("download", "--job", "2", "--out", str(tmp_path / "down"), env=env)
        assert got.returncode == 0, got.stderr
        assert "scan 3 (job 2, green-resin, completed)" in got.stdout
        assert len(load_dataset(tmp_path / "down" / "scan000003").samples) == 5
        got = run("download", "2", "--out", str(tmp_path / "down"), env=env)  # scan 2, and it says whose
        assert got.returncode == 0, got.stderr
        assert "scan 2 (imported, copied-resin, imported)" in got.stdout
        dataset = load_dataset(tmp_path / "down" / "scan000002")
        assert len(dataset.samples) == 4
        assert dataset.material == "copied-resin"
        both = run("download", "2", "--job", "2", env=env)
        assert both.returncode == 2
        assert "give a scan id, or --job N" in both.stderr
        assert "no job 9" in run("download", "--job", "9", env=env).stderr
        # moving scans: a downloaded folder, and a zip, imported with `btfscan import`
        moved = run("import", str(tmp_path / "down" / "scan000003"), "--tag", "moved", env=env)
        assert moved.returncode == 0, moved.stderr
        assert moved.stdout.strip().endswith("is scan 4 (green-resin, 5 samples, imported)")
        (tmp_path / "scan1.zip").write_bytes(exported.content)
        moved = run("import", str(tmp_path / "scan1.zip"), "--material", "zipped-resin", env=env)
        assert "is scan 5 (zipped-resin, 4 samples, imported)" in moved.stdout, moved.stderr
        with Client(server.url, operator) as c:
            assert c.scan(4)["tags"] == ["moved"]
        nothing = run("import", str(tmp_path / "nothing.zip"), env=env)
        assert nothing.returncode == 2
        assert "nothing.zip does not exist" in nothing.stderr
        (tmp_path / "not-a-zip.zip").write_text("text", encoding="utf-8")
        assert "neither a folder nor a zip" in run("import", str(tmp_path / "not-a-zip.zip"), env=env).stderr
        (tmp_path / "broken").mkdir()
        (tmp_path / "broken" / "manifest.json").write_text("{", encoding="utf-8")
        broken = run("import", str(tmp_path / "broken"), env=env)
        assert broken.returncode == 2
        assert "(HTTP 422)" in broken.stderr
        # -q: the number alone on stdout, for a script (job=$(btfscan submit -q ...)); --wait's words on stderr
        quiet = run("submit", "--material", "green-resin", "-n", "2", *path, "-q", "--wait", env=env)
        assert (quiet.returncode, quiet.stdout) == (0, "3\n"), quiet.stderr
        assert "job 3 completed; scan 6" in quiet.stderr
        quiet = run("download", "--job", "3", "--out", str(tmp_path / "quiet"), "-q", env=env)
        assert (quiet.returncode, quiet.stdout) == (0, f"{tmp_path / 'quiet' / 'scan000006'}\n"), quiet.stderr
        quiet = run("import", str(tmp_path / "scan1.zip"), "-q", env=env)
        assert (quiet.returncode, quiet.stdout) == (0, "7\n"), quiet.stderr
        # the client's key goes in the event socket's first message; a refused one is said as the server says it
        with Client(server.url, operator) as c:
            assert [e["state"] for e in c.events(1) if e["kind"] == "job"][-1] == "completed"
        with Client(server.url, "btf_" + "x" * 43) as c, pytest.raises(ClientError) as refused:
            next(iter(c.events(1)))
        assert (refused.value.status, refused.value.detail) == (
            401,
            "the server refused the event stream: the API key is not valid (unknown or revoked)",
        )
    assert server.returncode in (0, -signal.SIGTERM), server.log  # uvicorn re-raises the signal once shut down
    assert "Traceback" not in server.log
    assert "WebSocket /api/events?auth=message&job=1" in server.log  # the client's key is its first message
    assert operator not in server.log  # keys never reach the log
    assert viewer not in server.log
