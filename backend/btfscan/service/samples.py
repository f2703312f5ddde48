"""One sample from the rig to the archive: measured with retries, then stored once its image is on disk.

Contract: `measure` retries a retryable rig fault (a timeout, a lost connection) `retries` times with backoff,
publishing each retry, and raises the last; `store` writes the image (in a thread) before its row and event
commit together, and `landed` waits for a store even while being cancelled, so a measured sample is never
dropped.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy.orm import Session, sessionmaker

from btfscan.geometry import Direction
from btfscan.imaging import mean_luminance
from btfscan.rig.errors import ConnectionLost, StageTimeout
from btfscan.rig.rig import Measurement, Rig
from btfscan.service.events import publish
from btfscan.store.archive import Archive
from btfscan.store.models import Job, RigRow, Sample, Scan, utcnow

RETRYABLE = (StageTimeout, ConnectionLost)


async def measure(
    session: Session, rig: Rig, job: Job, light: Direction, view: Direction, retries: int, raw: bool = False
) -> Measurement:
    """The rig's measurement (with `raw`, only moved and exposed: `rig.develop` makes its image)."""
    for attempt in range(retries + 1):
        try:
            return await (rig.expose(light, view) if raw else rig.measure(light, view))
        except RETRYABLE as e:
            if attempt == retries:
                raise
            publish(session, "retry", {"attempt": attempt + 1, "of": retries, "error": str(e)}, job.id, rig.name)
            session.commit()
            await asyncio.sleep(0.2 * 2**attempt)
    raise AssertionError("unreachable")


@dataclass(frozen=True)
class Taken:
    """A measured sample on its way to the archive."""

    order: int
    t: float
    light: Direction
    view: Direction
    m: Measurement
    captured_at: datetime
    eta_s: float
    sample_s: float | None  # time per sample besides the move, measured between the last two samples


async def store(
    sessions: sessionmaker[Session],
    scan: Scan,
    job: Job,
    x: Taken,
    developed: asyncio.Future[Measurement],
    archive: Archive,
) -> None:
    """Once the image is on disk (developed and written in threads while the next sample is measured), its row
    and its event, in one commit."""
    m = await developed
    x = Taken(x.order, x.t, x.light, x.view, m, x.captured_at, x.eta_s, x.sample_s)
    name, digest = await asyncio.get_running_loop().run_in_executor(
        None, archive.write_image, scan.folder, x.order, m.image
    )
    sample = Sample(
        scan_id=scan.id,
        order=x.order,
        theta_l=x.light.theta,
        phi_l=x.light.phi,
        theta_v=x.view.theta,
        phi_v=x.view.phi,
        axes=x.m.axes.as_dict(),
        exposures=list(x.m.exposures),
        mean_luminance=mean_luminance(x.m.image),
        image=name,
        sha256=digest,
        captured_at=x.captured_at,
        registration=m.registration,
    )
    payload = {
        "scan": scan.id,
        "order": x.order,
        "t": x.t,
        "theta_l": x.light.theta,
        "phi_l": x.light.phi,
        "theta_v": x.view.theta,
        "phi_v": x.view.phi,
        "axes": sample.axes,
        "mean_luminance": sample.mean_luminance,
        "registration": m.registration,
        "done": x.order + 1,
        "of": job.n,
        "eta_s": x.eta_s,
    }
    with sessions() as s:
        s.add(sample)
        publish(s, "sample", payload, job.id, job.rig)
        row = s.get(RigRow, job.rig)
        if row is not None:
            if x.sample_s is not None:  # for the next job's estimate
                row.sample_s = x.sample_s if row.sample_s is None else 0.8 * row.sample_s + 0.2 * x.sample_s
            row.position, row.seen_at = sample.axes, utcnow()
        s.commit()


async def landed(pending: asyncio.Task[None] | None) -> None:
    """Wait for the previous sample's store, even while being cancelled: a measured sample is never dropped."""
    if pending is not None:
        await asyncio.shield(pending)
