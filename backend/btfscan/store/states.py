"""The job state machine: one table of allowed transitions; anything else is an error with the reason.

queued -> running -> completed | failed | cancelled; running <-> paused; queued or paused -> cancelled.
A job's scan is reserved when it is queued, so both ids are known from the start: see SCAN_OPEN.
"""

from __future__ import annotations

from btfscan.store.models import JobState

TRANSITIONS: dict[JobState, frozenset[JobState]] = {
    JobState.queued: frozenset({JobState.running, JobState.cancelled}),
    JobState.running: frozenset({JobState.paused, JobState.completed, JobState.failed, JobState.cancelled}),
    JobState.paused: frozenset({JobState.running, JobState.cancelled, JobState.failed}),
    JobState.completed: frozenset(),
    JobState.failed: frozenset(),
    JobState.cancelled: frozenset(),
}
FINAL = frozenset(s for s, nexts in TRANSITIONS.items() if not nexts)
# a scan whose job has not ended: reserved at submission ("queued"), then being taken; its folder is not a
# finished dataset yet (no evaluation, reconstruction or export of it; its manifest is written when it ends).
# "pausing": its job is paused and the sample in flight is still being taken (it becomes "paused" when stored)
SCAN_OPEN = ("queued", "running", "pausing", "paused")


class IllegalTransition(ValueError):
    """A job asked to move to a state it cannot reach from where it is."""

    def __init__(self, job_id: int | None, current: JobState, wanted: JobState) -> None:
        allowed = ", ".join(sorted(TRANSITIONS[current])) or "none: it is finished"
        who = f"job {job_id}" if job_id is not None else "the job"
        super().__init__(f"{who} is {current}; it cannot become {wanted} (from {current}: {allowed})")
        self.current, self.wanted = current, wanted


def check_transition(current: JobState, wanted: JobState, job_id: int | None = None) -> None:
    if wanted not in TRANSITIONS[current]:
        raise IllegalTransition(job_id, current, wanted)
