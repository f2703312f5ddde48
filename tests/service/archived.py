"""Scans in an archive as transient rows (no database), for the tests of the archive's services."""

from __future__ import annotations

import numpy as np

from btfscan.geometry import Direction, InPlanePath
from btfscan.imaging import Image, luminance
from btfscan.plans import Plan
from btfscan.store.archive import Archive
from btfscan.store.models import Sample, Scan

PATH = InPlanePath(-20.0, 20.0, 5.0, -10.0)  # 9 points


def picture(level: float, size: int = 16) -> Image:
    rng = np.random.default_rng(int(level * 1000))
    return (level * (0.5 + rng.random((size, size, 3)))).astype(np.float32)


def scan_of(
    archive: Archive, scan_id: int, plan: Plan, pairs: list[tuple[Direction, Direction]], levels: list[float]
) -> Scan:
    scan = Scan(id=scan_id, folder=archive.scan_folder(scan_id), plan=plan.to_json(), material="m", status="completed")
    for order, ((light, view), level) in enumerate(zip(pairs, levels, strict=True)):
        add(archive, scan, order, light, view, picture(level))
    return scan


def add(archive: Archive, scan: Scan, order: int, light: Direction, view: Direction, image: Image) -> Sample:
    name, digest = archive.write_image(scan.folder, order, image)
    sample = Sample(order=order, image=name, sha256=digest, mean_luminance=float(luminance(image).mean()))
    sample.theta_l, sample.phi_l = light.theta, light.phi
    sample.theta_v, sample.phi_v = view.theta, view.phi
    scan.samples.append(sample)
    return sample


def in_plane(archive: Archive, scan_id: int, ts: list[float]) -> Scan:
    return scan_of(archive, scan_id, PATH, [PATH.directions(t) for t in ts], [1.0 + abs(t) / 10 for t in ts])
