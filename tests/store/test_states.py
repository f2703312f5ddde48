"""The job state table: every allowed move works, every other one is refused with the reason."""

from __future__ import annotations

import itertools

import pytest

from btfscan.store.models import JobState
from btfscan.store.states import FINAL, TRANSITIONS, IllegalTransition, check_transition

ALLOWED = {
    ("queued", "running"),
    ("queued", "cancelled"),
    ("running", "paused"),
    ("running", "completed"),
    ("running", "failed"),
    ("running", "cancelled"),
    ("paused", "running"),
    ("paused", "cancelled"),
    ("paused", "failed"),
}


@pytest.mark.parametrize(("a", "b"), list(itertools.product(JobState, JobState)))
def test_exactly_the_documented_transitions_are_allowed(a: JobState, b: JobState) -> None:
    if (a.value, b.value) in ALLOWED:
        check_transition(a, b)
    else:
        with pytest.raises(IllegalTransition, match=f"is {a.value}; it cannot become {b.value}"):
            check_transition(a, b, job_id=7)


def test_finished_jobs_say_so() -> None:
    assert {JobState.completed, JobState.failed, JobState.cancelled} == FINAL
    with pytest.raises(IllegalTransition, match=r"job 3 is completed; it cannot become running \(from completed: none"):
        check_transition(JobState.completed, JobState.running, 3)
    assert all(TRANSITIONS[s] == frozenset() for s in FINAL)
