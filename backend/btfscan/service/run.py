"""One job on its rig: ask the sampler, move, capture, store, tell, publish; resumable after any crash.

Contract: `run_job` runs one claimed job to its end (or to a pause or cancel at a sample boundary) and returns
its state. Each image is on disk before its row is committed, its event is committed with the row, and a
fresh sampler is told the stored samples first, so a worker killed at any moment resumes with no sample lost
and none repeated. A retryable rig fault is retried (`samples.measure`) before the job fails; a rig fault holds
the rig in error until an operator resets it. A lost connection (the rig unplugged or powered off) pauses the
job with the reason and raises `RigDropped`, for the worker to take the rig again when it is back. Object
storage that does not answer pauses the job with the reason too (`StorageUnavailable`): nothing stored is lost.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable

from sqlalchemy.orm import Session, sessionmaker

from btfscan.geometry import Point
from btfscan.plans import Plan, bind, plan_from_json
from btfscan.reconstruction.quality import Estimate
from btfscan.rig.calibrate import CalibrationError
from btfscan.rig.errors import ConnectionLost, RigError
from btfscan.rig.rectify import Rectifier
from btfscan.rig.rig import Measurement, Rig
from btfscan.service.calibration import calibration_for
from btfscan.service.camera_mode import Developing, SampleFailed
from btfscan.service.eta import Pace, RigModel
from btfscan.service.events import publish
from btfscan.service.jobs import JobMoved, finish_scan, reserve_scan, set_state
from btfscan.service.rigs import hold
from btfscan.service.samples import Taken, landed, measure, store
from btfscan.service.visits import Visits, resumed
from btfscan.store.archive import Archive, ArchiveError
from btfscan.store.models import Job, JobState, RigRow, Scan, utcnow
from btfscan.store.states import FINAL
from btfscan.store.storage import StorageUnavailable

log = logging.getLogger(__name__)


def _scan_for(session: Session, job: Job, archive: Archive) -> Scan:
    """The job's scan, reserved when it was queued (or, for a job queued before scans were reserved, a new
    one), marked as begun; a folder left where it is to be written (a crashed import's) is moved aside first."""
    scan = job.scan if job.scan is not None else reserve_scan(session, job)
    if scan.status == "queued":
        aside = archive.make_room(scan.folder)
        if aside is not None:
            log.warning("job %s: %s had no row (a crashed import's?); moved to %s", job.id, scan.folder, aside)
        scan.status, scan.started_at = "running", utcnow()
    session.commit()
    return scan


class RigDropped(RuntimeError):
    """The rig's connection was lost during a job; the job is paused with the reason (this error's message)."""


async def run_job(
    sessions: sessionmaker[Session], rig: Rig, archive: Archive, job_id: int, retries: int = 2
) -> JobState:
    with sessions() as session:
        job = session.get(Job, job_id)
        if job is None:
            raise ValueError(f"no job {job_id}")
        run = _Run(sessions, session, rig, archive, job, _scan_for(session, job, archive), retries)
        if not await run.prepare():
            return job.state
        return await run.samples()


class _Run:
    """A job being run: its scan, plan and sampler, the sample being stored and those not yet told."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        session: Session,
        rig: Rig,
        archive: Archive,
        job: Job,
        scan: Scan,
        retries: int,
    ) -> None:
        self.sessions, self.session, self.rig, self.archive = sessions, session, rig, archive
        self.job, self.scan, self.retries = job, scan, retries
        self.pending: asyncio.Task[None] | None = None  # the previous sample's store
        self.untold: list[tuple[Point, asyncio.Future[Measurement]]] = []  # measured, not yet told to the sampler
        self.lock = asyncio.Lock()  # the rig: a sample measured again (camera mode) and the next move take turns
        self.developing = Developing(rig, self.lock, session, job, retries) if rig.raw else None
        self.reached: Estimate | None = None  # with a quality target: the estimate that reached it

    def fail(self, message: str) -> JobState:
        self.fail_job(message)
        finish_scan(self.session, self.scan, "failed", self.archive)
        return self.job.state

    def fail_job(self, message: str) -> None:
        """The job failed with `message`, unless it ended meanwhile (an operator's cancel stands)."""
        self._move_job(JobState.failed, message, lambda state: state in FINAL)

    def _move_job(self, to: JobState, message: str, stays: Callable[[JobState], bool]) -> None:
        """Set the job `to` with `message` over whatever state it is in now, unless `stays` says that state
        stands (an operator acted meanwhile): a write that lost to another is read again and tried again."""
        for _ in range(3):
            self.session.refresh(self.job)
            if stays(self.job.state):
                return
            with contextlib.suppress(JobMoved):  # paused or cancelled under us: read it again
                set_state(self.session, self.job, to, message)
                return
        raise JobMoved(self.job.id, self.job.state, to, self.job.state)

    async def prepare(self) -> bool:
        """The plan as this rig runs it, the sampler told the stored samples, the camera ready; False if the
        job failed on the way (the reason is on it)."""
        session, job, scan, rig = self.session, self.job, self.scan, self.rig
        self.path: Plan = bind(plan_from_json(job.plan), rig.kinematics)
        path = self.path
        try:
            stored = [(path.point(path.t_of(*s.directions())), s) for s in scan.samples]
        except ValueError as e:  # the rig's limits changed since the samples were taken
            self.fail(f"stored sample not on the plan as rig {rig.name} runs it: {e}")
            return False
        # building the sampler reads every stored image and compares them: off the event loop, so heartbeats
        # and the emergency stop are not kept waiting behind it
        self.visits: Visits = await asyncio.to_thread(
            resumed, job.strategy, path, job.n, rig, self.archive, scan.folder, stored, job.until
        )
        mount = getattr(rig.camera, "mount", None)  # a virtual camera renders the job's simulated material
        if mount is not None:
            try:
                mount(job.material)
            except ValueError as e:  # a family name that is none of it (a job queued before names were checked)
                self.fail(str(e))
                return False
        if rig.raw:  # camera mode: the rig's calibration makes the images
            try:
                scan.processing = await calibration_for(self.sessions, rig, self.archive)
            except (CalibrationError, RigError) as e:
                session.refresh(job)
                self.fail(str(e))
                return False
            session.commit()
            if isinstance(rig.processor, Rectifier):  # where this scan's samples found the plate, carried on
                rig.processor.begin(s.registration for s in scan.samples)
        self.order = len(scan.samples)
        rig_row = session.get(RigRow, rig.name)
        capture_s = rig_row.sample_s if rig_row is not None else None
        self.pace = Pace(RigModel.of_rig(rig), path, job.n, [s.captured_at for s in scan.samples], capture_s)
        return True

    async def samples(self) -> JobState:
        """Sample after sample until the plan or the budget is done, or the job is paused or cancelled."""
        session, job, scan = self.session, self.job, self.scan
        try:
            while True:
                stopped = await self._at_boundary()
                if stopped is not None:
                    return stopped
                point = await asyncio.to_thread(self.visits.next)
                if point is None:
                    break
                failed = await self._take(point)
                if failed is not None:
                    return failed
                if self.reached is not None:
                    break  # good enough: the point in flight is stored, nothing more is measured
            await landed(self.pending)
        except SampleFailed as e:
            with contextlib.suppress(SampleFailed):
                await landed(self.pending)
            session.rollback()
            self.fail_job(f"rig {self.rig.name}: {e}")
            finish_scan(session, scan, "failed", self.archive)
            return job.state
        except StorageUnavailable as e:  # the bucket does not answer: what is stored stays, the rest waits
            session.rollback()
            return self._archive_gone(str(e))
        except (OSError, ArchiveError) as e:  # the archive cannot take the image (disk full, permissions)
            session.rollback()
            self.fail_job(f"archive: storing sample {self.order} failed: {e}")  # not if it failed already
            finish_scan(session, scan, "failed", self.archive)
            return job.state
        finally:
            if self.pending is not None and not self.pending.done():
                await asyncio.shield(self.pending)
        while True:
            try:
                set_state(session, job, JobState.completed)
                break
            except JobMoved:  # paused or cancelled as the last sample landed: that, at this boundary
                stopped = await self._at_boundary()
                if stopped is not None:
                    return stopped
        finish_scan(session, scan, "completed", self.archive)
        return job.state

    async def _at_boundary(self) -> JobState | None:
        """A sample boundary: the job's state if it was paused or cancelled (the scan says so too), else None."""
        session, job, scan = self.session, self.job, self.scan
        session.refresh(job, ["state"])  # not the plan: the per-sample path is independent of its length
        if job.state is not JobState.running:
            await landed(self.pending)
            session.refresh(scan, ["status"])  # "pausing", if an operator paused it
            if job.state is JobState.cancelled:
                finish_scan(session, scan, "cancelled", self.archive)
            elif scan.status != "paused":
                if scan.status == "pausing":  # an operator's pause: the sample in flight is stored now
                    publish(session, "job", {"state": "paused", "settled": self.order}, job.id, job.rig)
                scan.status = "paused"
                session.commit()
            return job.state
        if scan.status != "running":
            scan.status = "running"
            session.commit()
        return None

    async def _take(self, point: Point) -> JobState | None:
        """Measure `point` and set its store going (the next batch decided meanwhile, if this point ends one);
        the job's state if the rig failed, else None."""
        visits, path, rig = self.visits, self.path, self.rig
        if visits.ends_batch():
            await self._tell_all()  # the next batch is decided from every sample before this one
        deciding = asyncio.to_thread(visits.decide_next, point) if visits.ends_batch() else None
        next_batch = asyncio.ensure_future(deciding) if deciding is not None else None  # while it is measured
        judging = asyncio.to_thread(visits.estimate) if visits.ends_batch() and self.job.until is not None else None
        quality = asyncio.ensure_future(judging) if judging is not None else None  # likewise
        t = path.t(point)
        light, view = path.directions(t)
        started = time.perf_counter()
        try:
            async with self.lock:
                m = await measure(self.session, rig, self.job, light, view, self.retries, self.developing is not None)
        except ConnectionLost as e:  # unplugged or powered off: the job waits for the rig, paused with the reason
            await landed(self.pending)
            raise RigDropped(self._dropped(f"{type(e).__name__}: {e}")) from None
        except RigError as e:
            await landed(self.pending)
            self.fail_job(f"rig {rig.name}: {e}")
            hold(self.session, rig.name, "error", f"{type(e).__name__}: {e}")
            finish_scan(self.session, self.scan, "failed", self.archive)
            return self.job.state
        await landed(self.pending)  # rows commit in order, each after its image is on disk
        captured, eta, spent = self.pace.measured(self.order, started, m.move_s)
        taken = Taken(self.order, t, light, view, m, captured, eta, spent)
        done: asyncio.Future[Measurement]
        if self.developing is not None:
            done = self.developing.start(self.order, m)
        else:
            done = asyncio.get_running_loop().create_future()
            done.set_result(m)
        self.pending = asyncio.create_task(store(self.sessions, self.scan, self.job, taken, done, self.archive))
        self.untold.append((point, done))
        self.order += 1
        if next_batch is not None:
            await next_batch  # the sampler is not to be told while it decides
        if quality is not None:
            self._judged(await quality)
        if not visits.can_defer():  # the next point depends on what this sample showed
            await self._tell_all()
        return None

    def _dropped(self, reason: str) -> str:
        """The job and its scan paused, saying why (the rig's connection is lost); the reason, for the worker to
        show on the rig."""
        self._pause(f"rig {self.rig.name} dropped out: {reason}; resume the job once the rig is back")
        return reason

    def _archive_gone(self, reason: str) -> JobState:
        """The job and its scan paused, saying why: the archive's storage did not take an image. Every committed
        row has its image; the sample whose image was not stored has no row, and is measured again on Resume."""
        return self._pause(f"archive: {reason}; resume the job once the archive answers again")

    def _pause(self, message: str) -> JobState:
        """The job paused with `message` (unless an operator ended or paused it meanwhile), and its scan too."""
        self._move_job(JobState.paused, message, lambda state: state is not JobState.running)
        if self.job.state is JobState.cancelled:
            finish_scan(self.session, self.scan, "cancelled", self.archive)
        elif self.scan.status != "paused":
            self.scan.status = "paused"
        self.session.commit()
        return self.job.state

    def _judged(self, estimate: Estimate | None) -> None:
        """Record a batch's estimate on the scan (and say so); the target reached, once every view of the layout
        has a sample, stops the scan after the point in flight."""
        until = self.job.until
        if estimate is None or until is None:
            return
        kept = [e for e in self.scan.estimates or [] if e.get("samples") != estimate.samples]  # resumed: once each
        self.scan.estimates = [*kept, estimate.as_json()]
        payload = {"state": self.job.state.value, "estimate": estimate.as_json(), "until": until}
        publish(self.session, "job", payload, self.job.id, self.job.rig)
        self.session.commit()
        if estimate.sphere >= until and estimate.views_measured:
            self.reached = estimate

    async def _tell_all(self) -> None:
        for p, fut in self.untold:
            told = await fut
            await asyncio.to_thread(self.visits.tell, p, told.image, told.axes)
        self.untold.clear()
