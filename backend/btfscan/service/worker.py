"""The worker of one rig: it claims the rig's jobs one at a time and runs each (`run.run_job`), reports the
rig's state and position (its heartbeat, in the rigs table) and carries out the API's rig commands (stop at
once, home, move, reset).

Contract: after a rig fault or an emergency stop the rig is held: no job starts until an operator resets or
homes it. An emergency stop pauses the running job (the sample in flight is not stored) before it returns.
A rig that cannot be reached (unplugged, powered off, its port not there) shows offline with the reason while
the worker tries it again with backoff (`RECONNECT_S`); its jobs wait and the worker keeps its lease. A rig
that drops out mid-scan pauses that job with the reason (`run.RigDropped`), and is taken again, stopped first
(`Rig.prepare`), when it is back.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
from collections.abc import Callable
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from btfscan.geometry import Direction
from btfscan.rig.errors import ConnectionLost, RigError
from btfscan.rig.kinematics import Axes, Unreachable
from btfscan.rig.rig import Rig
from btfscan.service.events import publish
from btfscan.service.jobs import JobMoved, claim, close_cancelled, set_state, settle_pauses
from btfscan.service.rigs import HELD, beat, hold, take_rig
from btfscan.service.run import RigDropped, run_job
from btfscan.store.archive import Archive
from btfscan.store.models import Job, JobState, RigCommand, RigRow, utcnow

log = logging.getLogger(__name__)

RECONNECT_S = (1.0, 30.0)  # an unreachable rig is tried again after 1 s, then twice as long each time, up to 30 s


class RigOffline(RigError):
    """The worker's rig is not connected now (the reason is the rig's message)."""


class RigWorker:
    """One rig's worker: its jobs one at a time, its heartbeat and the commands the API sends it."""

    SILENT_BEATS = 3  # status polls that must fail in a row before the heartbeat holds the rig in error

    def __init__(
        self,
        sessions: sessionmaker[Session],
        rig: Rig | Callable[[], Rig],
        archive: Archive,
        poll_s: float = 1.0,
        heartbeat_s: float = 1.0,
        command_poll_s: float = 0.1,
        retries: int = 2,
        report: Callable[[str], None] = log.warning,
        name: str | None = None,
        reconnect_s: tuple[float, float] = RECONNECT_S,
    ) -> None:
        """`rig`: the rig, or how to open it (`build_rig(spec)`, which needs its controllers there: called again
        after each failure, and with it `name`)."""
        self.sessions, self.archive = sessions, archive
        self.poll_s, self.heartbeat_s, self.command_poll_s, self.retries = poll_s, heartbeat_s, command_poll_s, retries
        if isinstance(rig, Rig):
            self._rig: Rig | None = rig
            self._build: Callable[[], Rig] | None = None
            self.name = rig.name
        else:
            if name is None:
                raise ValueError("a worker that opens its rig itself needs the rig's name")
            self._rig, self._build, self.name = None, rig, name
        self.reconnect_s = reconnect_s
        self.connected = False  # the rig answered its preparation and has not dropped out since
        self.lost: str | None = None  # why the connected rig dropped out (the heartbeat's or a job's finding)
        self.offline_reason = "not connected yet"  # why the rig is offline, as last shown on it
        self.identity = f"{socket.gethostname()}:{os.getpid()}"
        self.report = report  # where the start-up reconciliation of the rig's scans is said
        self.current: asyncio.Task[JobState] | None = None
        self.current_job: int | None = None
        self.manual: asyncio.Task[None] | None = None  # a home or move command being carried out
        self.halting = False  # an emergency stop is under way: no job may be claimed until the rig is held
        self._stopping = asyncio.Event()

    @property
    def rig(self) -> Rig:
        """The connected rig; `RigOffline` (a `RigError`: a command fails with it) while it is not."""
        if self._rig is None or not self.connected:
            raise RigOffline(f"rig {self.name} is offline: {self.offline_reason}")
        return self._rig

    def stop(self) -> None:
        """Stop: the running job at once (it stays running, resumed from its stored samples when the rig's
        worker is back), then the worker."""
        self._stopping.set()
        if self.current is not None:
            self.current.cancel()

    @property
    def stopping(self) -> bool:
        return self._stopping.is_set()

    async def pause(self, seconds: float) -> None:
        """Wait `seconds`, or less if the worker is told to stop meanwhile."""
        with contextlib.suppress(TimeoutError):  # asyncio.timeout: wait_for can swallow a cancel on 3.11
            async with asyncio.timeout(seconds):
                await self._stopping.wait()

    async def run(self, once: bool = False) -> None:
        """Until `stop()` (or, with `once`, until no job is waiting): claim and run jobs, beat, obey commands;
        whenever the rig is not reachable, try it again with backoff meanwhile."""
        take_rig(self.sessions, self.name, self.identity)  # RigTaken if another live worker has it
        with self.sessions() as s:  # the rig's scans, now that no other process writes them
            self.report(f"worker for rig {self.name}: {self.archive.reconcile(s, rig=self.name)}")
        helpers = [asyncio.create_task(self._beat()), asyncio.create_task(self._obey())]
        try:
            while await self._connect() and await self._jobs(once):
                pass  # the rig dropped out: take it again
        finally:
            if self.manual is not None:
                helpers.append(self.manual)
            for h in helpers:
                h.cancel()
            for h in helpers:
                with contextlib.suppress(asyncio.CancelledError):
                    await h
            with self.sessions() as s:
                row = s.get(RigRow, self.name)
                if row is not None and row.worker == self.identity:
                    row.worker = None
                    if row.state not in HELD:
                        row.state = "offline"
                    s.commit()

    async def close(self) -> None:
        """Close the rig's connections (once the worker has stopped)."""
        if self._rig is not None:
            with contextlib.suppress(RigError, OSError):
                await self._rig.stage.close()
        self.connected = False

    async def _connect(self) -> bool:
        """The rig opened (when this worker opens it) and prepared (`Rig.prepare` stops the stage first); until
        then it shows offline with the reason and is tried again after 1, 2, 4 ... 30 s. False if the worker
        is told to stop first."""
        wait = self.reconnect_s[0]
        while not self.stopping:
            try:
                if self._rig is None:
                    assert self._build is not None
                    self._rig = await asyncio.to_thread(self._build)  # opens ports: not on the event loop
                await self._rig.prepare()
            except (RigError, OSError) as e:
                await self._disconnect()
                self._mark_offline(f"{type(e).__name__}: {e}; trying again in {wait:g} s")
                await self.pause(wait)
                wait = min(2 * wait, self.reconnect_s[1])
                continue
            self.connected, self.lost = True, None
            with self.sessions() as s:
                row = s.get(RigRow, self.name)
                if row is not None and row.state not in HELD:
                    was = row.state
                    row.state, row.message = "idle", None
                    if was == "offline":
                        publish(s, "rig", {"state": "idle", "message": "connected"}, None, self.name)
                    s.commit()
            return True
        return False

    async def _disconnect(self) -> None:
        """Forget a rig this worker opens (it is opened anew on the next try); a given rig is kept."""
        self.connected = False
        if self._build is not None and self._rig is not None:
            rig, self._rig = self._rig, None
            with contextlib.suppress(RigError, OSError):
                await rig.stage.close()

    def _mark_offline(self, reason: str) -> None:
        """The rig shows offline with `reason` (a held rig stays held: it still needs an operator's reset)."""
        log.warning("rig %s is offline: %s", self.name, reason)
        self.offline_reason = reason
        with self.sessions() as s:
            row = s.get(RigRow, self.name)
            if row is not None and row.state not in HELD:
                if row.state != "offline" or row.message != reason:
                    publish(s, "rig", {"state": "offline", "message": reason}, None, self.name)
                row.state, row.message = "offline", reason
                s.commit()

    def _held(self) -> bool:
        with self.sessions() as s:
            row = s.get(RigRow, self.name)
            return row is not None and row.state in HELD

    async def _jobs(self, once: bool) -> bool:
        """Claim and run jobs until the worker stops (False) or the rig drops out (True)."""
        while not self._stopping.is_set():
            if self.lost is not None:
                await self._disconnect()
                self._mark_offline(self.lost)
                return True
            job = None
            if not self.halting and not self._held() and not self._manual_busy():
                with self.sessions() as s:
                    close_cancelled(s, self.name, self.archive)  # cancelled before this worker took it up
                    settle_pauses(s, self.name)  # paused while a worker that is gone took a sample
                    job = claim(s, self.name)
            if job is None:
                if once:
                    return False
                await self.pause(self.poll_s)
                continue
            self.current_job = job.id
            self.current = asyncio.create_task(run_job(self.sessions, self.rig, self.archive, job.id, self.retries))
            try:
                with contextlib.suppress(asyncio.CancelledError):
                    await self.current
            except RigDropped as e:  # the job is paused with the reason
                self.lost = str(e)
            self.current, self.current_job = None, None
        return False

    async def _beat(self) -> None:
        failed = 0  # status polls failed in a row: one lost reply is not a rig fault, a silent controller is
        while True:
            position = message = None
            try:
                if self.connected and self.lost is None:
                    status = await self.rig.stage.status()
                    position = status.position.as_dict()
                    message = status.alarm or (f"limit sensor on {', '.join(status.limits)}" if status.limits else None)
                failed = 0
            except ConnectionLost as e:  # the transport is gone: offline, and taken again when it is back
                if self.current is None:  # a running job finds it at its next command and pauses itself
                    self.lost = f"{type(e).__name__}: {e}"
            except RigError as e:
                failed += 1
                message = f"{type(e).__name__}: {e}" if failed >= self.SILENT_BEATS else None
            with self.sessions() as s:
                if not beat(s, self.name, self.identity):
                    log.error("rig %s was taken over by another worker; this one stops", self.name)
                    s.rollback()
                    self.stop()
                    if self.current is not None:
                        self.current.cancel()
                    return
                row = s.get(RigRow, self.name)
                if row is not None:
                    if position is not None:
                        row.position = position
                    if message is not None and row.state not in HELD:
                        row.state, row.message = "error", message
                        publish(s, "rig", {"state": "error", "message": message}, None, self.name)
                s.commit()
            await asyncio.sleep(self.heartbeat_s)

    async def _obey(self) -> None:
        """Carry out the API's commands: a stop at once, whatever is going on; others one at a time, in order."""
        while True:
            with self.sessions() as s:
                pending = s.scalars(
                    select(RigCommand)
                    .where(RigCommand.rig == self.name, RigCommand.state == "pending")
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
            raise ValueError(f"rig {self.name} is running job {self.current_job}; pause or cancel it first")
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
            row = s.get(RigRow, self.name)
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
                    scan = job.scan if job is not None and job.state is JobState.paused else None
                    if scan is not None and scan.status == "pausing":  # paused by an operator: no sample in flight now
                        scan.status = "paused"
                    if job is not None and job.state is JobState.running:
                        try:
                            set_state(s, job, JobState.paused, f"{note}; reset the rig, then resume the job")
                            if job.scan is not None:
                                job.scan.status = "paused"
                        except JobMoved:  # ended or paused by an operator meanwhile: that stands
                            pass
                row = s.get(RigRow, self.name)
                if row is not None:
                    row.position = position
                s.commit()
                hold(s, self.name, "stopped", f"{note}: reset or home the rig before the next job")
        finally:
            self.halting = False
        return {"position": position, "job": job_id}
