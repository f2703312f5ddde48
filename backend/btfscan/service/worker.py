"""The worker: ask the sampler, move, capture, store, tell, publish; resumable after any crash.

Contract: `run_job` runs one claimed job to its end (or to a pause or cancel at a sample boundary). Each
image is on disk before its row is committed, its event is committed with the row, and a fresh sampler is
told the stored samples first, so a worker killed at any moment resumes with no sample lost and none
repeated. A retryable rig fault (a timeout, a lost connection) is retried before the job fails.

`RigWorker` owns one rig: it claims that rig's jobs one at a time, reports the rig's state and position
(its heartbeat, in the rigs table) and carries out the API's rig commands (stop at once, home, move, reset).
After a rig fault or an emergency stop the rig is held: no job starts until an operator resets or homes it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from btfscan.exr import read_exr
from btfscan.geometry import Direction, Point
from btfscan.imaging import Image, mean_luminance
from btfscan.plans import Plan, bind, plan_from_json
from btfscan.rig.calibrate import CalibrationError
from btfscan.rig.errors import ConnectionLost, RigError, StageTimeout
from btfscan.rig.kinematics import Axes, Kinematics, Unreachable
from btfscan.rig.rectify import RegistrationFailed
from btfscan.rig.rig import Measurement, Rig
from btfscan.rig.stage import AxisConfig
from btfscan.rig.travel import BATCH, travel_order
from btfscan.sampling import sampler_for
from btfscan.sampling.hemisphere import HemisphereSampler
from btfscan.service.calibration import calibration_for
from btfscan.service.eta import RigModel, estimate
from btfscan.service.events import publish
from btfscan.service.jobs import claim, close_cancelled, finish_scan, set_state
from btfscan.service.rigs import HELD, beat, take_rig
from btfscan.store.archive import Archive, ArchiveError
from btfscan.store.models import Job, JobState, RigCommand, RigRow, Sample, Scan, utcnow

RETRYABLE = (StageTimeout, ConnectionLost)
log = logging.getLogger(__name__)


def _scan_for(session: Session, job: Job, archive: Archive) -> Scan:
    if job.scan is not None:
        return job.scan
    scan = Scan(
        job=job,
        rig=job.rig,
        material=job.material,
        notes=job.notes,
        tags=list(job.tags),
        operator=job.operator,
        plan=job.plan,
        strategy=job.strategy,
        n=job.n,
        status="running",
        folder=f"pending-{job.id}",
        started_at=utcnow(),
    )
    session.add(scan)
    session.flush()
    scan.folder = archive.scan_folder(scan.id)
    session.commit()
    return scan


async def _measure(
    session: Session, rig: Rig, job: Job, light: Direction, view: Direction, retries: int, raw: bool = False
) -> Measurement:
    """The rig's measurement (with `raw`, only moved and exposed: `rig.develop` makes its image)."""
    for attempt in range(retries + 1):
        try:
            return await (rig.expose(light, view) if raw else rig.measure(light, view))
        except RETRYABLE as e:
            if attempt == retries:
                raise
            publish(session, "retry", {"attempt": attempt + 1, "of": retries, "error": str(e)}, job.id, rig.name)
            session.commit()
            await asyncio.sleep(0.2 * 2**attempt)
    raise AssertionError("unreachable")


@dataclass(frozen=True)
class _Taken:
    """A measured sample on its way to the archive."""

    order: int
    t: float
    light: Direction
    view: Direction
    m: Measurement
    captured_at: datetime
    eta_s: float
    sample_s: float | None  # time per sample besides the move, measured between the last two samples


class SampleFailed(RuntimeError):
    """A sample that could not be made into an image even when measured again; says which and why."""


class Developing:
    """Camera mode: a sample's raw frames made into its image in a thread while the rig moves on. A sample
    whose registration fails is measured again once (the rig taken under `lock`, so the move waits for the
    one in flight); failing again, `SampleFailed` names the sample and both reasons."""

    def __init__(self, rig: Rig, lock: asyncio.Lock, session: Session, job: Job, retries: int) -> None:
        self.rig, self.lock, self.session, self.job, self.retries = rig, lock, session, job, retries

    def start(self, order: int, raw: Measurement) -> asyncio.Task[Measurement]:
        return asyncio.create_task(self._develop(order, raw))

    async def _develop(self, order: int, raw: Measurement) -> Measurement:
        try:
            return await asyncio.to_thread(self.rig.develop, raw)
        except RegistrationFailed as first:
            async with self.lock:
                error = f"sample {order}: registration failed ({first}); measuring it again"
                publish(self.session, "retry", {"attempt": 1, "of": 1, "error": error}, self.job.id, self.rig.name)
                self.session.commit()
                try:
                    again = await _measure(self.session, self.rig, self.job, raw.light, raw.view, self.retries, True)
                except RigError as e:
                    raise SampleFailed(f"sample {order}: measuring it again failed: {e}") from e
            try:
                return await asyncio.to_thread(self.rig.develop, again)
            except RegistrationFailed as second:
                raise SampleFailed(f"sample {order}: registration failed twice: {first}; then: {second}") from second
        except (ValueError, RuntimeError) as e:  # a frame processing cannot use: the job stops with why
            raise SampleFailed(f"sample {order}: processing its frames failed: {e}") from e


async def _store(
    sessions: sessionmaker[Session],
    scan: Scan,
    job: Job,
    x: _Taken,
    developed: asyncio.Future[Measurement],
    archive: Archive,
) -> None:
    """Once the image is on disk (developed and written in threads while the next sample is measured), its row
    and its event, in one commit."""
    m = await developed
    x = _Taken(x.order, x.t, x.light, x.view, m, x.captured_at, x.eta_s, x.sample_s)
    name, digest = await asyncio.get_running_loop().run_in_executor(
        None, archive.write_image, scan.folder, x.order, m.image
    )
    sample = Sample(
        scan_id=scan.id,
        order=x.order,
        theta_l=x.light.theta,
        phi_l=x.light.phi,
        theta_v=x.view.theta,
        phi_v=x.view.phi,
        axes=x.m.axes.as_dict(),
        exposures=list(x.m.exposures),
        mean_luminance=mean_luminance(x.m.image),
        image=name,
        sha256=digest,
        captured_at=x.captured_at,
        registration=m.registration,
    )
    payload = {
        "scan": scan.id,
        "order": x.order,
        "t": x.t,
        "theta_l": x.light.theta,
        "phi_l": x.light.phi,
        "theta_v": x.view.theta,
        "phi_v": x.view.phi,
        "axes": sample.axes,
        "mean_luminance": sample.mean_luminance,
        "registration": m.registration,
        "done": x.order + 1,
        "of": job.n,
        "eta_s": x.eta_s,
    }
    with sessions() as s:
        s.add(sample)
        publish(s, "sample", payload, job.id, job.rig)
        row = s.get(RigRow, job.rig)
        if row is not None:
            if x.sample_s is not None:  # for the next job's estimate
                row.sample_s = x.sample_s if row.sample_s is None else 0.8 * row.sample_s + 0.2 * x.sample_s
            row.position, row.seen_at = sample.axes, utcnow()
        s.commit()


async def _landed(pending: asyncio.Task[None] | None) -> None:
    """Wait for the previous sample's store, even while being cancelled: a measured sample is never dropped."""
    if pending is not None:
        await asyncio.shield(pending)


class Visits:
    """The points to measure next. A 1-D sampler is asked one at a time. A 4-D one (a hemisphere plan) is asked
    BATCH at a time and each batch is visited in the order that travels least (`rig.travel`) from where the
    stage was when the batch began (the previous sample's axes; the rest pose for the first): the order changes
    how long the stage moves, never which points are taken. Batch b + 1 is decided while the last point of
    batch b is measured (`decide_next`), off the critical path of the next move: from the samples before that
    point, with that point taken as told without news.

    Built from the stored samples (a sampler's whole state is what it was told) by the same rules, so a job
    resumed after a crash takes the same points in the same order as one never stopped: the batch in flight is
    asked again of a sampler told only what its decision knew, ordered again from where it began, and its
    stored points are not visited again."""

    def __init__(
        self,
        strategy: str,
        path: Plan,
        n: int,
        kinematics: Kinematics,
        config: dict[str, AxisConfig],
        stored: Sequence[tuple[Point, Image, Axes]] = (),
        batch: int = BATCH,
    ) -> None:
        self.path, self.sampler = path, sampler_for(strategy, path, n)
        self.kinematics, self.config = kinematics, config
        self.batched = self.sampler if isinstance(self.sampler, HemisphereSampler) and batch > 1 else None
        self.batch = batch
        self.pending: list[Point] = []  # the rest of the batch in flight, in visiting order
        self.upcoming: list[Point] | None = None  # the next batch, once decided
        self.here = Axes()  # the axes of the last sample told
        if self.batched is None:
            for point, image, axes in stored:
                self.tell(point, image, axes)
            return
        current = len(stored) // batch  # the batch in flight (or about to start)
        cut = max(current * batch - 1, 0)  # what its decision knew: the samples before its predecessor's last
        for point, image, axes in stored[:cut]:
            self.tell(point, image, axes)
        if stored:
            self.upcoming = self.batched.ask_batch(batch, [p for p, _, _ in stored[cut : cut + 1]] if current else [])
        for point, image, axes in stored[cut:]:
            self.tell(point, image, axes)
        taken = {p for p, _, _ in stored[current * batch :]}
        if taken and self.upcoming is not None:  # stopped inside the batch: the rest of it, in its order
            began = stored[current * batch - 1][2] if current else Axes()
            self.pending = [p for p in self._ordered(self.upcoming, began) if p not in taken]
            self.upcoming = None

    def next(self) -> Point | None:
        """The next point to measure."""
        if self.batched is None:
            return self.sampler.ask()
        if not self.pending:
            batch = self.upcoming if self.upcoming is not None else self.batched.ask_batch(self.batch)
            self.pending, self.upcoming = self._ordered(batch, self.here), None
            if not self.pending:
                return None
        return self.pending.pop(0)

    def _ordered(self, batch: list[Point], began: Axes) -> list[Point]:
        poses, errors = self.kinematics.inverse_many([self.path.directions(self.path.t(p)) for p in batch], began)
        if any(errors):  # a bound plan has only reachable pairs; if not, the move will say why
            return list(batch)
        return [batch[k] for k in travel_order(self.config, poses, began)]

    def can_defer(self) -> bool:
        """Whether the next point is chosen already, so the samples taken may be told later (camera mode)."""
        return self.batched is not None and bool(self.pending)

    def ends_batch(self) -> bool:
        """Whether the point just given was its batch's last (so the next batch may be decided now)."""
        return self.batched is not None and not self.pending

    def decide_next(self, in_flight: Point) -> None:
        """The next batch, while `in_flight` (the batch's last point) is measured: the sampler is idle then."""
        if self.batched is not None:
            self.upcoming = self.batched.ask_batch(self.batch, [in_flight])

    def tell(self, point: Point, image: Image, axes: Axes) -> None:
        self.sampler.tell(point, image)
        self.here = axes


def _resumed(
    strategy: str, path: Plan, n: int, rig: Rig, archive: Archive, folder: str, stored: list[tuple[Point, Sample]]
) -> Visits:
    """What to visit next, from the stored samples (their images read back from the archive)."""
    told = [(p, read_exr(archive.resolve(f"{folder}/{s.image}")), Axes(**s.axes)) for p, s in stored]
    return Visits(strategy, path, n, rig.kinematics, rig.stage.config, told)


async def run_job(
    sessions: sessionmaker[Session], rig: Rig, archive: Archive, job_id: int, retries: int = 2
) -> JobState:
    with sessions() as session:
        job = session.get(Job, job_id)
        if job is None:
            raise ValueError(f"no job {job_id}")
        scan = _scan_for(session, job, archive)
        path = bind(plan_from_json(job.plan), rig.kinematics)
        try:
            stored = [(path.point(path.t_of(*s.directions())), s) for s in scan.samples]
        except ValueError as e:  # the rig's limits changed since the samples were taken
            set_state(session, job, JobState.failed, f"stored sample not on the plan as rig {rig.name} runs it: {e}")
            finish_scan(session, scan, "failed", archive)
            return job.state
        # building the sampler reads every stored image and compares them: off the event loop, so heartbeats
        # and the emergency stop are not kept waiting behind it
        visits = await asyncio.to_thread(_resumed, job.strategy, path, job.n, rig, archive, scan.folder, stored)
        mount = getattr(rig.camera, "mount", None)  # a virtual camera renders the job's simulated material
        if mount is not None:
            mount(job.material)
        if rig.raw:  # camera mode: the rig's calibration makes the images
            try:
                scan.processing = await calibration_for(sessions, rig, archive)
            except (CalibrationError, RigError) as e:
                session.refresh(job)
                set_state(session, job, JobState.failed, str(e))
                finish_scan(session, scan, "failed", archive)
                return job.state
            session.commit()
        order = len(scan.samples)
        model, stamps = RigModel.of_rig(rig), [s.captured_at for s in scan.samples]
        rig_row = session.get(RigRow, rig.name)
        capture_s = rig_row.sample_s if rig_row is not None else None
        pending: asyncio.Task[None] | None = None
        last: tuple[float, float] | None = None  # (start, move seconds) of the previous sample
        lock = asyncio.Lock()  # the rig: a sample measured again (camera mode) and the next move take turns
        developing = Developing(rig, lock, session, job, retries) if rig.raw else None
        untold: list[tuple[Point, asyncio.Future[Measurement]]] = []  # measured, not yet told to the sampler

        async def tell_all() -> None:
            for p, fut in untold:
                told = await fut
                await asyncio.to_thread(visits.tell, p, told.image, told.axes)
            untold.clear()

        try:
            while True:
                session.refresh(job, ["state"])  # not the plan: the per-sample path is independent of its length
                if job.state is not JobState.running:  # paused or cancelled: stop at this sample boundary
                    await _landed(pending)
                    if job.state is JobState.cancelled:
                        finish_scan(session, scan, "cancelled", archive)
                    elif scan.status != "paused":
                        scan.status = "paused"
                        session.commit()
                    return job.state
                if scan.status != "running":
                    scan.status = "running"
                    session.commit()
                point = await asyncio.to_thread(visits.next)
                if point is None:
                    break
                if visits.ends_batch():
                    await tell_all()  # the next batch is decided from every sample before this one
                deciding = asyncio.to_thread(visits.decide_next, point) if visits.ends_batch() else None
                next_batch = asyncio.ensure_future(deciding) if deciding is not None else None  # while it is measured
                t = path.t(point)
                light, view = path.directions(t)
                started = time.perf_counter()
                try:
                    async with lock:
                        m = await _measure(session, rig, job, light, view, retries, raw=developing is not None)
                except RigError as e:
                    await _landed(pending)
                    session.refresh(job)
                    set_state(session, job, JobState.failed, f"rig {rig.name}: {e}")
                    _hold(session, rig.name, "error", f"{type(e).__name__}: {e}")
                    finish_scan(session, scan, "failed", archive)
                    return job.state
                await _landed(pending)  # rows commit in order, each after its image is on disk
                stamps.append(utcnow())
                eta = estimate(model, path, job.n, job.n - order - 1, stamps, capture_s)
                spent = None if last is None else started - last[0] - last[1]
                taken = _Taken(order, t, light, view, m, stamps[-1], eta, spent)
                done: asyncio.Future[Measurement]
                if developing is not None:
                    done = developing.start(order, m)
                else:
                    done = asyncio.get_running_loop().create_future()
                    done.set_result(m)
                pending = asyncio.create_task(_store(sessions, scan, job, taken, done, archive))
                untold.append((point, done))
                last = (started, m.move_s)
                order += 1
                if next_batch is not None:
                    await next_batch  # the sampler is not to be told while it decides
                if not visits.can_defer():  # the next point depends on what this sample showed
                    await tell_all()
            await _landed(pending)
        except SampleFailed as e:
            with contextlib.suppress(SampleFailed):
                await _landed(pending)
            session.rollback()
            session.refresh(job)
            if job.state in (JobState.running, JobState.paused):
                set_state(session, job, JobState.failed, f"rig {rig.name}: {e}")
            finish_scan(session, scan, "failed", archive)
            return job.state
        except (OSError, ArchiveError) as e:  # the archive cannot take the image (disk full, permissions)
            session.rollback()
            session.refresh(job)
            if job.state in (JobState.running, JobState.paused):  # not if it failed already, and this is why
                set_state(session, job, JobState.failed, f"archive: storing sample {order} failed: {e}")
            finish_scan(session, scan, "failed", archive)
            return job.state
        finally:
            if pending is not None and not pending.done():
                await asyncio.shield(pending)
        set_state(session, job, JobState.completed)
        finish_scan(session, scan, "completed", archive)
        return job.state


def _hold(session: Session, rig: str, state: str, message: str) -> None:
    row = session.get(RigRow, rig)
    if row is not None:
        row.state, row.message, row.seen_at = state, message, utcnow()
        publish(session, "rig", {"state": state, "message": message}, None, rig)
    session.commit()


class RigWorker:
    """One rig's worker: its jobs one at a time, its heartbeat and the commands the API sends it."""

    SILENT_BEATS = 3  # status polls that must fail in a row before the heartbeat holds the rig in error

    def __init__(
        self,
        sessions: sessionmaker[Session],
        rig: Rig,
        archive: Archive,
        poll_s: float = 1.0,
        heartbeat_s: float = 1.0,
        command_poll_s: float = 0.1,
        retries: int = 2,
        report: Callable[[str], None] = log.warning,
    ) -> None:
        self.sessions, self.rig, self.archive = sessions, rig, archive
        self.poll_s, self.heartbeat_s, self.command_poll_s, self.retries = poll_s, heartbeat_s, command_poll_s, retries
        self.identity = f"{socket.gethostname()}:{os.getpid()}"
        self.report = report  # where the start-up reconciliation of the rig's scans is said
        self.current: asyncio.Task[JobState] | None = None
        self.current_job: int | None = None
        self.manual: asyncio.Task[None] | None = None  # a home or move command being carried out
        self.halting = False  # an emergency stop is under way: no job may be claimed until the rig is held
        self._stopping = asyncio.Event()

    def stop(self) -> None:
        self._stopping.set()

    @property
    def stopping(self) -> bool:
        return self._stopping.is_set()

    async def pause(self, seconds: float) -> None:
        """Wait `seconds`, or less if the worker is told to stop meanwhile."""
        with contextlib.suppress(TimeoutError):  # asyncio.timeout: wait_for can swallow a cancel on 3.11
            async with asyncio.timeout(seconds):
                await self._stopping.wait()

    async def run(self, once: bool = False) -> None:
        """Until `stop()` (or, with `once`, until no job is waiting): claim and run jobs, beat, obey commands."""
        take_rig(self.sessions, self.rig.name, self.identity)  # RigTaken if another live worker has it
        with self.sessions() as s:  # the rig's scans, now that no other process writes them
            self.report(f"worker for rig {self.rig.name}: {self.archive.reconcile(s, rig=self.rig.name)}")
            row = s.get(RigRow, self.rig.name)
            if row is not None and row.state not in HELD:
                row.state, row.message = "idle", None
                s.commit()
        await self.rig.prepare()
        helpers = [asyncio.create_task(self._beat()), asyncio.create_task(self._obey())]
        try:
            await self._jobs(once)
        finally:
            if self.manual is not None:
                helpers.append(self.manual)
            for h in helpers:
                h.cancel()
            for h in helpers:
                with contextlib.suppress(asyncio.CancelledError):
                    await h
            with self.sessions() as s:
                row = s.get(RigRow, self.rig.name)
                if row is not None and row.worker == self.identity:
                    row.worker = None
                    if row.state not in HELD:
                        row.state = "offline"
                    s.commit()

    def _held(self) -> bool:
        with self.sessions() as s:
            row = s.get(RigRow, self.rig.name)
            return row is not None and row.state in HELD

    async def _jobs(self, once: bool) -> None:
        while not self._stopping.is_set():
            job = None
            if not self.halting and not self._held() and not self._manual_busy():
                with self.sessions() as s:
                    close_cancelled(s, self.rig.name, self.archive)  # cancelled before this worker took it up
                    job = claim(s, self.rig.name)
            if job is None:
                if once:
                    return
                await self.pause(self.poll_s)
                continue
            self.current_job = job.id
            self.current = asyncio.create_task(run_job(self.sessions, self.rig, self.archive, job.id, self.retries))
            with contextlib.suppress(asyncio.CancelledError):
                await self.current
            self.current, self.current_job = None, None

    async def _beat(self) -> None:
        failed = 0  # status polls failed in a row: one lost reply is not a rig fault, a silent controller is
        while True:
            try:
                status = await self.rig.stage.status()
                position = status.position.as_dict()
                message = status.alarm or (f"limit sensor on {', '.join(status.limits)}" if status.limits else None)
                failed = 0
            except RigError as e:
                failed += 1
                position = None
                message = f"{type(e).__name__}: {e}" if failed >= self.SILENT_BEATS else None
            with self.sessions() as s:
                if not beat(s, self.rig.name, self.identity):
                    log.error("rig %s was taken over by another worker; this one stops", self.rig.name)
                    s.rollback()
                    self.stop()
                    if self.current is not None:
                        self.current.cancel()
                    return
                row = s.get(RigRow, self.rig.name)
                if row is not None:
                    if position is not None:
                        row.position = position
                    if message is not None and row.state not in HELD:
                        row.state, row.message = "error", message
                        publish(s, "rig", {"state": "error", "message": message}, None, self.rig.name)
                s.commit()
            await asyncio.sleep(self.heartbeat_s)

    async def _obey(self) -> None:
        """Carry out the API's commands: a stop at once, whatever is going on; others one at a time, in order."""
        while True:
            with self.sessions() as s:
                pending = s.scalars(
                    select(RigCommand)
                    .where(RigCommand.rig == self.rig.name, RigCommand.state == "pending")
                    .order_by(RigCommand.kind != "stop", RigCommand.id)
                ).all()
            for command in pending:
                if command.kind != "stop" and self._manual_busy():
                    break
                if not self._take_command(command.id):
                    continue  # expired: the API stopped waiting for it
                if command.kind == "stop":
                    await self._run_command(command)
                else:
                    self.manual = asyncio.create_task(self._run_command(command))
            await asyncio.sleep(self.command_poll_s)

    def _manual_busy(self) -> bool:
        return self.manual is not None and not self.manual.done()

    async def _run_command(self, command: RigCommand) -> None:
        try:
            result = await self._carry_out(command)
        except (RigError, Unreachable, ValueError, TypeError, KeyError) as e:
            self._close_command(command.id, None, f"{type(e).__name__}: {e}")
        except asyncio.CancelledError:
            self._close_command(command.id, None, "cancelled by an emergency stop")
            raise
        else:
            self._close_command(command.id, result, None)

    def _take_command(self, command_id: int) -> bool:
        with self.sessions() as s:
            result = s.execute(
                update(RigCommand)
                .where(RigCommand.id == command_id, RigCommand.state == "pending")
                .values(state="running")
            )
            taken = getattr(result, "rowcount", 0)
            s.commit()
            return bool(taken)

    def _close_command(self, command_id: int, result: dict[str, Any] | None, error: str | None) -> None:
        with self.sessions() as s:
            c = s.get(RigCommand, command_id)
            if c is not None:
                c.state, c.result, c.error, c.done_at = ("failed" if error else "done"), result, error, utcnow()
                s.commit()

    async def _carry_out(self, command: RigCommand) -> dict[str, Any]:
        if command.kind == "stop":
            return await self._emergency_stop(command.by)
        if self.current is not None and not self.current.done():
            raise ValueError(f"rig {self.rig.name} is running job {self.current_job}; pause or cancel it first")
        if command.kind == "reset":
            reset = getattr(self.rig.stage, "reset_alarms", None)
            if reset is not None:
                await reset()
        elif command.kind == "home":
            await self.rig.stage.home()
            await self.rig.stage.wait_idle(120.0)
        elif command.kind == "move":
            a = command.args
            if "axes" in a:
                await self.rig.move_to(Axes(**a["axes"]))
            else:
                light = Direction(a["light"]["theta"], a["light"]["phi"])
                view = Direction(a["view"]["theta"], a["view"]["phi"])
                await self.rig.point(light, view)
        else:
            raise ValueError(f"unknown rig command {command.kind!r}")
        position = (await self.rig.stage.position()).as_dict()
        with self.sessions() as s:
            row = s.get(RigRow, self.rig.name)
            if row is not None:
                row.position, row.seen_at = position, utcnow()
                if command.kind in ("reset", "home") and row.state in HELD:
                    row.state, row.message = "idle", None
                    publish(s, "rig", {"state": "idle", "message": f"{command.kind} by {command.by}"}, None, row.name)
                s.commit()
        return {"position": position}

    async def _emergency_stop(self, by: str) -> dict[str, Any]:
        """Stop the stage now; a running job is paused (the sample in flight is not stored) and the rig held.
        When this returns, the job's task is gone and no job can start until the rig is reset or homed: the job
        loop claims nothing while the stop is under way (else, woken by the cancelled task, it would claim the
        still-running job again and move the stage after the stop)."""
        self.halting = True
        try:
            task, job_id = self.current, self.current_job
            tasks = [t for t in (task, self.manual) if t is not None and not t.done()]
            for t in tasks:
                t.cancel()
            await self.rig.stage.stop()
            if tasks:
                await asyncio.wait(tasks)
            position = (await self.rig.stage.position()).as_dict()
            note = f"emergency stop by {by or 'an operator'}"
            with self.sessions() as s:
                if job_id is not None:
                    job = s.get(Job, job_id)
                    if job is not None and job.state is JobState.running:
                        set_state(s, job, JobState.paused, f"{note}; reset the rig, then resume the job")
                        if job.scan is not None:
                            job.scan.status = "paused"
                row = s.get(RigRow, self.rig.name)
                if row is not None:
                    row.position = position
                s.commit()
                _hold(s, self.rig.name, "stopped", f"{note}: reset or home the rig before the next job")
        finally:
            self.halting = False
        return {"position": position, "job": job_id}
