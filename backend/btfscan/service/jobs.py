"""Scan jobs: validated submission, a FIFO queue per rig with priority, atomic claims, state changes.

Contract: `submit` refuses an impossible job with `JobInvalid` naming the field, the value and what is allowed,
never queueing it to fail later; `claim` hands the next queued job of a rig to exactly one worker
(`FOR UPDATE SKIP LOCKED` on PostgreSQL; SQLite serialises writers); `transition` follows the state table.
`set_state` writes a state only over the one it was read in (compare and set): a cancel and a claim, or a
pause and a completion, that meet are one transition after the other, never one written over the other.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import CursorResult, select, update
from sqlalchemy.orm import Session, selectinload

from btfscan.geometry import DirectionList, InPlanePath, PlanFieldError
from btfscan.hemisphere import HemispherePlan
from btfscan.materials.family import PREFIX, family_seed
from btfscan.plans import Plan, bind, plan_from_json
from btfscan.rig.kinematics import AXIS_NAMES, Kinematics
from btfscan.sampling import STRATEGIES
from btfscan.service.errors import shorten
from btfscan.service.events import publish
from btfscan.store.archive import Archive
from btfscan.store.models import Job, JobState, RigRow, Scan, utcnow
from btfscan.store.states import FINAL, SCAN_OPEN, check_transition

QUEUE_ORDER = (Job.priority.desc(), Job.rank, Job.id)
MAX_PLAN_POINTS = 10_000  # the most points a plan may have: checked before any per-point work
MAX_TAGS = 50  # the most tags a job or scan may have


class JobInvalid(ValueError):
    def __init__(self, field: str, value: object, allowed: str) -> None:
        if isinstance(value, dict | list | tuple):  # a plan is named, not repeated back as a Python literal
            super().__init__(f"{field}: not allowed; {allowed}")
        else:
            super().__init__(f"{field}: {shorten(repr(value), 120, 100)} is not allowed; {allowed}")
        self.field = field


class JobMoved(RuntimeError):
    """A job's state changed between reading it and writing the next one (another request, or its worker)."""

    def __init__(self, job_id: int, was: JobState, wanted: JobState, now: JobState) -> None:
        super().__init__(f"job {job_id} became {now} while it was being made {wanted} from {was}; nothing was changed")
        self.job_id, self.was, self.wanted, self.now = job_id, was, wanted, now


CLAIM_TRIES = 5  # claims that lose a race to a cancel before the worker waits for its next poll
ACT_TRIES = 5  # an operator's action that meets a moving job reads it again this often before giving up


@dataclass(frozen=True)
class JobRequest:
    rig: str
    plan: dict[str, Any]
    strategy: str
    n: int
    material: str
    notes: str = ""
    until: float | None = None
    priority: int = 0
    operator: str = ""
    tags: tuple[str, ...] = ()


def validate(request: JobRequest, kinematics: Kinematics) -> Plan:
    """The job's plan as the rig runs it (a hemisphere without the pairs it cannot reach), if the rig can run the
    job; else `JobInvalid` for the first field that is wrong."""
    if request.strategy not in STRATEGIES:
        raise JobInvalid("strategy", request.strategy, f"one of {', '.join(sorted(STRATEGIES))}")
    try:
        path = plan_from_json(request.plan)
    except PlanFieldError as e:  # one field's fault (the light offset, an end): said there
        raise JobInvalid(f"plan.{e.field}", request.plan.get(e.field), str(e)) from None
    except ValueError as e:
        raise JobInvalid("plan", request.plan, str(e)) from None
    if isinstance(path, InPlanePath):
        step = max(kinematics.limit(name).resolution for name in AXIS_NAMES)
        if path.resolution < step - 1e-12:
            raise JobInvalid(
                "plan.resolution",
                path.resolution,
                f"no finer than {step:g} deg, the coarsest step of the axes of rig {request.rig}",
            )
    # O(1): from the plan's range and step or its sets' sizes, before anything is done per point
    size = path.size if isinstance(path, HemispherePlan) else path.grid.size
    if size > MAX_PLAN_POINTS:
        raise JobInvalid("plan", request.plan, f"a plan of at most {MAX_PLAN_POINTS:,} points; this one has {size:,}")
    if isinstance(path, HemispherePlan):
        try:
            bound = bind(path, kinematics)  # the pairs it cannot reach are dropped, each with its reason
        except ValueError as e:
            raise JobInvalid("plan", request.plan, f"{e} on rig {request.rig}") from None
        assert isinstance(bound, HemispherePlan)
        path, size = bound, len(bound.pairs)
    else:
        if isinstance(path, DirectionList):  # t is the position in the list
            ts, pairs = [float(k) for k in range(len(path.pairs))], list(path.pairs)
        else:
            ts = [path.axis.value(k) for k in range(path.axis.steps + 1)]
            pairs = [path.directions(t) for t in ts]
        _, errors = kinematics.inverse_many(pairs)  # vectorised
        for t, problem, (light, view) in zip(ts, errors, pairs, strict=True):
            if problem is None:
                continue
            if isinstance(path, DirectionList):  # named as the list gives it: its place and its angles
                where = (
                    f"pair {int(t) + 1} (light theta {light.theta:g}, phi {light.phi:g}; "
                    f"view theta {view.theta:g}, phi {view.phi:g})"
                )
                raise JobInvalid("plan.directions", [], f"{where} is unreachable on rig {request.rig}: {problem}")
            if isinstance(path, InPlanePath) and problem.near_camera:  # light and view are the offset apart
                raise JobInvalid("plan.light_offset", path.light_offset, f"on rig {request.rig}, {problem}")
            raise JobInvalid("plan", request.plan, f"t = {t:g} is unreachable on rig {request.rig}: {problem}")
    if request.until is not None:
        if not isinstance(path, HemispherePlan):
            raise JobInvalid(
                "until", request.until, "only with a hemisphere plan (the estimate is of its reconstruction's sphere)"
            )
        if not 0.0 < request.until <= 1.0:
            raise JobInvalid("until", request.until, "a sphere score in (0, 1]")
    if not 1 <= request.n <= size:
        what = (
            "the pairs of this plan the rig reaches" if isinstance(path, HemispherePlan) else "the points of this plan"
        )
        raise JobInvalid("n", request.n, f"between 1 and {size} ({what})")
    for name, value in (("rig", request.rig), ("material", request.material)):
        if not value.strip():
            raise JobInvalid(name, value, "a non-empty name")
    check_family_name(request.material)
    return path


def check_family_name(material: str) -> None:
    """`random:` names the simulated family: a name with that prefix must be `random:SEED` as the family writes
    it, else `JobInvalid` (a simulated camera would otherwise render another material under this label)."""
    if not material.startswith(PREFIX):
        return
    try:
        seed = family_seed(material)
    except ValueError as e:
        raise JobInvalid("material", material, str(e).removeprefix(f"material {material!r}: ")) from None
    if f"{PREFIX}{seed}" != material:
        raise JobInvalid("material", material, f"written {PREFIX}{seed}, without leading zeros")


def submit(session: Session, request: JobRequest, kinematics: Kinematics) -> Job:
    validate(request, kinematics)
    if session.get(RigRow, request.rig) is None:
        raise JobInvalid("rig", request.rig, "the name of a configured rig")
    job = Job(
        rig=request.rig,
        plan=request.plan,
        strategy=request.strategy,
        n=request.n,
        until=request.until,
        material=request.material,
        notes=request.notes,
        priority=request.priority,
        operator=request.operator,
        tags=list(request.tags),
    )
    session.add(job)
    session.flush()
    job.rank = job.id
    reserve_scan(session, job)
    publish(session, "job", {"state": job.state.value}, job.id, job.rig)
    session.commit()
    return job


def reserve_scan(session: Session, job: Job) -> Scan:
    """The scan `job` will write, reserved as it is queued (status "queued", its folder named but not made), so
    the job's and the scan's ids are both known from the submission on; in the caller's transaction."""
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
        until=job.until,
        estimates=[] if job.until is not None else None,
        status="queued",
        folder=f"pending-{job.id}",
    )
    session.add(scan)
    session.flush()
    scan.folder = Archive.scan_folder(scan.id)
    return scan


def claim(session: Session, rig: str) -> Job | None:
    """Take the next job of `rig` to run: a job left running (a crashed worker's, or a resumed one) first, then
    the highest priority queued job in queue order (FIFO unless reordered). A paused job keeps its rig (the
    sample stays mounted): nothing else starts until it is resumed or cancelled. Only one worker gets a job."""
    query = (
        select(Job)
        .where(Job.rig == rig, Job.state.in_([JobState.running, JobState.queued, JobState.paused]))
        .order_by((Job.state == JobState.running).desc(), (Job.state == JobState.paused).desc(), *QUEUE_ORDER)
        .limit(1)
    )
    if session.get_bind().dialect.name == "postgresql":
        query = query.with_for_update(skip_locked=True)
    for _ in range(CLAIM_TRIES):
        job = session.scalars(query).first()
        if job is None or job.state is JobState.paused:
            session.rollback()
            return None
        if job.state is JobState.queued:
            try:
                set_state(session, job, JobState.running)
            except JobMoved:  # cancelled (or claimed) between the read and the write: look again
                continue
        session.commit()
        return job
    return None  # the queue kept moving under us: the next poll tries again


def act(session: Session, job_id: int, wanted: JobState, by: str, archive: Archive) -> Job:
    """An operator's pause, resume or cancel of job `job_id`, one transition from the state the job is in when
    it is written: a worker's claim or end that meets it comes first, and this goes on from there (a cancel of a
    job just claimed stops it at its next sample boundary). A cancel of a paused job closes its scan here: no
    worker holds it, and of a queued one its reserved scan. `JobMoved` if the job kept changing under it."""
    moved: JobMoved | None = None
    for _ in range(ACT_TRIES):
        job = session.get(Job, job_id)
        if job is None:
            raise ValueError(f"no job {job_id}")
        was = job.state
        try:
            set_state(session, job, wanted, by=by)
        except JobMoved as e:
            moved = e
            continue
        if wanted is JobState.cancelled and was in (JobState.paused, JobState.queued) and job.scan is not None:
            finish_scan(session, job.scan, "cancelled", archive)
        if wanted is JobState.paused and job.scan is not None and job.scan.status == "running":
            job.scan.status = "pausing"  # the sample in flight is still taken: "paused" once the worker stored it
        session.commit()
        return job
    assert moved is not None
    raise moved


def set_state(session: Session, job: Job, wanted: JobState, error: str | None = None, by: str | None = None) -> None:
    """`transition` plus the event that tells the watchers (and keeps the job's history: its events), in the
    caller's transaction. `by`: the key that asked for it, when a person did.

    The row changes only if its state is still the one `job` was read with; else the caller's transaction is
    rolled back (nothing of it kept, `job` expired) and `JobMoved` says what the job became."""
    was = job.state
    check_transition(was, wanted, job.id)
    values: dict[Any, Any] = {Job.state: wanted, Job.error: error}
    if wanted is JobState.running and job.started_at is None:
        values[Job.started_at] = utcnow()
    if wanted in FINAL:
        values[Job.finished_at] = utcnow()
    # the WHERE is evaluated on the newest row: PostgreSQL re-checks it after waiting for a concurrent writer,
    # and SQLite's write lock is held from this statement to the commit
    moved = cast(
        CursorResult[Any], session.execute(update(Job).where(Job.id == job.id, Job.state == was).values(values))
    )
    if moved.rowcount != 1:
        session.rollback()
        session.refresh(job, ["state"])
        raise JobMoved(job.id, was, wanted, job.state)
    payload: dict[str, Any] = {"state": wanted.value}
    if error is not None:
        payload["error"] = error
    if by is not None:
        payload["by"] = by
    publish(session, "job", payload, job.id, job.rig)


def finish_scan(session: Session, scan: Scan, status: str, archive: Archive) -> None:
    """The scan's end: its manifest (from the rows), then its status and time committed with the caller's
    changes, so a scan (and a job) that shows as ended is a dataset folder already."""
    session.refresh(scan)
    archive.write_manifest(scan)
    scan.status, scan.finished_at = status, utcnow()
    session.commit()


def close_cancelled(session: Session, rig: str, archive: Archive) -> list[int]:
    """Close, as cancelled, the open scans of `rig`'s cancelled jobs: a job cancelled while running but before
    a worker took it up (just resumed, or its worker gone) has no worker to close its scan at a sample
    boundary. Called by the rig's worker between jobs, the only writer of its scans then. Returns their ids."""
    query = (
        select(Scan)
        .join(Job, Scan.job_id == Job.id)
        .where(Job.rig == rig, Job.state == JobState.cancelled, Scan.status.in_(SCAN_OPEN))
    )
    closed = []
    for scan in session.scalars(query).all():
        finish_scan(session, scan, "cancelled", archive)
        closed.append(scan.id)
    return closed


def settle_pauses(session: Session, rig: str) -> list[int]:
    """Say "paused" of the scans of `rig`'s paused jobs still "pausing": their worker ended before it reached the
    sample boundary (killed, the rig dropped out). Called by the rig's worker between jobs, when no sample is in
    flight. Returns their ids."""
    query = (
        select(Scan)
        .join(Job, Scan.job_id == Job.id)
        .where(Job.rig == rig, Job.state == JobState.paused, Scan.status == "pausing")
    )
    settled = []
    for scan in session.scalars(query).all():
        scan.status = "paused"
        settled.append(scan.id)
    if settled:
        session.commit()
    return settled


def queue(session: Session, rig: str) -> list[Job]:
    """The queued jobs of `rig` in the order they will run."""
    query = select(Job).where(Job.rig == rig, Job.state == JobState.queued).order_by(*QUEUE_ORDER)
    return list(session.scalars(query.options(selectinload(Job.scan))))


def reorder(session: Session, rig: str, ids: list[int]) -> list[Job]:
    """Put the queued jobs of `rig` in the order `ids` gives; it must list each of them once. Priority still
    comes first, so an order that puts a job before one of higher priority is refused with the pair named."""
    waiting = {j.id: j for j in queue(session, rig)}
    if sorted(ids) != sorted(waiting):
        raise JobInvalid("order", ids, f"each queued job of rig {rig} exactly once: {sorted(waiting)}")
    for before, after in itertools.pairwise(ids):
        if waiting[before].priority < waiting[after].priority:
            raise JobInvalid(
                "order",
                ids,
                f"job {after} has priority {waiting[after].priority} > job {before}'s {waiting[before].priority}: "
                "a job cannot wait behind one of lower priority; change the priority instead",
            )
    ranks = sorted(j.rank for j in waiting.values())
    for job_id, rank in zip(ids, ranks, strict=True):
        waiting[job_id].rank = rank
    publish(session, "queue", {"order": ids}, None, rig)
    session.commit()
    return queue(session, rig)


def transition(job: Job, wanted: JobState, error: str | None = None) -> None:
    check_transition(job.state, wanted, job.id)
    job.state = wanted
    if wanted is JobState.running and job.started_at is None:
        job.started_at = utcnow()
    if wanted in (JobState.completed, JobState.failed, JobState.cancelled):
        job.finished_at = utcnow()
    job.error = error  # why the job is in this state (paused by a stop, failed); the past is in its events
