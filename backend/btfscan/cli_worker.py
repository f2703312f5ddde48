"""`btfscan worker --rig NAME`: the process next to a rig that claims its jobs and runs them, one at a time.

On start it reconciles the archive (reported, never dropped) and resumes a job it had left running.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
from pathlib import Path
from typing import Any

from sqlalchemy.orm import sessionmaker

from btfscan.cli_db import database_url
from btfscan.rig.config import build_rig, load_config, select_rig
from btfscan.service.rigs import register_rig
from btfscan.service.worker import RigWorker
from btfscan.store.archive import Archive
from btfscan.store.db import check_schema, make_engine


def cmd_worker(a: argparse.Namespace) -> None:
    spec = select_rig(load_config(a.config), a.rig)
    engine = make_engine(database_url(a))
    check_schema(engine)
    sessions = sessionmaker(engine, expire_on_commit=False)
    archive = Archive(a.archive)
    register_rig(sessions, spec)
    with sessions() as s:
        print(f"worker for rig {a.rig}: {archive.reconcile(s)}", flush=True)
    worker = RigWorker(sessions, build_rig(spec), archive, poll_s=a.poll)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, worker.stop)
        await worker.run(once=a.once)
        await worker.rig.stage.close()

    try:
        asyncio.run(main())
    finally:
        engine.dispose()


def add_commands(sub: Any) -> None:
    w = sub.add_parser("worker", help="claim and run the scan jobs of one rig")
    w.add_argument("--rig", required=True)
    w.add_argument("--config", type=Path, help="rig configuration (TOML); default: the embedded simulated rig")
    w.add_argument("--url", help="database URL (default: $BTFSCAN_DATABASE_URL, else sqlite:///btfscan.db)")
    w.add_argument("--archive", type=Path, default=Path("archive"), help="archive folder (default ./archive)")
    w.add_argument("--once", action="store_true", help="exit when no job is waiting")
    w.add_argument("--poll", type=float, default=1.0, help="seconds between looks at an empty queue")
    w.set_defaults(func=cmd_worker)
