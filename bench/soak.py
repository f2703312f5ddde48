"""Soak under faults: the server with two rigs on real wires, a SHOT-304GS simulator (TCP) and four AZ drivers
behind a Modbus TCP gateway, each injecting faults at random into 5 % of its exchanges (SHOT: dropped, garbled
or late replies; AZ: late replies, exception replies, alarms part-way through a move). Scans are queued on
both rigs; each rig's worker is a `btfscan worker` process, killed with SIGKILL at random moments and started
again at once (as a supervisor would). The soak acts as the operator: a rig held after a fault is reset.

At the end every scan must be completed, or failed with a reason that names the device and the command; the
stage must be standing still whenever a failure is seen; the archive must be consistent (the image files are
the rows, every checksum matches, no sample twice); nothing measured may be lost. Prints the figures.

    .venv/bin/python bench/soak.py [--scans 20] [--kills 2] [--rate 0.05] [--seed 1] [--postgres ADMIN_URL]

With --postgres the soak runs on a new database of that server (dropped afterwards); else on SQLite.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from btfscan.api.app import create_app
from btfscan.api.settings import Settings
from btfscan.rig.faults import RandomFaults
from btfscan.rig.sim_az import AZ_FAULTS, AzSimulator
from btfscan.rig.sim_shot import SHOT_FAULTS, ShotSimulator
from btfscan.store.db import make_engine, scratch_postgres, upgrade
from btfscan.store.keys import create_key
from btfscan.store.models import Role, Sample, Scan

EXE = str(Path(sys.executable).parent / "btfscan")
PLAN = {"kind": "in-plane", "start": -20, "stop": 20, "resolution": 2, "light_offset": -10}
# a failure's reason names the device and the command or operation that failed
DEVICE = re.compile(r"SHOT-304GS|AZ( \w+ \(id \d+\))?")
COMMAND = re.compile(r"'[A-Z!]:[^']*'|(read|write) 0x[0-9A-F]{4}")

RIGS = """
[[rig]]
name = "shot"
exposures_ms = [1, 4]
[rig.stage]
kind = "shot"
url = "socket://127.0.0.1:{shot}"
timeout = 0.3
rtscts = false
[rig.camera]
kind = "virtual"
material = "green-resin"
size = 16

[[rig]]
name = "az"
exposures_ms = [1, 4]
[rig.stage]
kind = "az"
url = "modbus-tcp://127.0.0.1:{az}"
timeout = 0.3
[rig.camera]
kind = "virtual"
material = "black-velvet"
size = 16
"""


@dataclass
class Figures:
    scans: int = 0
    completed: int = 0
    failed: int = 0
    samples: int = 0
    orphans: int = 0  # images a killed worker wrote but never committed, quarantined by the next one
    kills: int = 0
    restarts: int = 0
    resets: int = 0
    seconds: float = 0.0
    faults: dict[str, dict[str, int]] = field(default_factory=dict)
    exchanges: dict[str, int] = field(default_factory=dict)
    reasons: Counter[str] = field(default_factory=Counter)
    problems: list[str] = field(default_factory=list)

    def report(self) -> str:
        lines = [
            f"soak: {self.scans} scans on 2 rigs in {self.seconds:.0f} s: {self.completed} completed, "
            f"{self.failed} failed; {self.samples} samples stored, {self.orphans} uncommitted image(s) quarantined",
            f"  workers killed (SIGKILL) {self.kills} times, started again {self.restarts} times; "
            f"rigs reset after a fault {self.resets} times",
        ]
        for rig, faults in self.faults.items():
            shown = ", ".join(f"{k} {v}" for k, v in faults.items())
            lines.append(f"  {rig}: {self.exchanges.get(rig, 0)} exchanges, faults injected: {shown}")
        for reason, count in self.reasons.most_common():
            lines.append(f"  failed x{count}: {reason}")
        lines.append(
            "  checks: every scan ended with a reason, the stage stood still after every failure, the archive "
            "is consistent, nothing lost"
            if not self.problems
            else "  PROBLEMS:\n" + "\n".join(f"    - {p}" for p in self.problems)
        )
        return "\n".join(lines)


class Workers:
    """One `btfscan worker` process per rig, started again whenever it is gone."""

    def __init__(self, rigs: list[str], config: Path, url: str, archive: Path, logs: Path) -> None:
        self.rigs, self.config, self.url, self.archive, self.logs = rigs, config, url, archive, logs
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.started = Counter[str]()

    def start(self, rig: str) -> None:
        cmd = [EXE, "worker", "--rig", rig, "--config", str(self.config), "--url", self.url]
        cmd += ["--archive", str(self.archive), "--poll", "0.1"]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with open(self.logs / f"worker-{rig}.log", "ab") as log:  # the child has its own descriptor
            self.procs[rig] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        self.started[rig] += 1

    def supervise(self) -> int:
        """Start again every worker that has exited; returns how many were."""
        again = 0
        for rig in self.rigs:
            if rig not in self.procs or self.procs[rig].poll() is not None:
                self.start(rig)
                again += 1
        return again

    def kill(self, rig: str) -> None:
        self.procs[rig].send_signal(signal.SIGKILL)
        self.procs[rig].wait(10)

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


def _moving(device: ShotSimulator | AzSimulator) -> bool:
    return bool(device.motion.busy())


def soak(
    scans: int = 20,
    kills: int = 2,
    rate: float = 0.05,
    seed: int = 1,
    url: str | None = None,
    workdir: Path | None = None,
    time_scale: float = 0.05,
    timeout_s: float = 1500.0,
) -> Figures:
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # the simulator's own log of dropped connections
    rnd = random.Random(seed)
    work = workdir or Path(tempfile.mkdtemp(prefix="btfscan-soak-"))
    url = url or f"sqlite:///{work / 'soak.db'}"
    shot = ShotSimulator(time_scale=time_scale)
    az = AzSimulator(time_scale=time_scale)
    devices: dict[str, ShotSimulator | AzSimulator] = {"shot": shot, "az": az}
    config = work / "rigs.toml"
    config.write_text(RIGS.format(shot=shot.serve_tcp(), az=az.start(framing="tcp")), encoding="utf-8")
    shot.faults.chance, shot.faults.late_s = RandomFaults(SHOT_FAULTS, rate, seed), 0.5
    az.faults.chance, az.faults.late_s = RandomFaults(AZ_FAULTS, rate, seed + 1), 0.5
    upgrade(url)
    engine = make_engine(url)
    with Session(engine) as s:
        operator = create_key(s, "soak-operator", Role.operator)[1]
    settings = Settings(database_url=url, archive=work / "archive", config=config, workers=False, static=work / "x")
    workers = Workers(["shot", "az"], config, url, work / "archive", work)
    figures = Figures(scans=scans)
    began = time.monotonic()
    try:
        with TestClient(create_app(settings)) as client:
            auth = {"Authorization": f"Bearer {operator}"}
            workers.supervise()
            ids = []
            for i in range(scans):
                body = {"rig": ("shot", "az")[i % 2], "plan": PLAN, "n": 5 + i % 4, "material": "soak"}
                body["strategy"] = ("adaptive", "uniform", "paper")[i % 3]
                r = client.post("/api/jobs", json=body, headers=auth)
                r.raise_for_status()
                ids.append(r.json()["id"])
            planned = sum(5 + i % 4 for i in range(scans))  # kill after a random count of stored samples
            kill_at = sorted(rnd.randint(1, max(1, planned * 2 // 3)) for _ in range(kills))
            seen_failed: set[int] = set()
            while True:
                now = time.monotonic() - began
                jobs = {j["id"]: j for j in client.get("/api/jobs?limit=1000", headers=auth).json()}
                stored = sum(jobs[i]["done"] for i in ids)
                if kill_at and stored >= kill_at[0]:
                    kill_at.pop(0)
                    running = [j["rig"] for j in jobs.values() if j["state"] == "running"]
                    workers.kill(rnd.choice(running or ["shot", "az"]))  # mid-scan, when one is running
                    figures.kills += 1
                    time.sleep(rnd.uniform(0.0, 1.0))  # the supervisor notices a moment later
                figures.restarts += workers.supervise()
                for job_id in ids:
                    j = jobs[job_id]
                    if j["state"] == "failed" and job_id not in seen_failed:
                        seen_failed.add(job_id)
                        if _moving(devices[j["rig"]]):
                            figures.problems.append(f"job {job_id} failed and the {j['rig']} stage was still moving")
                for rig in ("shot", "az"):
                    state = client.get(f"/api/rigs/{rig}", headers=auth).json()["state"]
                    reset = state in ("error", "stopped") and client.post(f"/api/rigs/{rig}/reset", headers=auth)
                    if reset and reset.status_code == 200:
                        figures.resets += 1
                if all(jobs[i]["state"] in ("completed", "failed", "cancelled") for i in ids):
                    break
                if now > timeout_s:
                    stuck = [f"{i}: {jobs[i]['state']}" for i in ids if jobs[i]["state"] not in ("completed", "failed")]
                    figures.problems.append(f"not finished after {timeout_s:.0f} s: jobs {', '.join(stuck)}")
                    break
                time.sleep(0.2)
            figures.seconds = time.monotonic() - began
            _judge(figures, [jobs[i] for i in ids], engine, Path(settings.archive))
    finally:
        workers.stop()
        for name, device in devices.items():
            figures.faults[name] = dict(device.faults.chance.injected)
            figures.exchanges[name] = len(device.received) if isinstance(device, ShotSimulator) else device.requests
            device.close()
        engine.dispose()
    return figures


def _judge(figures: Figures, jobs: list[dict[str, Any]], engine: Any, archive: Path) -> None:
    for j in jobs:
        if j["state"] == "completed":
            figures.completed += 1
            if j["done"] != j["n"]:
                figures.problems.append(f"job {j['id']} completed with {j['done']} of {j['n']} samples")
        elif j["state"] == "failed":
            figures.failed += 1
            reason = j["error"] or ""
            if not DEVICE.search(reason) or not COMMAND.search(reason):
                figures.problems.append(f"job {j['id']} failed without naming device and command: {reason!r}")
            figures.reasons[_shape(reason)] += 1
        else:
            figures.problems.append(f"job {j['id']} ended {j['state']}")
    with Session(engine) as s:
        for scan in s.scalars(select(Scan)):
            folder = archive / scan.folder
            rows = list(s.scalars(select(Sample).where(Sample.scan_id == scan.id).order_by(Sample.order)))
            figures.samples += len(rows)
            if [r.order for r in rows] != list(range(len(rows))):
                figures.problems.append(f"scan {scan.id}: sample orders {[r.order for r in rows]}")
            points = {(r.theta_l, r.phi_l, r.theta_v, r.phi_v) for r in rows}
            if len(points) != len(rows):
                figures.problems.append(f"scan {scan.id}: a direction measured twice")
            files = sorted(p.relative_to(folder).as_posix() for p in (folder / "images").glob("*.exr"))
            if files != sorted(r.image for r in rows):
                figures.problems.append(f"scan {scan.id}: files {files} are not the rows {[r.image for r in rows]}")
            for r in rows:
                path = folder / r.image
                if path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() != r.sha256:
                    figures.problems.append(f"scan {scan.id}: {r.image} does not match its checksum")
            if (folder / "orphans").is_dir():  # written, killed before its row: kept aside, the sample measured again
                figures.orphans += len(os.listdir(folder / "orphans"))


def _shape(reason: str) -> str:
    """A failure reason with its numbers taken out, so like failures count together."""
    text = re.sub(r"\(got .*?\)|at Axes\(.*?\)|stopped at .*", "", reason)
    return re.sub(r"(?<![\w-])\d+(\.\d+)?(?![\w])", "N", text)[:160]


def main(argv: Iterator[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--kills", type=int, default=2)
    ap.add_argument("--rate", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--postgres", metavar="ADMIN_URL", help="a PostgreSQL server to make a scratch database on")
    a = ap.parse_args(list(argv) if argv is not None else None)
    if a.postgres:
        with scratch_postgres(a.postgres, "btfscan_soak") as url:
            figures = soak(a.scans, a.kills, a.rate, a.seed, url)
    else:
        figures = soak(a.scans, a.kills, a.rate, a.seed)
    from record import RESULTS, recorded  # bench/record.py (imported here: tests import this module as bench.soak)

    kind = "postgresql" if a.postgres else "sqlite"
    with recorded(f"soak-{kind}"):
        print(figures.report())
    out = RESULTS
    summary = {k: v for k, v in vars(figures).items() if k != "reasons"} | {"reasons": dict(figures.reasons)}
    (out / f"soak-{kind}.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    sys.exit(1 if figures.problems else 0)


if __name__ == "__main__":
    main()
