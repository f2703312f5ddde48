"""What the archive's background work on a scan shares (evaluations, reconstructions): the running and failed
ones by scan id, a limit on how many run at once, the finished one's record read back from the scan folder,
and that record written whole.

Contract: `Tasks.claim` records a task as running, or refuses (`NotPossible`) a second one on the same scan
and one beyond `limit`; `update` and `fail` change it under the lock; `finish` writes its record to a hidden
file and moves it into place, then forgets it; `get` answers the running or failed one, else the stored record
(`NotPossible` naming the scan if it cannot be read), else None. A failure is kept until the next claim.
A claimed task leaves a marker beside its record (`.NAME.running`, naming its process) until it finishes or
fails: a task whose process was killed is answered as failed ("interrupted"), never as the previous record.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar, cast

from pydantic import BaseModel, ValidationError

from btfscan.hemisphere import HemispherePlan
from btfscan.reconstruction.prior import PriorError, shipped
from btfscan.service.errors import Invalid, NotPossible
from btfscan.store.archive import process_gone, process_tag


class Record(Protocol):
    """What a task's record (a pydantic model) has beside its own fields."""

    state: str  # "running", "done" or "failed"


R = TypeVar("R", bound=BaseModel)


class Tasks(Generic[R]):
    """One server's background tasks of one kind, named in messages by `noun` ("evaluation") and `done_as`
    ("evaluated")."""

    def __init__(self, model: type[R], noun: str, done_as: str, limit: int) -> None:
        self.current: dict[int, R] = {}  # scan id -> running or failed
        self.lock = threading.Lock()
        self.model, self.noun, self.done_as, self.limit = model, noun, done_as, limit

    def claim(
        self, scan_id: int, started: R, doing: Callable[[R], str], busy: Callable[[list[int]], str], record: Path
    ) -> None:
        """Record `started` as running on `scan_id` (and its marker beside `record`); refused while one runs on
        it (`doing(it)` says how far; or another server's, by its marker) or `limit` run (`busy(their ids)`)."""
        with self.lock:
            running = {k: r for k, r in self.current.items() if cast(Record, r).state == "running"}
            if scan_id in running:
                raise NotPossible(f"scan {scan_id} is being {self.done_as} ({doing(running[scan_id])})")
            elsewhere = self._marked(record)
            if elsewhere is not None and not elsewhere[0]:
                raise NotPossible(f"scan {scan_id} is being {self.done_as} by another server")
            if len(running) >= self.limit:
                raise NotPossible(busy(sorted(running)))
            marker = _marker(record)
            marker.write_text(json.dumps({"by": process_tag(), "task": started.model_dump(mode="json")}))
            self.current[scan_id] = started

    def ended(self, scan_id: int, **change: Any) -> R:
        """The running task as it will be stored, changed so; not shown as such until `finish` has written it
        (a client that sees it done finds its record and its files in place)."""
        with self.lock:
            return self.current[scan_id].model_copy(update=change)

    def update(self, scan_id: int, **change: Any) -> R:
        with self.lock:
            self.current[scan_id] = self.current[scan_id].model_copy(update=change)
            return self.current[scan_id]

    def fail(self, scan_id: int, error: Exception, root: Path, record: Path) -> None:
        """Keep the failure with its message (the scan's folder not named: a viewer sees it) until the next claim."""
        self.update(scan_id, state="failed", error=f"{type(error).__name__}: {error}".replace(str(root), "the scan"))
        _marker(record).unlink(missing_ok=True)

    def finish(self, scan_id: int, out: R, record: Path) -> None:
        """Write `out` whole as the scan's record, then forget the running task."""
        tmp = record.with_name(f".{record.name}.tmp")
        tmp.write_text(out.model_dump_json(indent=1), encoding="utf-8")
        tmp.replace(record)
        _marker(record).unlink(missing_ok=True)
        with self.lock:
            del self.current[scan_id]

    def _marked(self, record: Path) -> tuple[bool, R] | None:
        """Whether the process that left a marker beside `record` has ended, and its task; None if none reads."""
        marker = _marker(record)
        try:
            found = json.loads(marker.read_text(encoding="utf-8"))
            task = self.model.model_validate(found["task"])
            return process_gone(str(found["by"]), time.time() - marker.stat().st_mtime), task
        except (OSError, ValueError, KeyError, TypeError, ValidationError):
            return None

    def get(self, scan_id: int, record: Path, remake: str) -> R | None:
        """The running or failed task, else the stored record, else None; `remake` says what to do if unreadable."""
        with self.lock:
            current = self.current.get(scan_id)
        if current is not None:
            return current
        marked = self._marked(record)
        if marked is not None:  # claimed, neither finished nor failed here: another server's, or killed
            gone, task = marked
            if not gone:
                return task
            when = getattr(task, "created_at", None)
            since = f" (started {when:%Y-%m-%d %H:%M:%S} UTC)" if when is not None else ""
            reason = f"interrupted: the server stopped while it ran{since}; {remake}"
            return task.model_copy(update={"state": "failed", "error": reason})
        if not record.is_file():
            return None
        try:
            return self.model.model_validate_json(record.read_text(encoding="utf-8"))
        except (ValidationError, OSError, UnicodeDecodeError) as e:
            raise NotPossible(
                f"the stored {self.noun} of scan {scan_id} cannot be read ({type(e).__name__}); {remake}"
            ) from None


def check_prior(plan: HemispherePlan, method: str) -> None:
    """`Invalid` naming `method` if it is the prior's and the shipped prior does not cover `plan`."""
    if method == "prior":
        try:
            shipped().rows_for(plan)
        except PriorError as e:
            raise Invalid(f"method: {e}", "method") from None


def _marker(record: Path) -> Path:
    return record.with_name(f".{record.name}.running")
