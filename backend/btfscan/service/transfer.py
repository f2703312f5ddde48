"""Scans in and out of the archive as zips: the dataset format both ways, the Bonn database layout out.

Contract: an export is a temporary zip file the caller sends and removes (made from the rows, so a scan still
running exports what it has; a scan whose job is still queued is `NotPossible`). `import_zip` unpacks safely
(`zipimport`), reads every image, then puts the scan's folder in place before its rows commit: a refused or
failed import leaves neither rows nor files behind, and names what is wrong inside the zip, never where the
server unpacked it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, Literal

from sqlalchemy.orm import Session

from btfscan.dataset import MANIFEST, Dataset, DatasetError, check_pixels, load_dataset, manifest
from btfscan.exr import ExrError, exr_size
from btfscan.imaging import mean_luminance
from btfscan.service.errors import Invalid, NotPossible
from btfscan.service.zipimport import (
    check_manifest_names,
    keep_images,
    manifest_source,
    manifest_tags,
    manifest_text,
    unpack,
)
from btfscan.store.archive import Archive, process_tag, sha256_file
from btfscan.store.models import Sample, Scan, utcnow
from btfscan.ubo import UboError, export_ubo

log = logging.getLogger(__name__)


def _temporary_zip(archive: Archive) -> Path:
    """A new file for an export, in the archive's scratch folder under this process's name (start-up removes
    what a killed process left there)."""
    handle = tempfile.NamedTemporaryFile(  # noqa: SIM115 - the caller removes it
        dir=archive.scratch("exports"), prefix=f"{process_tag()}~", suffix=".zip", delete=False
    )
    handle.close()
    return Path(handle.name)


@contextlib.contextmanager
def _zip_to(archive: Archive) -> Iterator[Path]:
    """A temporary zip for an export, removed if making it fails."""
    file = _temporary_zip(archive)
    try:
        yield file
    except BaseException:
        file.unlink(missing_ok=True)
        raise


def _exportable(scan: Scan) -> None:
    """`NotPossible` for a scan reserved by a job that has not begun: there is nothing of it to send yet."""
    if scan.status == "queued":
        raise NotPossible(f"scan {scan.id} is queued: job {scan.job_id} has not begun, so it has nothing to export yet")


def export_dataset(archive: Archive, scan: Scan) -> Path:
    """The scan folder as a zip in the dataset format (the manifest made from the rows)."""
    _exportable(scan)
    root = f"scan{scan.id:06d}"
    with _zip_to(archive) as file, zipfile.ZipFile(file, "w", zipfile.ZIP_STORED) as z:  # EXRs are compressed
        z.writestr(f"{root}/{MANIFEST}", json.dumps(manifest(archive.dataset(scan)), indent=1) + "\n")
        for s in scan.samples:
            z.write(archive.local(f"{scan.folder}/{s.image}"), f"{root}/{s.image}")
    return file


def export_folder(archive: Archive, folder: Path, root: str) -> Path:
    """A dataset folder on disk (a reconstruction) as a zip in the dataset format, under `root/`."""
    dataset = load_dataset(folder)
    with _zip_to(archive) as file, zipfile.ZipFile(file, "w", zipfile.ZIP_STORED) as z:
        z.write(folder / MANIFEST, f"{root}/{MANIFEST}")
        for s in dataset.samples:
            z.write(folder / s.image, f"{root}/{s.image}")
    return file


def export_bonn(
    archive: Archive, scan: Scan, images: Literal["exr", "half", "jpeg"], folder: Path | None = None, root: str = ""
) -> Path:
    """The scan (or the dataset folder `folder`, a reconstruction of it) as a zip in the Bonn BTF database
    layout; `NotPossible` if two samples round to one name."""
    _exportable(scan)
    with _zip_to(archive) as file:
        try:
            with open(file, "wb") as out:
                dataset = load_dataset(folder) if folder is not None else archive.dataset(scan, images=True)
                export_ubo(dataset, out, images, folder=root or f"scan{scan.id:06d}")
        except UboError as e:
            raise NotPossible(f"scan {scan.id} cannot be named in the Bonn layout: {e}") from None
    return file


def _sizes(root: Path, dataset: Dataset) -> Iterator[tuple[str, int, int]]:
    for s in dataset.samples:
        try:
            yield (s.image, *exr_size(root / s.image))
        except ExrError as e:
            raise DatasetError(str(e)) from None


def import_zip(
    archive: Archive,
    session: Session,
    upload: BinaryIO,
    filename: str | None,
    limit: int,
    operator: str,
    material: str | None = None,
    notes: str = "",
    tags: list[str] | None = None,
) -> Scan:
    """A dataset folder zip (or a Bonn database zip, as a dense hemisphere scan) as a new archived scan,
    committed. At most `limit` bytes unpacked; `material`, `notes` and `tags` (checked by the caller) replace
    the manifest's."""
    with tempfile.TemporaryDirectory(dir=archive.scratch("incoming"), prefix=f"{process_tag()}~") as tmp:
        root = unpack(upload, filename, Path(tmp), limit, material)  # a Bonn zip: converted
        check_manifest_names(root)
        try:
            dataset = load_dataset(root)
            if not dataset.samples:
                raise DatasetError(f"{root / MANIFEST}: the dataset has no samples")
            check_pixels(_sizes(root, dataset))  # from the headers, before any image is decoded
            lums = [mean_luminance(image) for image in dataset.images()]  # every image must read
        except DatasetError as e:  # named inside the zip, not by where the server unpacked it
            raise Invalid(f"file: {str(e).replace(str(root), filename or 'the zip')}", "file") from None
        path = dataset.path
        if path is None:
            try:
                path = dataset.in_plane_path()
            except DatasetError:
                path = None
        clean = keep_images(archive, dataset, root, Path(tmp) / "clean")  # only what the format defines
        scan = Scan(
            rig=None,
            material=material or manifest_text(dataset.material, "material", 200),
            notes=notes or manifest_text(dataset.extra.get("notes", ""), "notes", 10_000),
            tags=tags or manifest_tags(dataset.extra.get("tags", [])),
            operator=operator,
            plan=path.to_json() if path is not None else {},
            strategy=manifest_text(dataset.extra.get("strategy", "imported"), "strategy", 100),
            source=manifest_source(dataset.extra.get("source")),  # a Bonn zip's: what its images were
            n=len(dataset.samples),
            status="imported",
            folder=f"pending-import-{Path(tmp).name}",
            started_at=utcnow(),
            finished_at=utcnow(),
        )
        session.add(scan)
        session.flush()
        scan.folder = archive.scan_folder(scan.id)
        target = archive.resolve(scan.folder)
        aside = archive.make_room(scan.folder)  # a crashed import's folder, no row's: never written beside
        if aside is not None:
            log.warning("import: %s had no row (a crashed import's?); moved to %s", scan.folder, aside)
        target.parent.mkdir(parents=True, exist_ok=True)
        for i, (s, lum) in enumerate(zip(dataset.samples, lums, strict=True)):
            session.add(
                Sample(
                    scan_id=scan.id,
                    order=i,
                    theta_l=s.light.theta,
                    phi_l=s.light.phi,
                    theta_v=s.view.theta,
                    phi_v=s.view.phi,
                    axes=s.extra.get("axes", {}) if isinstance(s.extra.get("axes"), dict) else {},
                    exposures=s.extra.get("exposures", []) if isinstance(s.extra.get("exposures"), list) else [],
                    mean_luminance=lum,
                    image=s.image,
                    sha256=sha256_file(clean / s.image),
                )
            )
        shutil.move(clean, target)  # the folder is in place (and stored) before its rows commit
        archive.publish_tree(scan.folder)
        try:
            session.commit()
        except Exception:
            shutil.rmtree(target, ignore_errors=True)
            raise
    session.refresh(scan)
    archive.write_manifest(scan)
    return scan
