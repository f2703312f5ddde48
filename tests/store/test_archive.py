"""The archive folder: atomic images with checksums, a manifest that makes each scan a dataset folder, no path
traversal, and start-up reconciliation that reports and repairs without dropping anything."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy.orm import Session

from btfscan.dataset import load_dataset
from btfscan.store.archive import Archive, ArchiveError, sha256_file
from btfscan.store.db import make_engine, upgrade
from btfscan.store.models import Sample, Scan


def image(v: float) -> np.ndarray:
    return np.full((4, 6, 3), v, np.float32)


def add_sample(archive: Archive, scan: Scan, order: int) -> Sample:
    name, digest = archive.write_image(scan.folder, order, image(order + 1.0))
    s = Sample(
        order=order,
        theta_l=10.0 + order,
        phi_l=180.0,
        theta_v=order * 1.0,
        phi_v=0.0,
        mean_luminance=1.0,
        image=name,
        sha256=digest,
        axes={"pan": order},
        exposures=[0.001],
    )
    scan.samples.append(s)
    return s


Setup = tuple[Archive, Session, Scan]


@pytest.fixture
def setup(db_url: str, tmp_path: Path) -> Iterator[Setup]:
    upgrade(db_url)
    engine = make_engine(db_url)
    archive = Archive(tmp_path / "archive")
    with Session(engine) as session:
        scan = Scan(material="green-resin", status="running", folder="pending")
        session.add(scan)
        session.flush()
        scan.folder = archive.scan_folder(scan.id)
        for k in range(3):
            add_sample(archive, scan, k)
        session.commit()
        yield archive, session, scan
    engine.dispose()


def test_images_carry_checksums_and_the_scan_folder_is_a_dataset(setup: Setup) -> None:
    archive, _, scan = setup
    for s in scan.samples:
        assert sha256_file(archive.resolve(f"{scan.folder}/{s.image}")) == s.sha256
    archive.write_manifest(scan)
    ds = load_dataset(archive.resolve(scan.folder))
    assert [x.image for x in ds.samples] == ["images/00000.exr", "images/00001.exr", "images/00002.exr"]
    assert ds.samples[1].extra["sha256"] == scan.samples[1].sha256
    np.testing.assert_array_equal(ds.image(2), image(3.0))


def test_paths_outside_the_archive_are_refused(setup: Setup) -> None:
    archive, _, _ = setup
    for bad in ("../x", "/etc/passwd", "scans/../../x", ""):
        with pytest.raises(ArchiveError, match="archive"):
            archive.resolve(bad)


def test_reconcile_reports_and_repairs_without_dropping_anything(setup: Setup) -> None:
    archive, session, scan = setup
    assert str(archive.reconcile(session)).startswith("archive consistent (1 scan)")
    # each check says what it covered: start-up's is not the whole archive, each rig's worker checks its own
    assert str(archive.reconcile(session, rig="sim")).startswith("rig sim's scans consistent (0 scans)")
    assert str(archive.reconcile(session, unowned=True)).startswith(
        "the scans of no configured rig (each rig's worker checks its own) consistent (1 scan)"
    )
    folder = archive.resolve(scan.folder)
    archive.write_image(scan.folder, 7, image(9.0))  # a crash after the image, before its row
    (folder / "images/.00008.exr.tmp").write_bytes(b"half")  # a crash during a write
    (folder / "images/00001.exr").unlink()  # an image lost afterwards
    report = archive.reconcile(session)
    assert str(report).startswith("archive (1 scan): 2 image(s) with no row moved to orphans/")
    assert report.orphans == [f"{scan.folder}/images/00007.exr", f"{scan.folder}/images/.00008.exr.tmp"]
    assert report.missing == [f"{scan.folder}/images/00001.exr"]
    assert (folder / "orphans/00007.exr").is_file()  # kept, out of the way
    assert (folder / "orphans/.00008.exr.tmp").read_bytes() == b"half"  # quarantined too: nothing is deleted
    assert not (folder / "images/.00008.exr.tmp").exists()
    session.refresh(scan)
    assert scan.status == "damaged"
    assert "missing images: images/00001.exr" in scan.notes
    assert len(scan.samples) == 3  # the row stays
    assert "1 sample row(s) whose image is missing" in str(report)
