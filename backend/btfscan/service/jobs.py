"""Scan jobs: validated submission, a FIFO queue per rig with priority, atomic claims, state changes.

Contract: `submit` refuses an impossible job with `JobInvalid` naming the field, the value and what is allowed,
never queueing it to fail later; `claim` hands the next queued job of a rig to exactly one worker
(`FOR UPDATE SKIP LOCKED` on PostgreSQL; SQLite serialises writers); `transition` follows the state table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from btfscan.geometry import InPlanePath
from btfscan.rig.kinematics import Kinematics, Unreachable
from btfscan.sampling import STRATEGIES
from btfscan.store.models import Job, JobState, RigRow, utcnow
from btfscan.store.states import check_transition


class JobInvalid(ValueError):
    def __init__(self, field: str, value: object, allowed: str) -> None:
        super().__init__(f"{field}: {value!r} is not allowed; {allowed}")
        self.field = field


@dataclass(frozen=True)
class JobRequest:
    rig: str
    plan: dict[str, Any]
    strategy: str
    n: int
    material: str
    notes: str = ""
    priority: int = 0


def validate(request: JobRequest, kinematics: Kinematics) -> InPlanePath:
    """The job's path, if the rig can run the job; else `JobInvalid` for the first field that is wrong."""
    if request.strategy not in STRATEGIES:
        raise JobInvalid("strategy", request.strategy, f"one of {', '.join(sorted(STRATEGIES))}")
    try:
        path = InPlanePath.from_json(request.plan)
    except ValueError as e:
        raise JobInvalid("plan", request.plan, str(e)) from None
    size = path.grid.size
    if not 1 <= request.n <= size:
        raise JobInvalid("n", request.n, f"between 1 and {size} (the points of this plan)")
    for k in range(path.axis.steps + 1):
        t = path.axis.value(k)
        try:
            kinematics.inverse(*path.directions(t))
        except Unreachable as e:
            raise JobInvalid("plan", request.plan, f"t = {t:g} is unreachable on rig {request.rig}: {e}") from None
    for name, value in (("rig", request.rig), ("material", request.material)):
        if not value.strip():
            raise JobInvalid(name, value, "a non-empty name")
    return path


def submit(session: Session, request: JobRequest, kinematics: Kinematics) -> Job:
    validate(request, kinematics)
    if session.get(RigRow, request.rig) is None:
        raise JobInvalid("rig", request.rig, "the name of a configured rig")
    job = Job(
        rig=request.rig,
        plan=request.plan,
        strategy=request.strategy,
        n=request.n,
        material=request.material,
        notes=request.notes,
        priority=request.priority,
    )
    session.add(job)
    session.commit()
    return job


def claim(session: Session, rig: str) -> Job | None:
    """Take the next job of `rig` to run: a job left running (a crashed worker's) first, then the highest
    priority queued job, oldest first. Only one worker ever gets a given job."""
    query = (
        select(Job)
        .where(Job.rig == rig, Job.state.in_([JobState.running, JobState.queued]))
        .order_by((Job.state == JobState.running).desc(), Job.priority.desc(), Job.id)
        .limit(1)
    )
    if session.get_bind().dialect.name == "postgresql":
        query = query.with_for_update(skip_locked=True)
    job = session.scalars(query).first()
    if job is None:
        session.rollback()
        return None
    if job.state is JobState.queued:
        transition(job, JobState.running)
    session.commit()
    return job


def transition(job: Job, wanted: JobState, error: str | None = None) -> None:
    check_transition(job.state, wanted, job.id)
    job.state = wanted
    if wanted is JobState.running and job.started_at is None:
        job.started_at = utcnow()
    if wanted in (JobState.completed, JobState.failed, JobState.cancelled):
        job.finished_at = utcnow()
    if error is not None:
        job.error = error
