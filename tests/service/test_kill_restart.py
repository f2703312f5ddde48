"""Kill the worker process with SIGKILL in the middle of a scan, start it again: the scan completes with every
sample once (SQLite and PostgreSQL; an archive folder, and a bucket on an S3 server over HTTP)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import boto3
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from btfscan.geometry import InPlanePath
from btfscan.rig.kinematics import Kinematics
from btfscan.service.jobs import JobRequest, submit
from btfscan.store.db import make_engine, upgrade
from btfscan.store.models import Job, JobState, RigRow, Sample
from tests.conftest import Bucket

EXE = str(Path(sys.executable).parent / "btfscan")
CONFIG = """
[[rig]]
name = "slow"
exposures_ms = [1, 4]
[rig.stage]
kind = "simulated"
time_scale = 0.3
[rig.camera]
kind = "virtual"
material = "black-velvet"
size = 32
"""


RINGS = {"theta_step": 30.0, "theta_max": 60.0}
PLANS = {
    "in-plane": (InPlanePath(-40, 40, 2, -10).to_json(), 14),
    "hemisphere": ({"kind": "hemisphere", "lights": RINGS, "views": RINGS}, 20),  # killed inside its first batch
}


@pytest.mark.parametrize(("kind", "where"), [("in-plane", "folder"), ("hemisphere", "folder"), ("in-plane", "s3")])
def test_sigkill_mid_scan_then_restart(
    request: pytest.FixtureRequest, db_url: str, tmp_path: Path, kind: str, where: str
) -> None:
    plan, n = PLANS[kind]
    bucket: Bucket | None = request.getfixturevalue("s3") if where == "s3" else None  # its variables set for the worker
    archive = bucket.url if bucket is not None else str(tmp_path / "archive")
    upgrade(db_url)
    engine = make_engine(db_url)
    (tmp_path / "rig.toml").write_text(CONFIG)
    with Session(engine) as s:
        s.add(RigRow(name="slow", config={}))
        s.commit()
        job_id = submit(s, JobRequest("slow", plan, "adaptive", n, "velvet"), Kinematics()).id
    cmd = [
        EXE,
        "worker",
        "--rig",
        "slow",
        "--config",
        str(tmp_path / "rig.toml"),
        "--url",
        db_url,
        "--archive",
        archive,
        "--once",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    def stored() -> int:
        with Session(engine) as s:
            return int(s.scalar(select(func.count()).select_from(Sample)) or 0)

    worker = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 60
    while stored() < 4 and time.monotonic() < deadline:
        time.sleep(0.05)
    worker.send_signal(signal.SIGKILL)
    worker.wait(10)
    killed_at = stored()
    assert 4 <= killed_at < n

    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert "worker for rig slow:" in result.stdout
    with Session(engine) as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.state is JobState.completed
        samples = s.scalars(select(Sample).order_by(Sample.order)).all()
        assert [x.order for x in samples] == list(range(n))
        assert len({(x.theta_l, x.phi_l, x.theta_v, x.phi_v) for x in samples}) == n
        folder = job.scan.folder  # type: ignore[union-attr]
        if bucket is None:
            assert all((tmp_path / "archive" / folder / x.image).is_file() for x in samples)
        else:  # each row's image in the bucket, with its checksum, and no image there without a row
            client = boto3.client("s3", endpoint_url=bucket.server.endpoint)
            listed = client.list_objects_v2(Bucket=bucket.name, Prefix=f"lab/{folder}/images/")["Contents"]
            assert sorted(o["Key"] for o in listed) == [f"lab/{folder}/{x.image}" for x in samples]
            for x in samples:
                body = client.get_object(Bucket=bucket.name, Key=f"lab/{folder}/{x.image}")["Body"].read()
                assert hashlib.sha256(body).hexdigest() == x.sha256
    engine.dispose()
