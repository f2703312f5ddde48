"""The server's embedded rig workers, each in a process of its own (`btfscan serve`'s default): they run the
scans, end with the server even when it is SIGKILLed (the next server's worker takes the rig at once and the
job resumes), are started again when they die, not when they refuse to start, and stop at once when told to."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from sqlalchemy.orm import Session, sessionmaker

import btfscan.service.hosting as hosting
from btfscan.rig.config import load_config
from btfscan.service.rigs import _zombie, register_rig, take_rig
from btfscan.store.db import make_engine, upgrade
from btfscan.store.keys import create_key
from btfscan.store.models import Job, RigRow, Role
from tests.api.conftest import PLAN, RIGS, make_api
from tests.api.test_serve import EXE, free_port


def worker_pid(db_url: str, other_than: int | None = None, timeout: float = 30.0) -> int:
    """The pid of the process that holds rig sim's lease (waiting for one other than `other_than`)."""
    engine = make_engine(db_url)
    deadline = time.monotonic() + timeout
    try:
        while True:
            with Session(engine) as s:
                row = s.get(RigRow, "sim")
                worker = row.worker if row is not None else None
            if worker is not None:
                pid = int(worker.rpartition(":")[2])
                if pid != other_than and ended(pid) is False:
                    return pid
            assert time.monotonic() < deadline, f"no worker process took rig sim (lease: {worker})"
            time.sleep(0.05)
    finally:
        engine.dispose()


def ended(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return _zombie(pid)


def parent_of(pid: int) -> int:
    with open(f"/proc/{pid}/stat", "rb") as f:
        return int(f.read().rpartition(b")")[2].split()[1])


def wait_ended(pid: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not ended(pid):
        assert time.monotonic() < deadline, f"process {pid} still runs"
        time.sleep(0.05)


def samples_of(db_url: str, job_id: int) -> list[tuple[float, float]]:
    engine = make_engine(db_url)
    try:
        with Session(engine) as s:
            job = s.get(Job, job_id)
            assert job is not None
            assert job.scan is not None
            return [(x.theta_v, x.phi_v) for x in job.scan.samples]
    finally:
        engine.dispose()


def test_the_embedded_worker_runs_the_scans_in_a_process_of_its_own(db_url: str, tmp_path: Path) -> None:
    for api in make_api(db_url, tmp_path, worker_threads=False):
        assert api.client.get("/api/health").json()["workers"] == ["worker-sim"]
        job = api.submit(n=4).json()["id"]
        assert api.wait(job, "completed")["done"] == 4
        pid = worker_pid(db_url)
        assert pid != os.getpid()
        assert parent_of(pid) == os.getpid()
    wait_ended(pid, timeout=1.0)  # stopped with the server, not left behind


def test_a_worker_process_that_dies_is_started_again_and_resumes_its_job(
    db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(hosting, "RESTART_S", 0.1)
    for api in make_api(db_url, tmp_path, worker_threads=False, time_scale=0.05):
        job = api.submit(n=12).json()["id"]
        while api.client.get(f"/api/jobs/{job}", headers=api.auth("viewer")).json()["done"] < 2:
            time.sleep(0.05)
        first = worker_pid(db_url)
        os.kill(first, signal.SIGKILL)
        second = worker_pid(db_url, other_than=first)  # its lease taken over at once: the process is gone
        assert api.wait(job, "completed")["done"] == 12
        assert parent_of(second) == os.getpid()
    points = samples_of(db_url, job)
    assert len(points) == len(set(points)) == 12  # the sample cut short by the kill was measured once, later


def test_a_worker_that_refuses_to_start_is_not_started_again(
    db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    """Its rig served by another live worker (here: this test process holds the lease): exit 2, once."""
    monkeypatch.setattr(hosting, "RESTART_S", 0.1)
    upgrade(db_url)
    config = tmp_path / "held.toml"
    config.write_text(RIGS.format(time_scale=0), encoding="utf-8")
    engine = make_engine(db_url)
    sessions = sessionmaker(engine, expire_on_commit=False)
    register_rig(sessions, load_config(config)[0])
    holder = f"{socket.gethostname()}:{os.getpid()}"
    take_rig(sessions, "sim", holder)
    try:
        for api in make_api(db_url, tmp_path, worker_threads=False):
            said, deadline = "", time.monotonic() + 30
            while "is served by the worker" not in said:
                assert time.monotonic() < deadline, "the worker process did not refuse"
                time.sleep(0.1)
                said += capfd.readouterr().err
            time.sleep(1.0)  # ten restart delays
            said += capfd.readouterr().err
            assert said.count(f"is served by the worker {holder}") == 1, said
            with Session(engine) as s:
                row = s.get(RigRow, "sim")
                assert row is not None
                assert row.worker == holder
            assert api.client.get("/api/health").is_success
    finally:
        engine.dispose()


def wait_for_health(url: str) -> None:
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{url}/api/health").is_success:
                return
        except httpx.HTTPError:
            pass
        assert time.monotonic() < deadline, "the server did not come up"
        time.sleep(0.1)


@contextmanager
def serving(db_url: str, tmp_path: Path, config: Path) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [EXE, "serve", "--port", str(port), "--url", db_url, "--archive", str(tmp_path / "archive")]
    server = subprocess.Popen([*cmd, "--config", str(config), "--log-level", "warning"])
    try:
        wait_for_health(url)
        yield url, server
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
        server.wait(timeout=60)


def test_a_sigkilled_servers_worker_ends_with_it_and_the_next_server_resumes_the_job(
    db_url: str, tmp_path: Path
) -> None:
    upgrade(db_url)
    engine = make_engine(db_url)
    with Session(engine) as s:
        key = create_key(s, "operator", Role.operator)[1]
    engine.dispose()
    config = tmp_path / "rigs.toml"
    config.write_text(RIGS.format(time_scale=0.05), encoding="utf-8")
    headers = {"Authorization": f"Bearer {key}"}
    body = {"rig": "sim", "plan": PLAN, "strategy": "adaptive", "n": 12, "material": "green-resin"}
    with serving(db_url, tmp_path, config) as (url, server):
        job = httpx.post(f"{url}/api/jobs", json=body, headers=headers).json()["id"]
        while httpx.get(f"{url}/api/jobs/{job}", headers=headers).json()["done"] < 2:
            time.sleep(0.05)
        first = worker_pid(db_url)
        server.kill()
        server.wait(10)
        wait_ended(first)  # not left driving the rig alone
    with serving(db_url, tmp_path, config) as (url, _):
        worker_pid(db_url, other_than=first)  # at once: the dead worker's lease is no obstacle
        deadline = time.monotonic() + 60
        while (state := httpx.get(f"{url}/api/jobs/{job}", headers=headers).json())["state"] != "completed":
            assert time.monotonic() < deadline, f"the job did not resume: {state}"
            time.sleep(0.1)
    points = samples_of(db_url, job)
    assert len(points) == len(set(points)) == 12


def test_ctrl_c_at_the_servers_terminal_stops_its_worker_without_a_restart(db_url: str, tmp_path: Path) -> None:
    """A terminal's Ctrl-C goes to its whole process group: the server stops its worker itself."""
    upgrade(db_url)
    config = tmp_path / "rigs.toml"
    config.write_text(RIGS.format(time_scale=0), encoding="utf-8")
    port = free_port()
    cmd = [EXE, "serve", "--port", str(port), "--url", db_url, "--archive", str(tmp_path / "archive")]
    with open(tmp_path / "server.log", "w+b") as log:
        server = subprocess.Popen([*cmd, "--config", str(config)], stderr=log, start_new_session=True)
        try:
            pid = worker_pid(db_url)
            url = f"http://127.0.0.1:{port}"
            wait_for_health(url)
            assert os.getsid(pid) != os.getsid(server.pid)  # out of reach of the terminal's signals
            # a request under way: the server finishes it before it stops (up to its 5 s grace), and a worker
            # that took the Ctrl-C itself would have ended long before, looking like a failure
            pairs = [
                {"light": {"theta": 1 + k % 80, "phi": k / 30}, "view": {"theta": 40, "phi": 0}} for k in range(9000)
            ]
            body = {"rig": "sim", "plan": {"kind": "directions", "directions": pairs}, "n": 30, "material": "x"}
            slow = threading.Thread(target=lambda: httpx.post(f"{url}/api/jobs/estimate", json=body, timeout=60))
            slow.start()
            time.sleep(0.3)
            os.killpg(server.pid, signal.SIGINT)
            server.wait(60)
            slow.join()
        finally:
            if server.poll() is None:
                server.kill()
        log.seek(0)
        said = log.read().decode()
    wait_ended(pid)
    assert "starting it again" not in said
    assert "did not stop" not in said


def test_a_stopped_server_stops_its_worker_at_once_and_the_job_resumes_later(
    db_url: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A long job running: the worker is told to stop, stops its job (still running, resumed from its
    samples by the next server) and ends without being killed."""
    for api in make_api(db_url, tmp_path, worker_threads=False, time_scale=0.05):
        job = api.submit(n=100, plan={**PLAN, "resolution": 0.5}).json()["id"]
        while api.client.get(f"/api/jobs/{job}", headers=api.auth("viewer")).json()["done"] < 2:
            time.sleep(0.05)
        pid = worker_pid(db_url)
    assert ended(pid)
    assert "did not stop" not in caplog.text
    engine = make_engine(db_url)
    with Session(engine) as s:
        row = s.get(Job, job)
        assert row is not None
        assert row.state == "running"
    engine.dispose()
    assert 2 <= len(samples_of(db_url, job)) < 100
