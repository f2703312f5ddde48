"""A rig's calibration through the API: the newest in `GET /api/rigs`, its event in the rig's log in words."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy.orm import sessionmaker

from btfscan.rig.calibrate import Record
from btfscan.rig.optics import Lens, Plate, Pose
from btfscan.rig.rectify import Calibration
from btfscan.service.calibration import record
from btfscan.store.db import make_engine
from tests.api.conftest import Api


def a_record(made: str) -> Record:
    cal = Calibration(Lens(), Pose(), Pose(), {}, np.ones((2, 2), np.float32), np.eye(3), Plate())
    parts = {"camera": {"made": made, "summary": "f 2911.1 x 2906.1 px", "rms_px": 0.081}, "rig": {"rms_px": 0.46}}
    return Record("sim", cal, parts)


def test_a_rig_shows_its_newest_calibration_and_the_log_says_so(idle_api: Api) -> None:
    api, viewer = idle_api, idle_api.auth("viewer")
    rig = api.client.get("/api/rigs/sim", headers=viewer).json()
    assert rig["calibration"] is None
    assert rig["needs_calibration"] is False  # the test rig's virtual camera renders texture space
    engine = make_engine(api.settings.database_url)
    sessions = sessionmaker(engine, expire_on_commit=False)
    root = Path(api.settings.archive)
    for stamp in ("20261214T030000.000000Z", "20261214T040000.000000Z"):
        folder = root / "calibration" / "sim" / stamp
        folder.mkdir(parents=True)
        record(sessions, a_record(stamp), folder, root, "alice")
    record(sessions, a_record("again"), folder, root, "bob")  # the same folder again: one row
    engine.dispose()
    rig = api.client.get("/api/rigs/sim", headers=viewer).json()
    assert rig["calibration"]["folder"] == "calibration/sim/20261214T040000.000000Z"
    assert rig["calibration"]["by"] == "alice"
    assert rig["calibration"]["parts"]["camera"]["rms_px"] == 0.081
    log = api.client.get("/api/rigs/sim/events", headers=viewer)
    assert log.status_code == 200, log.text
    calibrated = [e for e in log.json() if e["kind"] == "calibration"]
    assert len(calibrated) == 2
    assert calibrated[0]["text"] == "rig sim calibrated: camera f 2911.1 x 2906.1 px"
