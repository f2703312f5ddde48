"""Rigs as the server sees them: registered from the configuration, their state from the worker's heartbeat,
and commands carried to the worker through the database (wherever it runs).

Contract: `register_rig` writes the rig's configuration (kinds, soft limits, resolution, speeds, exposures);
`rig_state` is what a client should show (offline when no worker has beaten for `OFFLINE_S`, or when its
worker cannot reach it); `command`
queues an order for the rig's worker and waits for its outcome; `hold` puts a rig in a state and says why.
"""

from __future__ import annotations

import os
import socket
import time
from datetime import timedelta
from typing import Any

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from btfscan.rig.config import RigSpec
from btfscan.service.events import publish
from btfscan.store.models import Job, JobState, RigCommand, RigRow, aware, utcnow

OFFLINE_S = 10.0
HELD = ("error", "stopped")  # rig states in which its worker starts no job until an operator resets it


class RigTaken(ValueError):
    """Another live worker already serves this rig (one worker per rig: two would drive one stage)."""


def _alive_here(worker: str) -> bool:
    """Whether `worker` (host:pid) is a process on this machine that still runs."""
    host, _, pid = worker.rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return True  # another machine's: only its lease can say
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return not _zombie(int(pid))


def _zombie(pid: int) -> bool:
    """Whether `pid` has ended but is not reaped yet (a server's worker process after the server was killed,
    until whoever adopts it reaps it: in a container that may be never)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rpartition(b")")[2].split()[0] == b"Z"
    except (OSError, IndexError):
        return False


def take_rig(sessions: sessionmaker[Session], rig: str, identity: str) -> None:
    """Become the rig's worker: atomically, unless another worker's lease (its heartbeat) is fresh. A worker
    of this machine that has died (a SIGKILLed process) is taken over at once; another machine's after
    `OFFLINE_S` without a heartbeat."""
    with sessions() as s:
        row = s.get(RigRow, rig)
        if row is None:
            raise KeyError(rig)
        stale = utcnow() - timedelta(seconds=OFFLINE_S)
        free = or_(RigRow.worker.is_(None), RigRow.worker == identity, RigRow.seen_at.is_(None), RigRow.seen_at < stale)
        if row.worker is not None and not _alive_here(row.worker):
            free = or_(free, RigRow.worker == row.worker)
        result = s.execute(update(RigRow).where(RigRow.name == rig, free).values(worker=identity, seen_at=utcnow()))
        s.commit()
        if not getattr(result, "rowcount", 0):
            s.refresh(row)
            age = (utcnow() - aware(row.seen_at)).total_seconds() if row.seen_at else 0.0
            raise RigTaken(
                f"rig {rig} is served by the worker {row.worker} (heartbeat {age:.0f} s ago): stop that worker "
                f"first, or, if it is gone, wait {max(OFFLINE_S - age, 0):.0f} s for its lease to run out"
            )


def beat(session: Session, rig: str, identity: str) -> bool:
    """Renew the rig's lease; False when another worker has taken the rig over."""
    result = session.execute(
        update(RigRow).where(RigRow.name == rig, RigRow.worker == identity).values(seen_at=utcnow())
    )
    return bool(getattr(result, "rowcount", 0))


class RigBusy(RuntimeError):
    """The rig cannot take this order now (no worker, or a command that did not finish in time)."""


def describe(spec: RigSpec) -> dict[str, Any]:
    return {
        "stage": spec.stage,
        "camera": spec.camera,
        "exposures_s": list(spec.exposures),
        "axes": {
            name: {
                "low": c.low,
                "high": c.high,
                "resolution": 1.0 / c.pulses_per_degree,
                "speed": c.profile.speed,
                "accel": c.profile.accel,
            }
            for name, c in spec.axes.items()
        },
    }


def register_rig(sessions: sessionmaker[Session], spec: RigSpec) -> None:
    config = describe(spec)
    with sessions() as s:
        row = s.get(RigRow, spec.name)
        if row is None:
            s.add(RigRow(name=spec.name, config=config))
        elif row.config != config:
            row.config = config
        s.commit()


def rig_state(session: Session, row: RigRow) -> tuple[str, int | None]:
    """(state, id of its running or paused job): offline, error, stopped, running, paused or idle."""
    job = session.scalars(
        select(Job).where(Job.rig == row.name, Job.state.in_([JobState.running, JobState.paused])).order_by(Job.id)
    ).first()
    job_id = job.id if job is not None else None
    if row.seen_at is None or (utcnow() - aware(row.seen_at)).total_seconds() > OFFLINE_S:
        return "offline", job_id
    if row.state in HELD or row.state == "offline":  # offline: its worker runs, the rig does not answer it
        return row.state, job_id
    if job is not None:
        return job.state.value, job_id
    return "idle", None


def command(
    sessions: sessionmaker[Session], rig: str, kind: str, args: dict[str, Any], by: str, wait_s: float
) -> RigCommand:
    """Queue `kind` for the rig's worker and wait up to `wait_s` for it to be carried out."""
    with sessions() as s:
        row = s.get(RigRow, rig)
        if row is None:
            raise KeyError(rig)
        if rig_state(s, row)[0] == "offline":
            if row.state == "offline" and row.message and row.worker is not None:
                raise RigBusy(f"rig {rig} is offline: {row.message}")
            raise RigBusy(f"rig {rig} has no worker running (last seen {row.seen_at or 'never'}); start one")
        c = RigCommand(rig=rig, kind=kind, args=args, by=by)
        s.add(c)
        s.commit()
        command_id = c.id
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        time.sleep(0.02)
        with sessions() as s:
            done = s.get(RigCommand, command_id)
            if done is not None and done.state in ("done", "failed"):
                return done
    with sessions() as s:  # too late to be useful: make sure the worker never carries it out later
        s.execute(
            update(RigCommand).where(RigCommand.id == command_id, RigCommand.state == "pending").values(state="expired")
        )
        s.commit()
    raise RigBusy(f"rig {rig}'s worker did not carry out {kind} within {wait_s:g} s (command {command_id})")


def hold(session: Session, rig: str, state: str, message: str) -> None:
    """Put the rig in `state` (an error, an emergency stop) with the reason, published; committed."""
    row = session.get(RigRow, rig)
    if row is not None:
        row.state, row.message, row.seen_at = state, message, utcnow()
        publish(session, "rig", {"state": state, "message": message}, None, rig)
    session.commit()
