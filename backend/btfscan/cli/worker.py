"""`btfscan worker --rig NAME`: the process next to a rig that claims its jobs and runs them, one at a time.

On start it takes its rig, reconciles the rig's scans (reported, never dropped) and resumes a job it had left
running.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import os
import signal
from pathlib import Path
from typing import Any

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from btfscan.cli.db import database_url
from btfscan.rig.config import build_rig, load_config, select_rig
from btfscan.service.hosting import watch_parent
from btfscan.service.rigs import register_rig
from btfscan.service.worker import RigWorker
from btfscan.store.archive import Archive
from btfscan.store.db import check_schema, check_secrets, make_engine
from btfscan.store.models import RigRow, aware, utcnow


def cmd_worker(a: argparse.Namespace) -> None:
    spec = select_rig(load_config(a.config), a.rig)
    check_secrets(database_url(a))
    engine = make_engine(database_url(a))
    check_schema(engine)
    if a.health:
        _health(engine, a.rig, a.health)
        return
    sessions = sessionmaker(engine, expire_on_commit=False)
    archive = Archive(a.archive, a.archive_cache)
    archive.check()  # the bucket and its credentials: a clear error now, not at the first sample
    register_rig(sessions, spec)
    if a.end_with is not None:
        watch_parent(a.end_with)
    say = functools.partial(print, flush=True)
    worker = RigWorker(sessions, functools.partial(build_rig, spec), archive, poll_s=a.poll, report=say, name=spec.name)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, worker.stop)
        await worker.run(once=a.once)
        await worker.close()

    try:
        asyncio.run(main())
    finally:
        engine.dispose()


def _health(engine: Engine, rig: str, within: float) -> None:
    """Exit 0 when the rig's worker has beaten within `within` seconds (a container health check)."""
    with Session(engine) as s:
        row = s.get(RigRow, rig)
        seen = row.seen_at if row is not None else None
    engine.dispose()
    age = (utcnow() - aware(seen)).total_seconds() if seen is not None else None
    if age is None or age > within:
        print(f"rig {rig}: no heartbeat " + (f"for {age:.0f} s" if age is not None else "yet"))
        raise SystemExit(1)
    print(f"rig {rig}: heartbeat {age:.1f} s ago")


def add_commands(sub: Any) -> None:
    w = sub.add_parser("worker", help="claim and run the scan jobs of one rig")
    w.add_argument("--rig", required=True, help="the rig's name in the configuration")
    w.add_argument(
        "--config",
        type=Path,
        default=os.environ.get("BTFSCAN_CONFIG") or None,
        help="rig configuration (TOML); default: $BTFSCAN_CONFIG, else the embedded simulated rig",
    )
    w.add_argument("--url", help="database URL (default: $BTFSCAN_DATABASE_URL, else sqlite:///btfscan.db)")
    w.add_argument(
        "--archive",
        default=os.environ.get("BTFSCAN_ARCHIVE", "archive"),
        help="the archive: a folder or s3://bucket/prefix (default: $BTFSCAN_ARCHIVE, else ./archive)",
    )
    w.add_argument(
        "--archive-cache",
        type=Path,
        default=os.environ.get("BTFSCAN_ARCHIVE_CACHE") or None,
        help="an s3:// archive's working copy on this machine (default: $BTFSCAN_ARCHIVE_CACHE, else ~/.cache)",
    )
    w.add_argument("--once", action="store_true", help="exit when no job is waiting")
    w.add_argument("--poll", type=float, default=1.0, help="seconds between looks at an empty queue")
    w.add_argument(
        "--end-with", type=int, metavar="PID", help="exit at once when process PID ends (the server that started it)"
    )
    w.add_argument("--health", type=float, metavar="S", help="only check that the rig's worker beat within S seconds")
    w.set_defaults(func=cmd_worker)
