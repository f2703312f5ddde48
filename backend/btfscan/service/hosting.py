"""Where the server's embedded rig workers run: each in a process of its own (`WorkerProcess`, the default),
or on a thread of the server's process (`EmbeddedWorker`, which tests use to reach into the worker).

Contract: a worker process is `btfscan worker` for that rig, ends with the server (even a SIGKILLed one:
`end_with`) and is started again after `RESTART_S` when it fails, but not when it refuses to start (exit 2:
its rig is served by another worker, the configuration or the schema is wrong). In a process of its own a
worker shares no interpreter with the requests the server answers, so a flood of them does not slow a scan.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from typing import TYPE_CHECKING

from btfscan.service.rigs import RigTaken

if TYPE_CHECKING:  # the work process (service/offload.py) ends with the server too, and needs no worker
    from btfscan.service.worker import RigWorker
    from btfscan.store.archive import Archive

log = logging.getLogger("btfscan.api")

RESTART_S = 5.0  # a worker that failed is started again after this long
STOP_S = 30.0  # a worker told to stop gets this long to finish (its running job resumes later from its samples)
PARENT_POLL_S = 0.5  # without pidfds: how often a child looks whether the server is still there
REFUSED = 2  # the exit code of a `btfscan worker` that refuses to start (starting it again would not help)


def end_with(parent: int) -> None:
    """Block until the process `parent` has ended, then end this process at once (a thread's target): a child
    of a SIGKILLed server would otherwise go on alone (and keep its rig's lease)."""
    try:
        handle = os.pidfd_open(parent)  # that very process, even if its number is used again later
    except (AttributeError, OSError):
        handle = None
    if handle is not None:
        select.select([handle], [], [])  # readable once it has ended
    else:
        with contextlib.suppress(ProcessLookupError):
            while True:
                os.kill(parent, 0)
                time.sleep(PARENT_POLL_S)
    os._exit(0)


def watch_parent(parent: int) -> None:
    """End this process when `parent` ends (see `end_with`), from a daemon thread."""
    threading.Thread(target=end_with, args=(parent,), name="ends-with-the-server", daemon=True).start()


class WorkerProcess:
    """A rig's worker as `btfscan worker --rig NAME` beside the server, over the server's database, archive
    and rig configuration; a supervising thread starts it again after `RESTART_S` if it fails."""

    def __init__(self, rig: str, database_url: str, archive: Archive, config: os.PathLike[str] | None):
        self.rig = rig
        self.name = f"worker-{rig}"
        self.command = [sys.executable, "-m", "btfscan.cli", "worker", "--rig", rig]
        self.command += ["--archive", archive.url, "--end-with", str(os.getpid())]
        if archive.remote:  # the server's working copy: its cached images serve both
            self.command += ["--archive-cache", str(archive.root)]
        env = {**os.environ, "BTFSCAN_DATABASE_URL": database_url}  # not on the command line: `ps` shows that
        if config is not None:
            self.command += ["--config", os.fspath(config)]
        else:
            env.pop("BTFSCAN_CONFIG", None)  # the embedded simulated rig, as the server has it
        self.env = env
        self.process: subprocess.Popen[bytes] | None = None
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._supervise, name=self.name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _supervise(self) -> None:
        while not self._stopping.is_set():
            with self._lock:
                if self._stopping.is_set():
                    return
                # a session of its own: a Ctrl-C at the server's terminal reaches the server alone, which then
                # stops its workers itself (the worker would otherwise stop first and look like a failure)
                self.process = subprocess.Popen(
                    self.command, env=self.env, stdin=subprocess.DEVNULL, start_new_session=True
                )
            code = self.process.wait()
            if self._stopping.is_set():
                return
            if code == REFUSED:
                log.error("the worker of rig %s does not start (its message is above)", self.rig)
                return
            log.error("the worker of rig %s ended (exit %s); starting it again in %g s", self.rig, code, RESTART_S)
            self._stopping.wait(RESTART_S)

    def shutdown(self, timeout: float = STOP_S) -> None:
        """Tell the worker to stop (SIGTERM: it finishes its sample and leaves its job to resume), after
        `timeout` seconds kill it."""
        with self._lock:
            self._stopping.set()
            process = self.process
        if process is not None and process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                log.warning("the worker of rig %s did not stop within %g s; killing it", self.rig, timeout)
                process.kill()
                process.wait()
        self._thread.join(timeout)


class EmbeddedWorker(threading.Thread):
    """A rig's worker on its own thread and event loop (drivers' clients are bound to the loop they run on).
    A worker that fails (the database away for a moment, a driver's bug) is started again after `RESTART_S`;
    one that finds its rig served by another worker is not."""

    RESTART_S = RESTART_S

    def __init__(self, worker: RigWorker) -> None:
        super().__init__(name=f"worker-{worker.name}", daemon=True)
        self.worker = worker
        self.loop: asyncio.AbstractEventLoop | None = None
        self.ready = threading.Event()

    def run(self) -> None:
        async def main() -> None:
            self.loop = asyncio.get_running_loop()
            self.ready.set()
            try:
                while not self.worker.stopping:
                    try:
                        await self.worker.run()
                    except RigTaken as e:
                        log.error("the worker of rig %s does not start: %s", self.worker.name, e)
                        return
                    except Exception:
                        log.exception("the worker of rig %s failed; restarting it", self.worker.name)
                        await self.worker.pause(self.RESTART_S)
            finally:
                await self.worker.close()

        try:
            asyncio.run(main())
        except Exception:
            log.exception("the worker of rig %s stopped", self.worker.name)
        finally:
            self.ready.set()

    def shutdown(self, timeout: float = STOP_S) -> None:
        self.ready.wait(5.0)
        if self.loop is not None and self.is_alive():
            self.loop.call_soon_threadsafe(self.worker.stop)
        self.join(timeout)
