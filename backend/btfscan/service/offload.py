"""Work that holds an interpreter for long (a sphere preview, the check of a 10,000-pair plan) done in a process
of its own, so the server's event loop (and rig workers on its threads, `worker_threads`) do not wait behind it.

Contract: `Offload.run(kind, fn, *args)` runs `fn(*args)` in the work process and gives back its result or the
error it raised (one that does not pickle back as a `RuntimeError` naming it); at most `LIMITS[kind]` calls of
a kind are under way or waiting at once, beyond that `Busy`. While a call runs the caller may say its client
left: the call's flag is set, the caller gets `Cancelled` at once and the call no longer counts against its
kind (work that checks `cancelled()` stops at its next check; one not started yet is dropped). Such a call
keeps its flag until it has stopped, and there are as many flags again as calls allowed: a page that leaves
and comes back is not refused because of its own earlier preview, which a busy machine may not have stopped yet.
The work process ends with the server (even a SIGKILLed one) and is started again if it died.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import pickle
import threading
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from btfscan.service.errors import Busy, Invalid
from btfscan.service.hosting import watch_parent

T = TypeVar("T")

LIMITS = {"sphere": 2, "estimate": 4}  # calls of a kind under way or waiting; more is a 503 with Retry-After
DOING = {"sphere": "rendering {} sphere previews", "estimate": "estimating {} long plans"}  # what Busy says
POLL_S = 0.2  # how often a waiting caller asks whether its client is still there
NICE = 10  # a work process's priority below the server's (its rig workers' timing matters, a preview's less)


class Cancelled(RuntimeError):
    """The work was stopped because its client left."""


def processes() -> int:
    """Work processes: one core is left to the server and its workers (one process on 2 cores, at most 2)."""
    return max(1, min(2, (os.cpu_count() or 2) - 1))


class Offload:
    """The server's work process(es), started at the first call."""

    def __init__(self, limits: dict[str, int] | None = None, workers: int | None = None) -> None:
        self.limits = dict(limits or LIMITS)
        self.workers = workers or processes()
        self._context = multiprocessing.get_context("forkserver")  # not fork: the server has threads
        self._context.set_forkserver_preload(["btfscan.service.previews", "btfscan.service.jobs"])  # each start
        self._slots = 2 * sum(self.limits.values())  # the calls allowed, and as many stopping
        self._flags = self._context.Array("b", self._slots, lock=False)  # 1: the call in that slot is cancelled
        self._free = list(range(self._slots))
        self._taken = dict.fromkeys(self.limits, 0)
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None

    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    self.workers, mp_context=self._context, initializer=_start, initargs=(self._flags, os.getpid())
                )
            return self._pool

    def _take(self, kind: str) -> int:
        with self._lock:
            if self._taken[kind] >= self.limits[kind]:
                raise Busy(self._doing(kind))
            if not self._free:  # every flag is held: by calls under way, and calls whose clients left, stopping
                raise Busy("the server is still stopping work whose clients left; ask again in a moment")
            self._taken[kind] += 1
            slot = self._free.pop()
            self._flags[slot] = 0
            return slot

    def _give(self, kind: str, slot: int, submitted: Future[Any] | None, handover: Handover) -> None:
        """The call no longer counts against its kind; its flag is free once its work has ended (work still
        under way is told to stop: its client left, or its caller was cancelled). A submission still under way
        settles the flag itself once it has handed the work over (`_hand`)."""
        with self._lock:
            self._taken[kind] -= 1
        if submitted is None or not submitted.done():  # work that ended has nothing to stop
            self._flags[slot] = 1
        with handover.lock:
            handover.abandoned = True
            if not handover.ended:
                return
            submitted = submitted or handover.submitted
        self._settle(slot, submitted)

    def _hand(self, handover: Handover, slot: int, fn: Callable[..., T], args: tuple[Any, ...]) -> Future[T]:
        """On a thread: the submission, and the flag's settling if the caller gave the call up meanwhile."""
        submitted: Future[T] | None = None
        try:
            submitted = self._submit(slot, fn, args)
            return submitted
        finally:
            with handover.lock:
                handover.ended, handover.submitted = True, submitted
                abandoned = handover.abandoned
            if abandoned:
                self._settle(slot, submitted)

    def _settle(self, slot: int, submitted: Future[Any] | None) -> None:
        if submitted is None or submitted.done() or submitted.cancel():  # cancel(): it had not started
            self._release(slot)
        else:
            submitted.add_done_callback(lambda _: self._release(slot))

    def _release(self, slot: int) -> None:
        with self._lock:
            self._free.append(slot)

    def busy(self, kind: str) -> int:
        """Calls of `kind` under way or waiting."""
        with self._lock:
            return self._taken[kind]

    def refuse_if_full(self, kind: str) -> None:
        """`Busy` now if a call of `kind` would be refused (before the caller reads what the call needs)."""
        with self._lock:
            full = self._taken[kind] >= self.limits[kind]
        if full:
            raise Busy(self._doing(kind))

    def _doing(self, kind: str) -> str:
        doing = DOING.get(kind, "making {} such requests").format(self.limits[kind])
        return f"the server is {doing} already; ask again in a moment"

    async def run(
        self, kind: str, fn: Callable[..., T], *args: Any, gone: Callable[[], Awaitable[bool]] | None = None
    ) -> T:
        """`fn(*args)` in the work process; `gone`: asked every `POLL_S` while it is handed over and while it
        runs, True once the client left (`Cancelled` at once; the work is told to stop)."""
        slot = self._take(kind)
        submitted: Future[T] | None = None
        # a submission may start the work process (seconds on a loaded machine): on a thread, and watched, so
        # that a client who leaves meanwhile does not hold the call's place until the process is there
        handover = Handover()
        handing = asyncio.ensure_future(asyncio.to_thread(self._hand, handover, slot, fn, args))
        handing.add_done_callback(_retrieved)  # a hand-over given up and then failed is not an error
        try:
            while not (await asyncio.wait({handing}, timeout=POLL_S))[0]:
                if gone is not None and await gone():
                    raise Cancelled("the client left")
            submitted = handing.result()
            future = asyncio.wrap_future(submitted)
            future.add_done_callback(_retrieved)  # an answer no one waits for any more is not an error
            while True:
                done, _ = await asyncio.wait({future}, timeout=POLL_S)
                if done:
                    break
                if gone is not None and await gone():
                    raise Cancelled("the client left")  # the work is told to stop as the call is given back
            try:
                return future.result()
            except BrokenProcessPool:  # the work process died (killed, out of memory): started again next time
                self._restart()
                raise Busy("the server's work process stopped and is being started again; ask again") from None
        finally:
            self._give(kind, slot, submitted, handover)

    def _submit(self, slot: int, fn: Callable[..., T], args: tuple[Any, ...]) -> Future[T]:
        try:
            return self._executor().submit(_call, slot, fn, args)
        except BrokenProcessPool:  # it died since the last call
            self._restart()
            return self._executor().submit(_call, slot, fn, args)

    def _restart(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


class Handover:
    """A call being handed to the work process, and whether its caller gave it up meanwhile (whichever of the
    two ends last settles the call's flag)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.ended = self.abandoned = False
        self.submitted: Future[Any] | None = None


def _retrieved(future: asyncio.Future[Any]) -> None:
    if not future.cancelled():
        future.exception()


# --- in the work process ---

_flags: Any = None
_slot: int | None = None
_kept: OrderedDict[Any, Any] = OrderedDict()  # what a process keeps between calls (see `kept`)
_kept_lock = threading.Lock()  # in the server, request threads call it too


def _start(flags: Any, server: int) -> None:
    global _flags
    _flags = flags
    # the rigs' workers come first: this process runs when a core has nothing else to do (Linux's idle class),
    # else at a lower priority
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        with contextlib.suppress(OSError):
            os.nice(NICE)
    # a pool worker never sees its call queue close (it holds both ends) and keeps the forkserver alive, so
    # nothing else would end it once the server is gone
    watch_parent(server)


def cancelled() -> bool:
    """In work run by `Offload.run`: whether its client left (False elsewhere)."""
    return _flags is not None and _slot is not None and bool(_flags[_slot])


def kept(key: Any, make: Callable[[], T], most: int = 64) -> T:
    """What `make()` made under `key` the first time in this process (the `most` used last are kept): the work
    process's own caches, which the calls' pickled arguments cannot be (a new object each call)."""
    with _kept_lock:
        if key in _kept:
            _kept.move_to_end(key)
            return _kept[key]  # type: ignore[no-any-return]
        made = _kept[key] = make()
        while len(_kept) > most:
            _kept.popitem(last=False)
        return made


def _call(slot: int, fn: Callable[..., T], args: tuple[Any, ...]) -> T:
    global _slot
    _slot = slot
    try:
        return fn(*args)
    except Exception as e:
        raise _portable(e) from None
    finally:
        _slot = None


def _portable(e: Exception) -> Exception:
    """`e` as it can travel back to the server: itself if it pickles, else a 422 for a refusal that names its
    field and a `RuntimeError` naming it for anything else."""
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:
        if isinstance(e, ValueError) and isinstance(getattr(e, "field", None), str):
            return Invalid(str(e), e.field)  # type: ignore[attr-defined]
        return RuntimeError(f"{type(e).__name__}: {e}")
