"""Jobs through the worker on SQLite and PostgreSQL: validation, queue order, a full scan in the archive,
pause and cancel at a sample boundary, rig failure, and resuming after a crash with nothing lost or repeated."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable
from datetime import timedelta
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from btfscan.dataset import load_dataset
from btfscan.geometry import InPlanePath
from btfscan.materials import Material
from btfscan.rig.camera import VirtualCamera
from btfscan.rig.errors import StageTimeout
from btfscan.rig.kinematics import Kinematics
from btfscan.rig.rig import Rig
from btfscan.rig.stage import SimulatedStage
from btfscan.service.jobs import JobInvalid, JobRequest, act, claim, submit, transition
from btfscan.service.rigs import RigTaken, take_rig
from btfscan.service.run import run_job
from btfscan.service.worker import RigWorker
from btfscan.store.archive import Archive, sha256_file
from btfscan.store.models import Event, Job, JobState, RigRow, Sample, utcnow

PLAN = InPlanePath(-30, 30, 2, -10).to_json()
KIN = Kinematics()


class Crash(BaseException):
    """Stands for the worker process dying (not a rig fault: nothing catches it)."""


def make_rig(
    fail_after: int | None = None,
    crash_after: int | None = None,
    during: dict[int, Callable[[], None]] | None = None,
    flaky: set[int] | None = None,
) -> Rig:
    """The simulated rig, with faults: a rig error or a crash after some samples, or `during[k]` called while
    sample k is being measured (an operator acting in the middle of a sample), or a timeout once at each
    sample in `flaky`."""
    stage = SimulatedStage(time_scale=0)
    rig = Rig("sim", stage, VirtualCamera(Material("green-resin", 16), stage, KIN), KIN, (0.001, 0.004, 0.016))
    real, count = rig.measure, [0]

    async def measure(light: Any, view: Any) -> Any:
        if during and count[0] in during:
            during[count[0]]()
        if flaky and count[0] in flaky:
            flaky.discard(count[0])
            raise StageTimeout("tilt: no reply within 0.5 s")
        if crash_after is not None and count[0] >= crash_after:
            raise Crash
        if fail_after is not None and count[0] >= fail_after:
            raise StageTimeout("pan: the move did not finish within 3 s; the stage is stopped")
        count[0] += 1
        return await real(light, view)

    rig.measure = measure  # type: ignore[method-assign]
    return rig


def new_job(sessions: sessionmaker[Session], n: int = 8, priority: int = 0, strategy: str = "adaptive") -> int:
    with sessions() as s:
        return submit(s, JobRequest("sim", PLAN, strategy, n, "green-resin", priority=priority), KIN).id


@pytest.mark.parametrize(
    ("change", "field", "message"),
    [
        ({"strategy": "best"}, "strategy", "one of adaptive, paper, uniform"),
        ({"n": 0}, "n", "between 1 and 31"),
        ({"n": 32}, "n", "between 1 and 31"),
        ({"plan": {"kind": "in-plane", "start": -30, "stop": 30, "resolution": 7}}, "plan", "whole number"),
        ({"plan": InPlanePath(-30, 30, 2, -3).to_json()}, "plan.light_offset", "must stay 5 deg from the camera"),
        ({"rig": "other"}, "rig", "the name of a configured rig"),
        *(
            ({"material": name}, "material", "SEED of random:SEED must be a whole number 0..4294967295")
            for name in ("random:null", "random:-4", "random:1.5", "random:", "random:99999999999999", "random: 7")
        ),
        ({"material": "random:007"}, "material", "written random:7, without leading zeros"),
    ],
)
def test_impossible_jobs_are_refused_naming_the_field(
    env: Any, change: dict[str, Any], field: str, message: str
) -> None:
    sessions, _ = env
    base = {"rig": "sim", "plan": PLAN, "strategy": "adaptive", "n": 8, "material": "green-resin"}
    with sessions() as s, pytest.raises(JobInvalid, match=message) as e:
        submit(s, JobRequest(**{**base, **change}), KIN)
    assert e.value.field == field
    with sessions() as s:
        assert s.scalars(select(Job)).all() == []  # nothing queued to fail later


def test_queue_is_fifo_within_priority_and_a_job_is_claimed_once(env: Any) -> None:
    sessions, _ = env
    first, second, urgent = new_job(sessions), new_job(sessions), new_job(sessions, priority=5)
    with sessions() as s:
        got = claim(s, "sim")
        assert got is not None
        assert got.id == urgent
        transition(got, JobState.completed)
        s.commit()
        assert [claim(s, "sim").id for _ in range(2)] == [first, first]  # a running job is resumed, not doubled
        assert claim(s, "other") is None
    assert second > first


def test_a_scan_runs_to_the_archive_with_matching_checksums(env: Any) -> None:
    sessions, archive = env
    job_id = new_job(sessions)
    with sessions() as s:
        claim(s, "sim")
    assert asyncio.run(run_job(sessions, make_rig(), archive, job_id)) is JobState.completed
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        samples = job.scan.samples
        assert [x.order for x in samples] == list(range(8))
        for x in samples:
            assert sha256_file(archive.resolve(f"{job.scan.folder}/{x.image}")) == x.sha256
        ds = load_dataset(archive.resolve(job.scan.folder))
        assert len(ds.samples) == 8
        events = s.scalars(select(Event).where(Event.job_id == job_id).order_by(Event.id)).all()
    assert [e.payload["done"] for e in events if e.kind == "sample"] == list(range(1, 9))
    assert [e.payload["state"] for e in events if e.kind == "job"] == ["queued", "running", "completed"]
    assert events[-2].payload["eta_s"] == 0.0


def test_a_crashed_worker_resumes_with_nothing_lost_or_repeated(env: Any) -> None:
    sessions, archive = env
    job_id = new_job(sessions, n=10)
    with sessions() as s:
        claim(s, "sim")
    with pytest.raises(Crash):
        asyncio.run(run_job(sessions, make_rig(crash_after=4), archive, job_id))
    with sessions() as s:
        assert s.get(Job, job_id).state is JobState.running  # type: ignore[union-attr]
        assert len(s.scalars(select(Sample)).all()) == 4
        resumed = claim(s, "sim")  # the restarted worker finds its job
        assert resumed is not None
        assert resumed.id == job_id
    assert asyncio.run(run_job(sessions, make_rig(), archive, job_id)) is JobState.completed
    with sessions() as s:
        samples = s.scalars(select(Sample).order_by(Sample.order)).all()
        assert [x.order for x in samples] == list(range(10))
        points = {(x.theta_l, x.phi_l, x.theta_v, x.phi_v) for x in samples}
        assert len(points) == 10  # no direction measured twice


def pauser(sessions: sessionmaker[Session], job_id: int) -> Callable[[], None]:
    """What an operator pressing Pause does: the job's state, in its own transaction."""

    def pause() -> None:
        with sessions() as s:
            job = s.get(Job, job_id)
            assert job is not None
            transition(job, JobState.paused)
            s.commit()

    return pause


def test_pause_and_cancel_act_at_the_next_sample_boundary(env: Any) -> None:
    sessions, archive = env
    job_id = new_job(sessions)
    with sessions() as s:
        claim(s, "sim")

    rig = make_rig(
        during={3: pauser(sessions, job_id)}
    )  # paused while the fourth sample is measured: that sample is kept
    assert asyncio.run(run_job(sessions, rig, archive, job_id)) is JobState.paused
    with sessions() as s:
        assert len(s.scalars(select(Sample)).all()) == 4
        job = s.get(Job, job_id)
        assert job is not None
        transition(job, JobState.running)
        s.commit()
    assert asyncio.run(run_job(sessions, make_rig(), archive, job_id)) is JobState.completed
    other = new_job(sessions)
    with sessions() as s:
        job = s.get(Job, other)
        assert job is not None
        transition(job, JobState.cancelled)
        s.commit()
        assert claim(s, "sim") is None


def test_an_operators_pause_says_pausing_until_the_sample_in_flight_is_stored(env: Any) -> None:
    """Pause in the middle of a sample: the job is paused at once and its scan "pausing" (the worker is still
    taking that sample), then "paused" with the sample stored, and the history says how many."""
    sessions, archive = env
    job_id = new_job(sessions)
    with sessions() as s:
        claim(s, "sim")
    seen: list[tuple[str, str, int]] = []

    def pause() -> None:
        with sessions() as s:
            job = act(s, job_id, JobState.paused, "operator-key", archive)
            assert job.scan is not None
            seen.append((job.state.value, job.scan.status, len(job.scan.samples)))

    assert asyncio.run(run_job(sessions, make_rig(during={3: pause}), archive, job_id)) is JobState.paused
    # asked while the fourth is measured (the third may still be being written): neither is counted yet
    assert [(state, status) for state, status, _ in seen] == [("paused", "pausing")]
    assert seen[0][2] < 4
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        assert (job.scan.status, len(job.scan.samples)) == ("paused", 4)
        settled = [e.payload for e in s.scalars(select(Event).where(Event.job_id == job_id)) if "settled" in e.payload]
        assert settled == [{"state": "paused", "settled": 4}]


def test_a_pause_whose_worker_is_gone_is_settled_by_the_next_worker(env: Any) -> None:
    """Paused while running but with no worker to reach the sample boundary (it was killed): the rig's next
    worker says "paused" between jobs; nothing is measured."""
    sessions, archive = env
    job_id = new_job(sessions)
    with sessions() as s:
        job = claim(s, "sim")
        assert job is not None
        assert job.scan is not None
        job.scan.status = "running"  # as its run begins; then the worker is killed
        s.commit()
        job = act(s, job_id, JobState.paused, "operator-key", archive)
        assert job.scan is not None
        assert job.scan.status == "pausing"
    asyncio.run(RigWorker(sessions, make_rig(), archive, poll_s=0.01).run(once=True))
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        assert (job.state, job.scan.status, len(job.scan.samples)) == (JobState.paused, "paused", 0)


def test_a_job_cancelled_before_its_worker_took_it_up_again_has_its_scan_closed(env: Any) -> None:
    """Paused, resumed and cancelled at once (before the worker's next claim): nobody runs it to a sample
    boundary, so the worker closes its scan between jobs, manifest and all."""
    sessions, archive = env
    job_id = new_job(sessions)
    with sessions() as s:
        claim(s, "sim")

    assert (
        asyncio.run(run_job(sessions, make_rig(during={2: pauser(sessions, job_id)}), archive, job_id))
        is JobState.paused
    )
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        transition(job, JobState.running)  # resumed ...
        transition(job, JobState.cancelled)  # ... and cancelled before any worker ran it again
        s.commit()
        assert job.scan is not None
        assert job.scan.status == "paused"
    asyncio.run(RigWorker(sessions, make_rig(), archive, poll_s=0.01).run(once=True))
    with sessions() as s:
        scan = s.get(Job, job_id).scan  # type: ignore[union-attr]
        assert scan is not None
        assert scan.status == "cancelled"
        assert scan.finished_at is not None
        assert len(load_dataset(archive.resolve(scan.folder)).samples) == 3  # the samples taken are kept


def run_failing(sessions: Any, archive: Archive, fail_after: int) -> int:
    """A claimed job run on a rig whose move after `fail_after` samples times out; the job's id."""
    job_id = new_job(sessions)
    with sessions() as s:
        claim(s, "sim")
    assert asyncio.run(run_job(sessions, make_rig(fail_after=fail_after), archive, job_id)) is JobState.failed
    return job_id


def test_a_rig_fault_fails_the_job_with_the_rigs_error(env: Any) -> None:
    sessions, archive = env
    job_id = run_failing(sessions, archive, 2)
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.error == "rig sim: pan: the move did not finish within 3 s; the stage is stopped"
        assert len(job.scan.samples) == 2  # type: ignore[union-attr]  # what was measured is kept


def test_a_fault_at_the_first_sample_fails_the_job_once_and_the_scan_is_a_dataset(env: Any) -> None:
    sessions, archive = env
    # before: the empty scan had no folder, its manifest failed with an OSError, and the worker crashed
    # failing the failed job a second time
    job_id = run_failing(sessions, archive, 0)
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        assert job.scan.status == "failed"
        assert (archive.resolve(job.scan.folder) / "manifest.json").is_file()
        failures = s.scalars(select(Event).where(Event.job_id == job_id, Event.kind == "job")).all()
        assert [e.payload["state"] for e in failures] == ["queued", "running", "failed"]


def test_a_timeout_is_retried_before_the_job_fails(env: Any) -> None:
    sessions, archive = env
    job_id = new_job(sessions, n=5)
    with sessions() as s:
        claim(s, "sim")
    assert asyncio.run(run_job(sessions, make_rig(flaky={1, 3}), archive, job_id)) is JobState.completed
    with sessions() as s:
        retries = s.scalars(select(Event).where(Event.kind == "retry").order_by(Event.id)).all()
        assert [e.payload["error"] for e in retries] == ["tilt: no reply within 0.5 s"] * 2
        assert len(s.scalars(select(Sample)).all()) == 5


def test_the_heartbeat_holds_a_rig_only_when_its_controller_stays_silent(env: Any) -> None:
    sessions, archive = env
    rig = make_rig()
    real, silent = rig.stage.status, [0]

    async def status() -> Any:
        if silent[0]:
            silent[0] -= 1
            raise StageTimeout("SHOT-304GS: 'Q:' failed after 3 tries: no reply within 1 s")
        return await real()

    rig.stage.status = status  # type: ignore[method-assign]
    worker = RigWorker(sessions, rig, archive, heartbeat_s=0.01)
    worker.connected = True  # as `run` leaves it once the rig is prepared
    take_rig(sessions, "sim", worker.identity)

    def state_after(failures: int) -> str | None:
        silent[0] = failures

        async def beat() -> None:
            task = asyncio.create_task(worker._beat())
            while silent[0]:
                await asyncio.sleep(0.005)
            await asyncio.sleep(0.05)
            task.cancel()

        asyncio.run(beat())
        with sessions() as s:
            row = s.get(RigRow, "sim")
            assert row is not None
            return row.state

    assert state_after(1) != "error"  # one lost reply: the rig is fine
    assert state_after(2) != "error"
    assert state_after(3) == "error"  # silent three polls in a row: a fault


def test_one_live_worker_per_rig(env: Any) -> None:
    sessions, _ = env
    take_rig(sessions, "sim", "hostA:1")
    with pytest.raises(RigTaken, match=r"rig sim is served by the worker hostA:1 \(heartbeat 0 s ago\)"):
        take_rig(sessions, "sim", "hostB:2")
    take_rig(sessions, "sim", "hostA:1")  # its own lease: renewed
    with sessions() as s:
        row = s.get(RigRow, "sim")
        assert row is not None
        row.seen_at = utcnow() - timedelta(seconds=11)  # hostA went silent
        s.commit()
    take_rig(sessions, "sim", "hostB:2")
    with sessions() as s:
        row = s.get(RigRow, "sim")
        assert row is not None
        row.worker = f"{socket.gethostname()}:999999"  # a worker of this machine that was killed
        row.seen_at = utcnow()
        s.commit()
    take_rig(sessions, "sim", "hostC:3")  # taken over at once: its process is gone


def test_a_worker_that_loses_its_rig_stops(env: Any) -> None:
    sessions, archive = env
    worker = RigWorker(sessions, make_rig(), archive, poll_s=0.01, heartbeat_s=0.05)

    async def main() -> None:
        running = asyncio.create_task(worker.run())
        await asyncio.sleep(0.3)
        with pytest.raises(RigTaken):
            take_rig(sessions, "sim", "elsewhere:1")  # the lease is fresh
        with sessions() as s:
            row = s.get(RigRow, "sim")
            assert row is not None
            row.worker = "elsewhere:1"  # an operator forced the rig over to another worker
            s.commit()
        await asyncio.wait_for(running, 5)

    asyncio.run(main())
    with sessions() as s:
        assert s.get(RigRow, "sim").worker == "elsewhere:1"  # type: ignore[union-attr]


def test_a_scan_shows_as_ended_only_once_its_manifest_is_written(env: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    sessions, archive = env
    job_id = new_job(sessions, n=3)
    with sessions() as s:
        claim(s, "sim")

    def full(scan: Any) -> None:
        raise OSError("No space left on device")

    monkeypatch.setattr(archive, "write_manifest", full)  # the manifest cannot be written at the scan's end
    with pytest.raises(OSError, match="No space left"):  # the worker stops; restarted, it resumes the job
        asyncio.run(run_job(sessions, make_rig(), archive, job_id))
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        assert job.scan.status == "running"  # not "completed" with no manifest (clients act on the status)
        assert job.state is JobState.running


@pytest.mark.parametrize(
    ("material", "rendered"),
    [("black-velvet", "black-velvet"), ("random:7", "random:7"), ("sample 3 from the shelf", "green-resin")],
)
def test_a_virtual_camera_renders_the_jobs_material_when_it_names_a_simulated_one(
    env: Any, material: str, rendered: str
) -> None:
    sessions, archive = env
    with sessions() as s:
        job_id = submit(s, JobRequest("sim", PLAN, "uniform", 3, material), KIN).id
        claim(s, "sim")
    rig = make_rig()  # configured with green-resin
    assert asyncio.run(run_job(sessions, rig, archive, job_id)) is JobState.completed
    with sessions() as s:
        scan = s.get(Job, job_id).scan  # type: ignore[union-attr]
        assert scan is not None
        assert scan.material == material
        ds = load_dataset(archive.resolve(scan.folder))
    for i, sample in enumerate(ds.samples):
        image = ds.image(i)
        off = {  # mean absolute difference from each material's render, relative to its mean
            name: float(np.mean(np.abs(image - truth)) / np.mean(truth))
            for name in ("black-velvet", "random:7", "green-resin")
            for truth in [Material(name, 16).render(sample.light, sample.view)]
        }
        assert off[rendered] < 0.1, f"sample {i}: {off}"
        assert all(off[rendered] < v / 3 for k, v in off.items() if k != rendered), f"sample {i}: {off}"


def test_a_queued_job_whose_family_name_is_none_of_the_family_fails_with_the_reason(env: Any) -> None:
    sessions, archive = env
    with sessions() as s:  # queued before names were checked: the row as an older server wrote it
        job = Job(rig="sim", plan=PLAN, strategy="uniform", n=3, material="random:-4")
        s.add(job)
        s.commit()
        job_id = job.id
        claim(s, "sim")
    assert asyncio.run(run_job(sessions, make_rig(), archive, job_id)) is JobState.failed
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        assert "SEED of random:SEED must be a whole number" in (job.error or "")
        assert job.scan.samples == []  # nothing rendered under that label
