"""Camera mode in the worker: a sample's raw frames made into its image on a thread while the rig moves on.

Contract: a sample whose registration fails is measured again once, with the rig taken under the job's lock;
any other frame processing cannot use, or a second failure, is `SampleFailed` naming the sample and why.
"""

from __future__ import annotations

import asyncio

from sqlalchemy.orm import Session

from btfscan.rig.errors import RigError
from btfscan.rig.rectify import RegistrationFailed
from btfscan.rig.rig import Measurement, Rig
from btfscan.service.events import publish
from btfscan.service.samples import measure
from btfscan.store.models import Job


class SampleFailed(RuntimeError):
    """A sample that could not be made into an image even when measured again; says which and why."""


class Developing:
    """Camera mode: a sample's raw frames made into its image in a thread while the rig moves on. A sample
    whose registration fails is measured again once (the rig taken under `lock`, so the move waits for the
    one in flight); failing again, `SampleFailed` names the sample and both reasons."""

    def __init__(self, rig: Rig, lock: asyncio.Lock, session: Session, job: Job, retries: int) -> None:
        self.rig, self.lock, self.session, self.job, self.retries = rig, lock, session, job, retries

    def start(self, order: int, raw: Measurement) -> asyncio.Task[Measurement]:
        return asyncio.create_task(self._develop(order, raw))

    async def _develop(self, order: int, raw: Measurement) -> Measurement:
        try:
            return await asyncio.to_thread(self.rig.develop, raw)
        except RegistrationFailed as first:
            async with self.lock:
                error = f"sample {order}: registration failed ({first}); measuring it again"
                publish(self.session, "retry", {"attempt": 1, "of": 1, "error": error}, self.job.id, self.rig.name)
                self.session.commit()
                try:
                    again = await measure(self.session, self.rig, self.job, raw.light, raw.view, self.retries, True)
                except RigError as e:
                    raise SampleFailed(f"sample {order}: measuring it again failed: {e}") from e
            try:
                return await asyncio.to_thread(self.rig.develop, again)
            except RegistrationFailed as second:
                raise SampleFailed(f"sample {order}: registration failed twice: {first}; then: {second}") from second
        except (ValueError, RuntimeError) as e:  # a frame processing cannot use: the job stops with why
            raise SampleFailed(f"sample {order}: processing its frames failed: {e}") from e
