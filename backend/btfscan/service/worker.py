"""The worker loop: ask the sampler, move, capture, store, tell, publish; resumable after any crash.

Contract: `run_job` runs one claimed job to its end (or to a pause or cancel at a sample boundary). Each
image is on disk before its row is committed, and a fresh sampler is told the stored samples first, so a
worker killed at any moment resumes with no sample lost and none repeated.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from btfscan.exr import read_exr
from btfscan.geometry import Direction, InPlanePath
from btfscan.imaging import mean_luminance
from btfscan.rig.errors import RigError
from btfscan.rig.rig import Rig
from btfscan.sampling import make_sampler
from btfscan.service.jobs import transition
from btfscan.store.archive import Archive
from btfscan.store.models import Job, JobState, Sample, Scan, utcnow

Publish = Callable[[dict[str, Any]], None]


def _scan_for(session: Session, job: Job, archive: Archive) -> Scan:
    if job.scan is not None:
        return job.scan
    scan = Scan(
        job=job,
        rig=job.rig,
        material=job.material,
        notes=job.notes,
        plan=job.plan,
        strategy=job.strategy,
        n=job.n,
        status="running",
        folder=f"pending-{job.id}",
        started_at=utcnow(),
    )
    session.add(scan)
    session.flush()
    scan.folder = archive.scan_folder(scan.id)
    session.commit()
    return scan


async def run_job(
    sessions: sessionmaker[Session],
    rig: Rig,
    archive: Archive,
    job_id: int,
    publish: Publish = lambda event: None,
) -> JobState:
    with sessions() as session:
        job = session.get(Job, job_id)
        if job is None:
            raise ValueError(f"no job {job_id}")
        scan = _scan_for(session, job, archive)
        path = InPlanePath.from_json(job.plan)
        sampler = make_sampler(job.strategy, path.grid, job.n)
        for s in scan.samples:  # resume: the stored samples are the sampler's whole state
            t = path.t_of(Direction(s.theta_l, s.phi_l), Direction(s.theta_v, s.phi_v))
            sampler.tell(path.point(t), read_exr(archive.resolve(f"{scan.folder}/{s.image}")))
        order = len(scan.samples)
        while True:
            session.refresh(job)
            if job.state is not JobState.running:  # paused or cancelled: stop at this sample boundary
                return job.state
            point = sampler.ask()
            if point is None:
                break
            t = path.t(point)
            light, view = path.directions(t)
            try:
                m = await rig.measure(light, view)
            except RigError as e:
                transition(job, JobState.failed, f"rig {rig.name}: {e}")
                scan.status, scan.finished_at = "failed", utcnow()
                session.commit()
                publish({"type": "job", "job": job.id, "state": job.state.value, "error": job.error})
                return job.state
            name, digest = archive.write_image(scan.folder, order, m.image)  # on disk before the row
            sample = Sample(
                scan_id=scan.id,
                order=order,
                theta_l=light.theta,
                phi_l=light.phi,
                theta_v=view.theta,
                phi_v=view.phi,
                axes=m.axes.as_dict(),
                exposures=list(m.exposures),
                mean_luminance=mean_luminance(m.image),
                image=name,
                sha256=digest,
            )
            session.add(sample)
            session.commit()
            sampler.tell(point, m.image)
            order += 1
            publish(
                {
                    "type": "sample",
                    "job": job.id,
                    "scan": scan.id,
                    "order": sample.order,
                    "t": t,
                    "mean_luminance": sample.mean_luminance,
                    "done": order,
                    "of": job.n,
                }
            )
        transition(job, JobState.completed)
        scan.status, scan.finished_at = "completed", utcnow()
        session.commit()
        session.refresh(scan)
        archive.write_manifest(scan)
        publish({"type": "job", "job": job.id, "state": job.state.value})
        return job.state
