"""Events: written to the database with the change they report, streamed to watchers from there.

Contract: `publish(session, ...)` adds an event row to the caller's transaction (and, on PostgreSQL, a NOTIFY
that is delivered only if that transaction commits), so whoever changed something, in whatever process, every
watcher hears of it exactly once it is stored. `EventHub` is the API's side: one reader that wakes on NOTIFY
(PostgreSQL) or polls (SQLite), reads new rows by id and hands them to each subscriber's queue. A subscriber
that starts late first gets the stored events of the jobs it watches, then the live ones, with no gap.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncGenerator, Iterable
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Engine, func, select, text
from sqlalchemy.orm import Session, sessionmaker

from btfscan.store.models import Event

CHANNEL = "btfscan_events"
KEY_REVOKED = "key"  # an internal event: a key was revoked (every process's watchers check theirs); never sent
log = logging.getLogger(__name__)


def publish(
    session: Session, kind: str, payload: dict[str, Any], job: int | None = None, rig: str | None = None
) -> None:
    session.add(Event(kind=kind, job_id=job, rig=rig, payload=payload))
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_notify(:channel, '')"), {"channel": CHANNEL})


def as_message(event: Event) -> dict[str, Any]:
    return {
        "id": event.id,
        "kind": event.kind,
        "job": event.job_id,
        "rig": event.rig,
        "at": event.created_at.isoformat(),
        **event.payload,
    }


def describe(message: dict[str, Any]) -> str:
    """An event (as `as_message` gives it) in words: "paused by alice: emergency stop ...", "retry 2 of 3: ..."."""
    kind = message["kind"]
    if kind == "job" and "settled" in message:  # the sample in flight when it was paused, stored
        return f"job {message['job']} paused with {message['settled']} samples stored"
    if kind == "job":
        text = f"job {message['job']} {message['state']}"
        if message.get("by"):
            text += f" by {message['by']}"
        return text + (f": {message['error']}" if message.get("error") else "")
    if kind == "retry":
        return f"job {message['job']}: retry {message['attempt']} of {message['of']}: {message['error']}"
    if kind == "rig":
        return f"rig {message['rig']} {message['state']}" + (
            f": {message['message']}" if message.get("message") else ""
        )
    if kind == "queue":
        return f"queue of rig {message['rig']} reordered: jobs {', '.join(map(str, message['order']))}"
    if kind == "sample":
        return f"job {message['job']}: sample {message['order'] + 1} stored"
    if kind == "calibration":
        return f"rig {message['rig']} {message['state']}" + (
            f": {message['summary']}" if message.get("summary") else ""
        )
    return f"{kind} event"


@dataclass(eq=False)
class Subscriber:
    jobs: frozenset[int] | None  # None: every job and rig event
    queue: asyncio.Queue[dict[str, Any]] = field(default_factory=lambda: asyncio.Queue(maxsize=10_000))
    overflowed: bool = False

    def wants(self, message: dict[str, Any]) -> bool:
        return self.jobs is None or message["job"] in self.jobs


class EventHub:
    def __init__(self, engine: Engine, poll_s: float = 0.05) -> None:
        self.engine = engine
        self.sessions = sessionmaker(engine)
        self.poll_s = poll_s
        self.last_id = 0
        self.subscribers: set[Subscriber] = set()
        self._task: asyncio.Task[None] | None = None
        self._wake = asyncio.Event()
        self._revoked = asyncio.Event()  # set (and replaced) at each key revocation any process stores
        self._reads: set[asyncio.Future[Any]] = set()  # reads in worker threads, waited for on stop

    async def start(self) -> None:
        self.last_id = await asyncio.to_thread(self._max_id)
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._reads:  # a thread still reading holds a connection: let it give it back before the pool goes
            await asyncio.wait(self._reads)

    async def _in_thread(
        self, after: int, jobs: Iterable[int] | None = None, upto: int | None = None, internal: bool = False
    ) -> Any:
        future = asyncio.ensure_future(asyncio.to_thread(self._read, after, jobs, upto, internal))
        self._reads.add(future)
        future.add_done_callback(self._reads.discard)
        return await asyncio.shield(future)

    def _max_id(self) -> int:
        with self.sessions() as s:
            return int(s.scalar(select(func.max(Event.id))) or 0)

    def _read(
        self, after: int, jobs: Iterable[int] | None = None, upto: int | None = None, internal: bool = False
    ) -> list[dict[str, Any]]:
        with self.sessions() as s:
            query = select(Event).where(Event.id > after).order_by(Event.id).limit(5000)
            if not internal:  # what a watcher may be sent
                query = query.where(Event.kind != KEY_REVOKED)
            if jobs is not None:
                query = query.where(Event.job_id.in_(list(jobs)))
            if upto is not None:
                query = query.where(Event.id <= upto)
            return [as_message(e) for e in s.scalars(query)]

    async def _run(self) -> None:
        listener = asyncio.create_task(self._listen()) if self.engine.dialect.name == "postgresql" else None
        try:
            while True:
                # asyncio.timeout, not wait_for: Python 3.11's wait_for can swallow a cancel that meets a wake-up,
                # and then stop() waits for this loop forever
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(self.poll_s if listener is None else 1.0):
                        await self._wake.wait()
                self._wake.clear()
                try:
                    messages = await self._in_thread(self.last_id, internal=True)
                except Exception:  # the database is away for a moment: keep the subscribers, try again
                    log.exception("reading events failed; retrying")
                    await asyncio.sleep(1.0)
                    continue
                for m in messages:
                    self.last_id = m["id"]
                    self._deliver(m)
                if len(messages) == 5000:
                    self._wake.set()
        finally:
            if listener is not None:
                listener.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await listener

    async def _listen(self) -> None:
        import psycopg

        dsn = self.engine.url.set(drivername="postgresql").render_as_string(hide_password=False)
        while True:
            try:
                async with await psycopg.AsyncConnection.connect(dsn, autocommit=True) as conn:
                    await conn.execute(f"LISTEN {CHANNEL}")
                    self._wake.set()  # anything committed while we were not listening
                    async for _ in conn.notifies():
                        self._wake.set()
            except psycopg.Error:
                log.exception("LISTEN connection lost; reconnecting")
                await asyncio.sleep(1.0)

    async def revocation(self) -> None:
        """Return at the next key revocation stored by any process (the watchers then check their keys)."""
        await self._revoked.wait()

    def _deliver(self, message: dict[str, Any]) -> None:
        if message["kind"] == KEY_REVOKED:
            self._revoked.set()
            self._revoked = asyncio.Event()
            return
        for sub in list(self.subscribers):
            if sub.wants(message):
                try:
                    sub.queue.put_nowait(message)
                except asyncio.QueueFull:  # a client that does not read: cut it off rather than grow without end
                    sub.overflowed = True
                    self.subscribers.discard(sub)

    async def subscribe(self, jobs: frozenset[int] | None, after: int | None) -> AsyncGenerator[dict[str, Any]]:
        """The stored events after `after` (for watched jobs, all of theirs by default), then live ones."""
        sub = Subscriber(jobs)
        self.subscribers.add(sub)
        try:
            upto = self.last_id
            start = after if after is not None else (0 if jobs is not None else upto)
            sent = start
            while sent < upto:  # what was stored before this watcher came, in chunks
                batch = await self._in_thread(sent, jobs, upto)
                if not batch:
                    break
                for m in batch:
                    sent = m["id"]
                    yield m
            sent = max(sent, upto)
            while True:
                if sub.overflowed:
                    raise OverflowError("this watcher fell more than 10000 events behind")
                m = await sub.queue.get()
                if m["id"] > sent:
                    sent = m["id"]
                    yield m
        finally:
            self.subscribers.discard(sub)
