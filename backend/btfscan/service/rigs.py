"""Rigs as the server sees them: registered from the configuration, their state from the worker's heartbeat,
and commands carried to the worker through the database (wherever it runs).

Contract: `register_rig` writes the rig's configuration (kinds, soft limits, resolution, speeds, exposures);
`rig_state` is what a client should show (offline when no worker has beaten for `OFFLINE_S`); `command`
queues an order for the rig's worker and waits for its outcome.
"""

from __future__ import annotations

import time
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from btfscan.rig.config import RigSpec
from btfscan.store.models import Job, JobState, RigCommand, RigRow, aware, utcnow

OFFLINE_S = 10.0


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
    if row.state in ("error", "stopped"):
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
