"""/api/rigs and /api/jobs: the rigs' state and commands, job submission, the queue and job control."""

from __future__ import annotations

import json
import os
import time
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.orm import Session, selectinload

from btfscan.api.deps import MAX_ID, ApiError, Db, DbId, Operator, Principal, State, Viewer, validation_problem
from btfscan.api.schemas import (
    MAX_EXCLUDED_SHOWN,
    AxisOut,
    CalibrationOut,
    CommandOut,
    DirectionIn,
    EstimateOut,
    EventOut,
    ExcludedOut,
    JobIn,
    JobOut,
    JobPatch,
    JobPlanOut,
    MoveIn,
    QueueIn,
    RigOut,
    build,
)
from btfscan.geometry import Direction
from btfscan.hemisphere import Excluded, HemispherePlan
from btfscan.materials import material_names
from btfscan.rig.config import RigSpec
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.service import offload
from btfscan.service.errors import Invalid
from btfscan.service.eta import RigModel, estimate
from btfscan.service.events import as_message, describe
from btfscan.service.jobs import JobInvalid, JobRequest, act, queue, reorder, submit, validate
from btfscan.service.rigs import HELD, command, rig_state
from btfscan.store.models import CalibrationRow, Event, Job, JobState, RigCommand, RigRow, Sample

router = APIRouter(prefix="/api")


def _spec(state: State, rig: str) -> RigSpec:
    spec = state.specs.get(rig)
    if spec is None:
        raise JobInvalid("rig", rig, f"the name of a configured rig: {', '.join(sorted(state.specs)) or 'none'}")
    return spec


def _rig_out(session: Session, row: RigRow) -> RigOut:
    current, job_id = rig_state(session, row)
    cfg = row.config
    camera = cfg.get("camera", {})
    virtual = camera.get("kind") == "virtual"
    waiting = session.scalar(select(func.count(Job.id)).where(Job.rig == row.name, Job.state == JobState.queued))
    newest = session.scalars(
        select(CalibrationRow).where(CalibrationRow.rig == row.name).order_by(CalibrationRow.made_at.desc()).limit(1)
    ).first()
    raw = camera.get("kind") == "genicam" or (virtual and camera.get("mode") == "camera")
    return RigOut(
        name=row.name,
        state=current,
        message=row.message,
        stage=str(cfg.get("stage", {}).get("kind", "?")),
        camera=str(camera.get("kind", "?")),
        materials=material_names() if virtual else None,
        default_material=str(camera.get("material")) if virtual else None,
        axes={k: AxisOut(**v) for k, v in cfg.get("axes", {}).items()},
        exposures_s=list(cfg.get("exposures_s", [])),
        position=row.position,
        seen_at=row.seen_at,
        worker=row.worker,
        job_id=job_id,
        queued=int(waiting or 0),
        sample_s=row.sample_s,
        needs_calibration=raw,
        calibration=build(CalibrationOut, newest) if newest is not None else None,
    )


def _row(session: Session, name: str) -> RigRow:
    row = session.get(RigRow, name)
    if row is None:
        raise ApiError(404, f"no rig {name!r}")
    return row


@router.get("/rigs", response_model=list[RigOut], tags=["rigs"])
def list_rigs(_: Viewer, session: Db) -> list[RigOut]:
    return [_rig_out(session, r) for r in session.scalars(select(RigRow).order_by(RigRow.name))]


@router.get("/rigs/{name}", response_model=RigOut, tags=["rigs"])
def get_rig(name: str, _: Viewer, session: Db) -> RigOut:
    return _rig_out(session, _row(session, name))


def _command(state: State, name: str, kind: str, args: dict[str, Any], who: str, wait_s: float) -> CommandOut:
    try:
        c = command(state.sessions, name, kind, args, who, wait_s)
    except KeyError:
        raise ApiError(404, f"no rig {name!r}") from None
    return build(CommandOut, c)


def _answer(out: CommandOut) -> CommandOut:
    if out.state == "failed":
        raise ApiError(409, f"rig {out.rig}: {out.kind} failed: {out.error}")
    return out


@router.post("/rigs/{name}/stop", response_model=CommandOut, tags=["rigs"])
def stop_rig(name: str, who: Operator, state: State) -> CommandOut:
    """Emergency stop: the stage stops at once; a running job is paused and the rig held until reset."""
    return _answer(_command(state, name, "stop", {}, who.who, 10.0))


@router.post("/rigs/{name}/reset", response_model=CommandOut, tags=["rigs"])
def reset_rig(name: str, who: Operator, state: State) -> CommandOut:
    """Clear an error or an emergency stop (and the controller's alarms) so the rig takes jobs again."""
    return _answer(_command(state, name, "reset", {}, who.who, state.settings.command_wait_s))


@router.post("/rigs/{name}/home", response_model=CommandOut, tags=["rigs"])
def home_rig(name: str, who: Operator, state: State) -> CommandOut:
    return _answer(_command(state, name, "home", {}, who.who, max(state.settings.command_wait_s, 150.0)))


@router.post("/rigs/{name}/move", response_model=CommandOut, tags=["rigs"])
def move_rig(name: str, body: MoveIn, who: Operator, state: State, session: Db) -> CommandOut:
    """Move to light/view directions (or to axis positions); refused while a job runs or out of range."""
    row = _row(session, name)
    spec = _spec(state, name)
    if body.axes is not None:
        unknown = set(body.axes) - {"pan", "tilt", "roll", "light"}
        if unknown:
            first = sorted(unknown)[0]
            raise ApiError(422, f"axes: unknown axis {first!r}; the axes are pan, tilt, roll, light", "axes")
        target = {**(row.position or {}), **body.axes}  # axes not given stay where they are
        spec.kinematics.check(Axes(**target))  # Unreachable -> 422 naming the limit
        args: dict[str, Any] = {"axes": target}
    elif body.light is not None and body.view is not None:
        spec.kinematics.inverse(Direction(body.light.theta, body.light.phi), Direction(body.view.theta, body.view.phi))
        args = {"light": body.light.model_dump(), "view": body.view.model_dump()}
    else:
        raise ApiError(422, "give either axes, or both light and view", "axes")
    return _answer(_command(state, name, "move", args, who.who, state.settings.command_wait_s))


@router.get("/rigs/{name}/commands", response_model=list[CommandOut], tags=["rigs"])
def rig_commands(
    name: str, _: Viewer, session: Db, limit: Annotated[int, Query(ge=1, le=500)] = 20
) -> list[CommandOut]:
    _row(session, name)
    rows = session.scalars(select(RigCommand).where(RigCommand.rig == name).order_by(RigCommand.id.desc()).limit(limit))
    return [build(CommandOut, c) for c in rows]


def _events(rows: Any) -> list[EventOut]:
    return [
        EventOut(**{k: m[k] for k in ("id", "kind", "job", "rig", "at")}, text=describe(m), data=m)
        for m in map(as_message, rows)
    ]


@router.get("/rigs/{name}/events", response_model=list[EventOut], tags=["rigs"])
def rig_events(
    name: str,
    _: Viewer,
    session: Db,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    before: Annotated[int | None, Query(ge=1, le=MAX_ID, description="only events older than this id (paging)")] = None,
) -> list[EventOut]:
    """The rig's log, newest first: its state changes and faults, its jobs' state changes (who asked) and
    retries, queue changes; stored samples are left out (a scan's samples are its own page)."""
    _row(session, name)
    query = select(Event).where(Event.rig == name, Event.kind != "sample")
    if before is not None:
        query = query.where(Event.id < before)
    return _events(session.scalars(query.order_by(Event.id.desc()).limit(limit)))


@router.get("/rigs/{name}/queue", response_model=list[JobOut], tags=["jobs"])
def get_queue(name: str, _: Viewer, state: State, session: Db) -> list[JobOut]:
    _row(session, name)
    return job_outs(state, session, queue(session, name))


@router.put("/rigs/{name}/queue", response_model=list[JobOut], tags=["jobs"])
def put_queue(name: str, body: QueueIn, _: Operator, state: State, session: Db) -> list[JobOut]:
    """Reorder the rig's queued jobs: `order` lists each of them once (priority still comes first)."""
    _row(session, name)
    return job_outs(state, session, reorder(session, name, body.order))


# jobs


def _request(body: JobIn, operator: str) -> JobRequest:
    return JobRequest(
        rig=body.rig,
        plan=body.plan.model_dump(),
        strategy=body.strategy,
        n=body.n,
        until=body.until,
        material=body.material,
        notes=body.notes,
        priority=body.priority,
        operator=operator,
        tags=tuple(t.strip() for t in body.tags if t.strip()),
    )


def job_outs(state: State, session: Session, jobs: list[Job]) -> list[JobOut]:
    scan_of = {j.id: j.scan for j in jobs}
    scan_ids = [s.id for s in scan_of.values() if s is not None]
    done: dict[int, int] = {}
    stamps: dict[int, list[Any]] = {}
    if scan_ids:
        for scan_id, count in session.execute(
            select(Sample.scan_id, func.count(Sample.id)).where(Sample.scan_id.in_(scan_ids)).group_by(Sample.scan_id)
        ):
            done[scan_id] = count
    positions: dict[str, dict[int, int]] = {}
    out = []
    for j in jobs:
        scan = scan_of[j.id]
        stored = done.get(scan.id, 0) if scan is not None else 0
        eta = None
        plan = state.job_plan(j)
        if (
            j.state in (JobState.queued, JobState.running, JobState.paused)
            and j.rig in state.specs
            and plan.plan is not None
        ):
            if scan is not None and scan.id not in stamps:
                recent = session.scalars(
                    select(Sample.captured_at).where(Sample.scan_id == scan.id).order_by(Sample.order.desc()).limit(11)
                )
                stamps[scan.id] = list(recent)
            rig_row = session.get(RigRow, j.rig)
            eta = estimate(
                state.models[j.rig],
                plan.plan,
                j.n,
                j.n - stored,
                stamps.get(scan.id, []) if scan is not None else [],
                rig_row.sample_s if rig_row is not None else None,
            )
        position = None
        if j.state is JobState.queued:
            if j.rig not in positions:
                positions[j.rig] = {q.id: i for i, q in enumerate(queue(session, j.rig))}
            position = positions[j.rig].get(j.id)
        out.append(
            build(
                JobOut,
                j,
                tags=list(j.tags),
                plan=plan.summary,
                scan_id=scan.id if scan is not None else None,
                done=stored,
                pausing=scan is not None and scan.status == "pausing",
                eta_s=eta,
                queue_position=position,
            )
        )
    return out


def _job(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise ApiError(404, f"no job {job_id}")
    return job


@router.post("/jobs", response_model=JobOut, status_code=201, tags=["jobs"])
def submit_job(body: JobIn, who: Operator, state: State, session: Db) -> JobOut:
    """Queue a scan. Refused with 422 naming the field when the rig cannot do it."""
    job = submit(session, _request(body, who.who), _spec(state, body.rig).kinematics)
    return job_outs(state, session, [job])[0]


@router.get("/jobs/{job_id:id}/plan", response_model=JobPlanOut, tags=["jobs"])
def get_job_plan(job_id: DbId, _: Viewer, state: State, session: Db) -> JobPlanOut:
    """The job's whole plan as submitted (a job lists an explicit plan by its count), the points its rig runs,
    and for a hemisphere the pairs the rig cannot reach, each with its reason."""
    job = _job(session, job_id)
    plan = state.job_plan(job).plan
    excluded = plan.excluded if isinstance(plan, HemispherePlan) else ()
    return JobPlanOut(
        plan=job.plan,
        points=(len(plan.pairs) if isinstance(plan, HemispherePlan) else plan.grid.size) if plan is not None else 0,
        excluded=[_excluded(e) for e in excluded],
    )


def _excluded(e: Excluded) -> ExcludedOut:
    return ExcludedOut(
        light=DirectionIn(theta=e.light.theta, phi=e.light.phi),
        view=DirectionIn(theta=e.view.theta, phi=e.view.phi),
        reason=e.reason,
    )


INLINE_BYTES = 64 << 10  # a larger body (over ~800 pairs) is checked in the work process: seconds at 10,000 pairs
JOB_BODY = {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/JobIn"}}}, "required": True}


@router.post("/jobs/estimate", response_model=EstimateOut, tags=["jobs"], openapi_extra={"requestBody": JOB_BODY})
async def estimate_job(request: Request, _: Viewer, state: State) -> EstimateOut:
    """How long the job would take on its rig (checked as a submission would be; nothing is queued)."""
    raw = await request.body()
    rigs = await run_in_threadpool(_rigs_now, state)
    if len(raw) <= INLINE_BYTES:
        return await run_in_threadpool(estimate_of, raw, rigs)
    # parsing, checking and binding a 10,000-pair list holds an interpreter for about a second: not this one,
    # where the event loop and the rigs' workers run
    return await state.offload.run("estimate", estimate_of, raw, rigs)


RigNow = tuple[Kinematics, RigModel, tuple[int, int], float | None]  # the model's key: see `estimate_of`


def _rigs_now(state: State) -> dict[str, RigNow]:
    """What an estimate needs of each rig: its geometry, its motion model, and its measured time per sample."""
    with state.sessions() as session:
        measured = {row.name: row.sample_s for row in session.scalars(select(RigRow))}
    return {
        name: (spec.kinematics, state.models[name], (os.getpid(), id(state.models[name])), measured.get(name))
        for name, spec in state.specs.items()
    }


def estimate_of(raw: bytes, rigs: dict[str, RigNow]) -> EstimateOut:
    """The estimate for the job in the request body `raw`, refused as FastAPI would refuse it (`Invalid` with the
    same message) or as a submission would be. Runs on a request thread or in the work process, where each rig's
    model is kept under its server-side key, so its plans' travel is computed once there too."""
    if not raw.strip():
        raise Invalid(*validation_problem([{"loc": ("body",), "msg": "Field required"}]))
    try:
        body = JobIn.model_validate(json.loads(raw))
    except json.JSONDecodeError as e:
        raise Invalid(*validation_problem([{"loc": ("body", e.pos), "msg": "JSON decode error"}])) from None
    except UnicodeDecodeError:  # bytes that are no UTF-8 (or -16, -32) text: FastAPI's own answer to them
        raise ApiError(400, "There was an error parsing the body") from None
    except ValidationError as e:
        errors = [{**err, "loc": ("body", *err["loc"])} for err in e.errors(include_url=False)]
        raise Invalid(*validation_problem(errors)) from None
    if body.rig not in rigs:
        raise JobInvalid("rig", body.rig, f"the name of a configured rig: {', '.join(sorted(rigs)) or 'none'}")
    kinematics, sent, key, measured = rigs[body.rig]
    model = offload.kept(("rig model", key), lambda: sent)  # in the server itself: the model it sent
    path = validate(_request(body, ""), kinematics)
    seconds = estimate(model, path, body.n, body.n, (), measured)
    excluded = path.excluded if isinstance(path, HemispherePlan) else ()
    return EstimateOut(
        seconds=seconds,
        samples=body.n,
        basis="measured" if measured is not None else "motion model",
        points=len(path.pairs) if isinstance(path, HemispherePlan) else path.grid.size,
        excluded_count=len(excluded),
        excluded=[_excluded(e) for e in excluded[:MAX_EXCLUDED_SHOWN]],
    )


@router.get("/jobs", response_model=list[JobOut], tags=["jobs"])
def list_jobs(
    _: Viewer,
    state: State,
    session: Db,
    rig: str | None = None,
    job_state: Annotated[list[JobState] | None, Query(alias="state")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[JobOut]:
    query = select(Job).options(selectinload(Job.scan)).order_by(Job.id.desc()).limit(limit)  # scans in one query
    if rig is not None:
        query = query.where(Job.rig == rig)
    if job_state:
        query = query.where(Job.state.in_(job_state))
    return job_outs(state, session, list(session.scalars(query)))


@router.get("/jobs/{job_id:id}", response_model=JobOut, tags=["jobs"])
def get_job(job_id: DbId, _: Viewer, state: State, session: Db) -> JobOut:
    return job_outs(state, session, [_job(session, job_id)])[0]


@router.get("/jobs/{job_id:id}/events", response_model=list[EventOut], tags=["jobs"])
def job_events(
    job_id: DbId, _: Viewer, session: Db, samples: Annotated[bool, Query(description="with each stored sample")] = False
) -> list[EventOut]:
    """The job's history, oldest first: every state change (with who asked and why), retries, and with
    `samples=true` each stored sample."""
    _job(session, job_id)
    query = select(Event).where(Event.job_id == job_id)
    if not samples:
        query = query.where(Event.kind != "sample")
    return _events(session.scalars(query.order_by(Event.id)))


@router.patch("/jobs/{job_id:id}", response_model=JobOut, tags=["jobs"])
def patch_job(job_id: DbId, body: JobPatch, _: Operator, state: State, session: Db) -> JobOut:
    job = _job(session, job_id)
    if body.priority is not None:
        if job.state is not JobState.queued:
            raise ApiError(409, f"job {job_id} is {job.state}; only a queued job's priority can change", "priority")
        job.priority = body.priority
    if body.notes is not None:
        job.notes = body.notes
        if job.scan is not None:
            job.scan.notes = body.notes
    session.commit()
    return job_outs(state, session, [job])[0]


# how long a pause or cancel of a running job waits for the worker to store the sample in flight before it
# answers (a sample is a move and an exposure bracket: seconds); past it the answer says the job is still pausing
SETTLE_S = 15.0


def _act(state: State, session: Session, job_id: int, wanted: JobState, who: Principal) -> JobOut:
    job = _job(session, job_id)
    if wanted is JobState.running:
        row = session.get(RigRow, job.rig)
        if row is not None and row.state in HELD:
            raise ApiError(409, f"rig {job.rig} is {row.state} ({row.message}); reset it before resuming job {job_id}")
    was = job.state
    job = act(session, job_id, wanted, who.who, state.archive)
    if was is JobState.running and wanted is not JobState.running:
        _settle(session, job)
    return job_outs(state, session, [job])[0]


def _settle(session: Session, job: Job) -> None:
    """Wait (up to SETTLE_S) until the worker has stored the sample in flight of `job`, just paused or cancelled,
    so the answer counts it: its scan leaves "running"/"pausing" at the sample boundary. No wait for a rig that is
    offline (no worker takes a sample)."""
    deadline = time.monotonic() + SETTLE_S
    while time.monotonic() < deadline:
        session.rollback()  # end the read transaction: the worker's commits become visible
        scan, row = job.scan, session.get(RigRow, job.rig)
        if scan is None or scan.status not in ("running", "pausing") or job.state is JobState.running:
            return
        if row is None or rig_state(session, row)[0] == "offline":
            return
        time.sleep(0.05)


@router.post("/jobs/{job_id:id}/cancel", response_model=JobOut, tags=["jobs"])
def cancel_job(job_id: DbId, who: Operator, state: State, session: Db) -> JobOut:
    """Cancel: a queued or paused job at once, a running one at the next sample boundary (samples kept); the
    answer comes once the sample in flight is stored, or after 15 s."""
    return _act(state, session, job_id, JobState.cancelled, who)


@router.post("/jobs/{job_id:id}/pause", response_model=JobOut, tags=["jobs"])
def pause_job(job_id: DbId, who: Operator, state: State, session: Db) -> JobOut:
    """Pause at the next sample boundary; the job keeps its rig until resumed or cancelled. The answer comes once
    the sample in flight is stored (its scan "paused"), or after 15 s with `pausing` true (its scan "pausing")."""
    return _act(state, session, job_id, JobState.paused, who)


@router.post("/jobs/{job_id:id}/resume", response_model=JobOut, tags=["jobs"])
def resume_job(job_id: DbId, who: Operator, state: State, session: Db) -> JobOut:
    return _act(state, session, job_id, JobState.running, who)
