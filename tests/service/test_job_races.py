"""A cancel and a claim (and a pause and a completion) that meet: one transition after the other, never one
written over the other. Two threads hammer the same jobs on SQLite and PostgreSQL, as an operator's requests
and a worker do; every job's history must then be a path of the state table, ending in the state it has."""

from __future__ import annotations

import itertools
import random
import threading
import time
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from btfscan.geometry import InPlanePath
from btfscan.rig.kinematics import Kinematics
from btfscan.service.jobs import JobMoved, JobRequest, act, claim, set_state, submit
from btfscan.store.archive import Archive
from btfscan.store.models import Event, Job, JobState
from btfscan.store.states import FINAL, IllegalTransition, check_transition

PLAN = InPlanePath(-30, 30, 2, -10).to_json()
JOBS = 80


def histories(sessions: sessionmaker[Session]) -> dict[int, list[JobState]]:
    with sessions() as s:
        events = s.scalars(select(Event).where(Event.kind == "job").order_by(Event.id)).all()
        found: dict[int, list[JobState]] = {}
        for e in events:
            if e.job_id is not None and "state" in e.payload:
                found.setdefault(e.job_id, []).append(JobState(e.payload["state"]))
        return found


def check_histories(sessions: sessionmaker[Session], ids: list[int]) -> None:
    seen = histories(sessions)
    with sessions() as s:
        for job_id in ids:
            states = seen[job_id]
            assert states[0] is JobState.queued, (job_id, states)
            for a, b in itertools.pairwise(states):
                check_transition(a, b, job_id)  # e.g. cancelled -> running: a cancel written over by a claim
            job = s.get(Job, job_id)
            assert job is not None
            assert job.state is states[-1], (job_id, job.state, states)


def worker(sessions: sessionmaker[Session], stop: threading.Event, rng: random.Random, errors: list[str]) -> None:
    """Claims the next job and ends it at once (its samples do not matter here), as a rig's worker does."""
    try:
        work(sessions, stop, rng)
    except Exception as e:  # a thread's error would otherwise pass unseen
        errors.append(f"{type(e).__name__}: {e}")


def work(sessions: sessionmaker[Session], stop: threading.Event, rng: random.Random) -> None:
    while not stop.is_set():
        with sessions() as s:
            job = claim(s, "sim")
            if job is None:
                time.sleep(0.001)
                continue
            time.sleep(rng.uniform(0, 0.002))
            s.refresh(job, ["state"])
            if job.state is JobState.running:  # else cancelled or paused by the operator: nothing to run now
                try:
                    set_state(s, job, JobState.completed)
                    s.commit()
                except JobMoved:  # cancelled or paused meanwhile: the next claim takes it up (or not)
                    pass


def operator(sessions: sessionmaker[Session], archive: Archive, ids: list[int], rng: random.Random) -> None:
    """Cancels, or pauses then resumes or cancels, every job, as requests to the API do."""
    for job_id in ids:
        with sessions() as s:
            try:
                if rng.random() < 0.3:
                    act(s, job_id, JobState.paused, "operator", archive)
                    time.sleep(rng.uniform(0, 0.002))
                    act(s, job_id, rng.choice([JobState.running, JobState.cancelled]), "operator", archive)
                else:
                    act(s, job_id, JobState.cancelled, "operator", archive)
            except IllegalTransition:  # it ended first (completed): a cancel has nothing left to stop
                pass


def test_cancel_and_claim_hammered_together_are_each_one_transition(env: Any) -> None:
    sessions, archive = env
    with sessions() as s:
        ids = [submit(s, JobRequest("sim", PLAN, "uniform", 4, "green-resin"), Kinematics()).id for _ in range(JOBS)]
    stop = threading.Event()
    errors: list[str] = []
    thread = threading.Thread(target=worker, args=(sessions, stop, random.Random(1), errors))  # one per rig
    thread.start()
    try:
        operator(sessions, archive, ids, random.Random(7))
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the worker takes what was resumed or left
            with sessions() as s:
                left = s.scalars(select(Job).where(Job.state.not_in(list(FINAL)))).all()
                if not left:
                    break
            time.sleep(0.01)
    finally:
        stop.set()
        thread.join()
    assert errors == []
    check_histories(sessions, ids)
    with sessions() as s:
        ended = {j.id: j.state for j in s.scalars(select(Job))}
    assert all(state in FINAL for state in ended.values()), ended  # nothing left waiting or running
    assert JobState.cancelled in ended.values()  # the race was run: cancels met queued or running jobs
    assert JobState.completed in ended.values()
