"""Camera-mode jobs through the worker: a simulated rig calibrates itself on first use, samples carry their
registration and the scan its processing, a failed registration is measured again once and then fails the job
with why, and a real camera with no calibration does not start a scan."""

from __future__ import annotations

import asyncio
import shutil
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from btfscan.dataset import load_dataset
from btfscan.exr import read_exr
from btfscan.geometry import InPlanePath
from btfscan.materials import Material
from btfscan.plans import bind, plan_from_json
from btfscan.rig.calibrate import STEPS, calibrate, latest, save
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.perspective import PerspectiveCamera
from btfscan.rig.rectify import RegistrationFailed
from btfscan.rig.rig import Rig
from btfscan.rig.stage import SimulatedStage
from btfscan.service.jobs import JobRequest, claim, submit
from btfscan.service.run import run_job
from btfscan.service.visits import Visits
from btfscan.store.models import CalibrationRow, Event, Job, JobState

KIN = Kinematics()
PLAN = InPlanePath(-40, 40, 2, -10).to_json()
EXPOSURES = (0.00025, 0.001, 0.004, 0.016, 0.064)
TEXELS = 64


def camera_rig() -> Rig:
    stage = SimulatedStage(time_scale=0)
    camera = PerspectiveCamera(Material("green-resin", TEXELS), stage, KIN)
    return Rig("sim", stage, camera, KIN, EXPOSURES, raw=True, texels=TEXELS)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rig = camera_rig()
    record = asyncio.run(calibrate(rig, STEPS, rig.camera.present))  # type: ignore[attr-defined]
    return save(record, tmp_path_factory.mktemp("calibrations"))


def with_calibration(archive: Any, calibrated: Path) -> None:
    target = archive.root / "calibration" / "sim" / calibrated.name
    shutil.copytree(calibrated, target)


def job(sessions: sessionmaker[Session], n: int = 5, material: str = "random:77") -> int:
    with sessions() as s:
        job_id = submit(s, JobRequest("sim", PLAN, "uniform", n, material), KIN).id
        claim(s, "sim")
        return job_id


def test_a_camera_mode_scan_stores_registered_images_and_its_processing(env: Any, calibrated: Path) -> None:
    sessions, archive = env
    with_calibration(archive, calibrated)
    job_id = job(sessions)
    assert asyncio.run(run_job(sessions, camera_rig(), archive, job_id)) is JobState.completed
    with sessions() as s:
        scan = s.get(Job, job_id).scan  # type: ignore[union-attr]
        assert scan is not None
        assert scan.processing is not None
        assert scan.processing["calibration"] == f"calibration/sim/{calibrated.name}"
        assert scan.processing["units"].startswith("reflectance factor")
        assert len(scan.processing["colour_matrix"]) == 3
        for sample in scan.samples:
            assert sample.registration is not None
            assert sample.registration["method"] == "markers"
            assert sample.registration["markers"] >= 8
            assert sample.registration["residual_texels"] < 0.5
        rows = s.scalars(select(CalibrationRow)).all()
        assert [r.folder for r in rows] == [f"calibration/sim/{calibrated.name}"]  # entered when first used
        ds = load_dataset(archive.resolve(scan.folder))
    assert ds.extra["processing"]["white_reference"] == 0.95
    assert ds.samples[0].extra["registration"]["method"] == "markers"
    assert ds.image(0).shape == (TEXELS, TEXELS, 3)


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_simulated_rig_calibrates_itself_on_first_use(env: Any) -> None:
    sessions, archive = env
    job_id = job(sessions, n=3)
    assert latest(archive.root, "sim") is None
    assert asyncio.run(run_job(sessions, camera_rig(), archive, job_id)) is JobState.completed
    folder = latest(archive.root, "sim")
    assert folder is not None
    with sessions() as s:
        row = s.scalars(select(CalibrationRow)).one()
        assert row.by == "worker (first use)"
        assert set(row.parts) == set(STEPS)
        states = [e.payload["state"] for e in s.scalars(select(Event).where(Event.kind == "calibration"))]
    assert states == ["calibrating", "calibrated"]


def failing(rig: Rig, sample: int, times: int) -> list[int]:
    """Make the processor refuse the frames of the `sample`-th processing call and of `times - 1` after it."""
    real, calls, failed = rig.develop, [0], []

    def develop(m: Any) -> Any:
        calls[0] += 1
        if calls[0] - 1 >= sample and len(failed) < times:
            failed.append(calls[0] - 1)
            raise RegistrationFailed("2 of the plate's markers found at view theta 12.0 deg")
        return real(m)

    rig.develop = develop  # type: ignore[method-assign]
    return failed


def test_a_failed_registration_is_measured_again_once(env: Any, calibrated: Path) -> None:
    sessions, archive = env
    with_calibration(archive, calibrated)
    job_id = job(sessions)
    rig = camera_rig()
    failed = failing(rig, sample=2, times=1)
    assert asyncio.run(run_job(sessions, rig, archive, job_id)) is JobState.completed
    assert failed == [2]
    with sessions() as s:
        scan = s.get(Job, job_id).scan  # type: ignore[union-attr]
        assert [x.order for x in scan.samples] == [0, 1, 2, 3, 4]  # type: ignore[union-attr]
        retries = [e.payload["error"] for e in s.scalars(select(Event).where(Event.kind == "retry"))]
    why = "2 of the plate's markers found at view theta 12.0 deg"
    assert retries == [f"sample 2: registration failed ({why}); measuring it again"]


def test_a_registration_failing_twice_fails_the_job_saying_why(env: Any, calibrated: Path) -> None:
    sessions, archive = env
    with_calibration(archive, calibrated)
    job_id = job(sessions)
    rig = camera_rig()
    failing(rig, sample=2, times=2)
    assert asyncio.run(run_job(sessions, rig, archive, job_id)) is JobState.failed
    with sessions() as s:
        j = s.get(Job, job_id)
        assert j is not None
        assert j.error is not None
        assert "sample 2: registration failed twice: 2 of the plate's markers found" in j.error
        assert j.scan is not None
        assert j.scan.status == "failed"
        assert [x.order for x in j.scan.samples] == [0, 1]  # what was measured before it is kept


class RealCamera:
    """A camera with raw frames and no way to present targets itself (a lab's camera)."""

    def __init__(self, inner: PerspectiveCamera) -> None:
        self.inner = inner

    async def capture(self, exposure: float) -> Any:
        return await self.inner.capture(exposure)


def refused(env: Any, rig: Rig) -> str:
    """The job's error when `rig` does not start it (and that its scan has no sample)."""
    sessions, archive = env
    job_id = job(sessions)
    assert asyncio.run(run_job(sessions, rig, archive, job_id)) is JobState.failed
    with sessions() as s:
        j = s.get(Job, job_id)
        assert j is not None
        assert j.scan is not None
        assert j.scan.samples == []
        return str(j.error)


def test_a_real_camera_without_a_calibration_does_not_start_a_scan(env: Any) -> None:
    rig = camera_rig()
    rig.camera = RealCamera(rig.camera)  # type: ignore[arg-type]
    assert refused(env, rig) == (
        "rig sim is not calibrated (its camera gives raw frames): run `btfscan calibrate all --rig sim` "
        "with the board, the plate and the chart at hand"
    )


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_camera_mode_hemisphere_scan_takes_the_points_it_would_if_told_at_once(env: Any, calibrated: Path) -> None:
    """Inside a batch the sampler is told after the next move has started; its decisions (at batch ends) must
    be the ones a sampler told at once makes from the same images."""
    sessions, archive = env
    with_calibration(archive, calibrated)
    rings = {"theta_step": 30, "theta_max": 60}
    plan_json = {"kind": "hemisphere", "lights": rings, "views": rings}
    n = 20  # a batch of 16 and part of the next
    with sessions() as s:
        job_id = submit(s, JobRequest("sim", plan_json, "adaptive", n, "random:77"), KIN).id
        claim(s, "sim")
    rig = camera_rig()
    assert asyncio.run(run_job(sessions, rig, archive, job_id)) is JobState.completed
    plan = bind(plan_from_json(plan_json), KIN)
    with sessions() as s:
        scan = s.get(Job, job_id).scan  # type: ignore[union-attr]
        stored = [
            (plan.pairs.index(x.directions()), read_exr(archive.resolve(f"{scan.folder}/{x.image}")), Axes(**x.axes))  # type: ignore[union-attr]
            for x in scan.samples  # type: ignore[union-attr]
        ]
    visits = Visits("adaptive", plan, n, KIN, rig.stage.config)
    for k, image, axes in stored:
        point = visits.next()
        assert point == (k,)
        if visits.ends_batch():
            visits.decide_next(point)
        visits.tell(point, image, axes)
    assert visits.next() is None


def test_a_calibration_for_other_exposures_does_not_start_a_scan(env: Any, calibrated: Path) -> None:
    with_calibration(env[1], calibrated)
    rig = camera_rig()
    rig.exposures = (0.001, 0.004)
    assert refused(env, rig) == (
        "rig sim exposes 1, 4 ms, but its dark frames were taken at 0.25, 1, 4, 16, 64 ms: run "
        "`btfscan calibrate dark --rig sim` (and flat) again"
    )
