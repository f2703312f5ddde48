"""The archive folder: one dataset folder per scan, images written before their rows, checked at start-up.

Contract: `write_image` puts an EXR in place atomically (temporary name, fsync, rename) and returns its path
and SHA-256, so the caller commits the row only for an image that is on disk; `resolve` never leaves the
archive; `reconcile` finds images with no row and rows with no image, moves the first aside into the scan's
`orphans/` folder (unfinished writes too) and marks the second as missing on the scan, and says what it did:
nothing is deleted or dropped. With `unowned` (the server's start-up) it also moves a scan folder that no row
has (a crashed import's) to the archive's `orphans/`, and removes the scratch files (`scratch`: imports being
unpacked, exports being sent) of processes of this machine that are gone and those over a day old.
`make_room` moves a stray folder out of the way before a new scan is written where it lies.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from sqlalchemy import or_, select
from sqlalchemy.orm import Session, selectinload

from btfscan.dataset import Dataset, save_manifest
from btfscan.dataset import Sample as DatasetSample
from btfscan.exr import read_exr, write_exr
from btfscan.geometry import DirectionList, InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image
from btfscan.plans import plan_from_json
from btfscan.store.models import RigRow, Scan
from btfscan.store.storage import S3Storage, open_storage


class ArchiveError(ValueError):
    """A path or a folder the archive refuses."""


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


SCRATCH_KINDS = ("incoming", "exports")  # imports being unpacked, exports being sent: under the archive root
SCRATCH_KEPT_S = 86_400.0  # another machine's scratch files are removed after a day (its process cannot be asked)
STRAY_AGE_S = 60.0  # a scan folder with no row younger than this may be an import between its move and commit


def default_cache(url: str) -> Path:
    """The working copy of an archive in object storage on this machine: $BTFSCAN_ARCHIVE_CACHE, else under
    $XDG_CACHE_HOME (~/.cache) by the bucket and prefix."""
    if os.environ.get("BTFSCAN_ARCHIVE_CACHE"):
        return Path(os.environ["BTFSCAN_ARCHIVE_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "btfscan" / "s3" / url.removeprefix("s3://").strip("/")


def _started(pid: int) -> str:
    """When process `pid` started (clock ticks since boot, Linux), or "" where that cannot be read: with the pid
    it names one process, where a pid alone is used again (a container's server is pid 1 at every start)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


def process_tag() -> str:
    """This process, as its scratch files are named: host, pid and start time."""
    return f"{socket.gethostname()}~{os.getpid()}~{_started(os.getpid())}"


def process_gone(name: str, age_s: float = 0.0) -> bool:
    """Whether the process a scratch entry or marker is named after (`process_tag()`) has ended: this machine's
    asked, another machine's (or a name of no process) taken as gone once what it left is over a day old."""
    host, pid, started, *_ = [*name.split("~"), "", "", ""]
    if host == socket.gethostname() and pid.isdigit():
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return bool(started) and started != _started(int(pid))  # the pid, used again by another process
    return age_s > SCRATCH_KEPT_S


@dataclass
class Reconciliation:
    orphans: list[str] = field(default_factory=list)  # images that had no row, now under <scan>/orphans/
    missing: list[str] = field(default_factory=list)  # rows whose image is gone (scan marked)
    strays: list[str] = field(default_factory=list)  # scan folders no row has, now under orphans/
    cleaned: list[str] = field(default_factory=list)  # scratch files of ended processes, removed
    scope: str = "archive"  # what was checked
    scans: int = 0  # how many scans that was

    def __str__(self) -> str:
        checked = f"{self.scans} scan{'' if self.scans == 1 else 's'}"
        if not self.orphans and not self.missing and not self.strays:
            done = f"{self.scope} consistent ({checked}): every image has its row and every row its image"
            return done + (f"; {len(self.cleaned)} left-over scratch file(s) removed" if self.cleaned else "")
        parts = [f"{self.scope} ({checked})"]
        if self.orphans:
            parts.append(f"{len(self.orphans)} image(s) with no row moved to orphans/: {_some(self.orphans)}")
        if self.missing:
            parts.append(f"{len(self.missing)} sample row(s) whose image is missing: {_some(self.missing)}")
        if self.strays:
            parts.append(f"{len(self.strays)} scan folder(s) with no row moved to orphans/: {_some(self.strays)}")
        if self.cleaned:
            parts.append(f"{len(self.cleaned)} left-over scratch file(s) removed: {_some(self.cleaned)}")
        return parts[0] + ": " + "; ".join(parts[1:])


def _some(paths: list[str], shown: int = 10) -> str:
    more = (
        f" and {len(paths) - shown} more (each damaged scan lists its own in its notes)" if len(paths) > shown else ""
    )
    return ", ".join(paths[:shown]) + more


class Archive:
    """An archive: its storage (`btfscan.store.storage`: the folder itself, or a bucket) and `root`, the folder on
    this machine where its files are worked on: the archive folder, or for object storage a working copy (a
    cache of what was read, and what is written before it is stored)."""

    def __init__(self, where: Path | str, cache: Path | None = None) -> None:
        self.storage = open_storage(where)
        self.remote = isinstance(self.storage, S3Storage)
        self.url = self.storage.url
        if self.remote:
            self.root = (cache or default_cache(self.url)).resolve()
        else:
            self.root = Path(where).resolve()
        self.root.mkdir(parents=True, exist_ok=True)

    def check(self) -> None:
        """The storage can be used (`StorageError` naming what is wrong, `StorageUnavailable` if unreachable)."""
        self.storage.check()

    def resolve(self, relative: str) -> Path:
        """The absolute path of a file inside the archive's folder on this machine (the archive folder, or the
        working copy of a bucket); anything that points outside is refused."""
        if not relative or Path(relative).is_absolute():
            raise ArchiveError(f"{relative!r} is not a path inside the archive")
        target = (self.root / relative).resolve()
        if not target.is_relative_to(self.root):
            raise ArchiveError(f"{relative!r} points outside the archive")
        return target

    def local(self, key: str) -> Path:
        """A file of the archive on this machine (fetched into the working copy first, if the archive is object
        storage and it is not there yet: images are never changed once stored); `FileNotFoundError` if the
        archive has no such file."""
        path = self.resolve(key)
        if self.remote and not path.is_file():
            self.storage.get_file(key, path)
        elif not path.is_file():
            raise FileNotFoundError(f"{key} is not in the archive")
        return path

    def publish(self, key: str) -> None:
        """Store the file `key` written in this machine's folder (a no-op where that folder is the archive)."""
        if self.remote:
            self.storage.put_file(key, self.resolve(key))

    def publish_tree(self, folder: str) -> None:
        """Store every file under `folder` written in this machine's folder (not temporary ones)."""
        if not self.remote:
            return
        top = self.resolve(folder)
        for path in sorted(top.rglob("*")):
            if path.is_file() and not path.name.startswith(".") and not path.name.endswith(".tmp"):
                self.storage.put_file(path.relative_to(self.root).as_posix(), path)

    def fetch_tree(self, folder: str) -> Path:
        """Every file under `folder` on this machine (fetched if the archive is object storage); the folder."""
        if self.remote:
            for entry in self.storage.entries(f"{folder.rstrip('/')}/"):
                path = self.resolve(entry.key)
                if not path.is_file() or path.stat().st_size != entry.size:
                    self.storage.get_file(entry.key, path)
        return self.resolve(folder)

    RESERVED = ("manifest.json", "evaluation.json", "orphans")  # a scan folder's own top-level names

    def check_sample_name(self, name: str) -> None:
        """Refuse an image name (relative to a scan folder) that the archive keeps for itself: a hidden or
        temporary file (`.x.exr.tmp`: what a write in progress is called), the manifest, an evaluation,
        the orphans folder."""
        parts = PurePosixPath(name).parts
        if not parts or parts[0] in self.RESERVED or any(p.startswith(".") for p in parts) or name.endswith(".tmp"):
            raise ArchiveError(
                f"the image name {name!r} is one the archive keeps for its own files (hidden or temporary "
                f"names, {', '.join(self.RESERVED)})"
            )

    @staticmethod
    def scan_folder(scan_id: int) -> str:
        return f"scans/{scan_id:06d}"

    def write_image(self, folder: str, order: int, image: Image) -> tuple[str, str]:
        """Write sample `order`'s image; returns (path relative to the scan folder, SHA-256 of the file)."""
        name = f"images/{order:05d}.exr"
        target = self.resolve(f"{folder}/{name}")
        write_exr(target, image)
        self.publish(f"{folder}/{name}")  # stored before its row is committed
        return name, sha256_file(target)

    def read_image(self, folder: str, name: str) -> Image:
        """The image `name` (relative to the scan folder `folder`), as `write_image` stored it."""
        return read_exr(self.local(f"{folder}/{name}"))

    def write_manifest(self, scan: Scan) -> None:
        """The scan folder's manifest.json from its rows, so an archived scan is a dataset folder (a scan
        that ended before its first image gets its folder here)."""
        dataset = self.dataset(scan)
        dataset.root.mkdir(parents=True, exist_ok=True)
        save_manifest(dataset)
        self.publish(f"{scan.folder}/manifest.json")

    def dataset(self, scan: Scan, images: bool = False) -> Dataset:
        """The scan as a dataset (its manifest made from the rows); with `images`, each of them on this machine
        (fetched from object storage), for code that reads them from the dataset's folder."""
        folder = self.resolve(scan.folder)
        if images:
            for s in scan.samples:
                self.local(f"{scan.folder}/{s.image}")
        samples = [
            DatasetSample(
                *s.directions(),
                s.image,
                {"order": s.order, "sha256": s.sha256, "axes": s.axes, "exposures": s.exposures}
                | ({"registration": s.registration} if s.registration else {}),
            )
            for s in sorted(scan.samples, key=lambda s: s.order)
        ]
        extra: dict[str, Any] = {
            "scan_id": scan.id,
            "rig": scan.rig,
            "strategy": scan.strategy,
            "notes": scan.notes,
            "tags": scan.tags,
        }
        if scan.processing:  # camera mode: the calibration, units, colour matrix and white reference
            extra["processing"] = scan.processing
        if scan.source:  # imported: from what
            extra["source"] = scan.source
        plan = plan_from_json(scan.plan) if scan.plan else None
        if isinstance(plan, DirectionList):
            extra["plan"] = plan.to_json()
        # the path the scan samples, not one inferred; a hemisphere as planned (its manifest names every pair)
        path = plan if isinstance(plan, InPlanePath | HemispherePlan) else None
        return Dataset(folder, scan.material, samples, path, extra)

    def scratch(self, kind: str) -> Path:
        """Where this process keeps its temporary files of `kind` (one of SCRATCH_KINDS), inside the archive (on
        its disk, and found again after a crash); each entry's name begins with `process_tag()`."""
        folder = self.root / kind
        folder.mkdir(exist_ok=True)
        return folder

    def clean_scratch(self) -> list[str]:
        """Remove the scratch entries of processes that have ended (and of others after a day); their names."""
        removed = []
        now = time.time()
        for kind in SCRATCH_KINDS:
            folder = self.root / kind
            if not folder.is_dir():
                continue
            for entry in sorted(folder.iterdir()):
                try:
                    age = now - entry.lstat().st_mtime
                except FileNotFoundError:
                    continue
                if process_gone(entry.name, age):
                    if entry.is_dir() and not entry.is_symlink():
                        shutil.rmtree(entry, ignore_errors=True)
                    else:
                        entry.unlink(missing_ok=True)
                    removed.append(f"{kind}/{entry.name}")
        return removed

    def make_room(self, folder: str) -> str | None:
        """Move whatever lies at a new scan's `folder` (a crashed import's, never a row's) to `orphans/`, so the
        new scan is not written beside it; where it went, or None if nothing was there."""
        target = self.resolve(folder)
        stored = list(self.storage.entries(f"{folder}/")) if self.remote else []
        if not target.exists() and not stored:
            return None
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        aside = f"orphans/{PurePosixPath(folder).name}-{stamp}-{os.getpid()}"
        for entry in stored:
            self.storage.move(entry.key, f"{aside}/{entry.key[len(folder) + 1 :]}")
        if target.exists():
            (self.root / "orphans").mkdir(exist_ok=True)
            target.replace(self.root / aside)
        return aside

    def _folders(self) -> dict[str, float]:
        """The scan folders the archive has, each with the time of its newest file."""
        if not self.remote:
            scans = self.root / "scans"
            return (
                {f"scans/{e.name}": e.stat().st_mtime for e in sorted(scans.iterdir()) if e.is_dir()}
                if scans.is_dir()
                else {}
            )
        folders: dict[str, float] = {}
        for entry in self.storage.entries("scans/"):
            parts = entry.key.split("/")
            if len(parts) > 2:
                name = "/".join(parts[:2])
                folders[name] = max(folders.get(name, 0.0), entry.modified)
        return folders

    def _strays(self, session: Session) -> list[str]:
        """Move the scan folders that no row has (older than STRAY_AGE_S) to `orphans/`; where each went."""
        owned = set(session.scalars(select(Scan.folder)))
        moved = []
        now = time.time()
        for folder, modified in sorted(self._folders().items()):
            if folder in owned or now - modified < STRAY_AGE_S:
                continue
            aside = self.make_room(folder)
            if aside is not None:
                moved.append(f"{folder} -> {aside}")
        return moved

    def _files(self, folder: str) -> set[str]:
        """The names (relative to the scan folder) of every file in a scan folder."""
        if self.remote:
            return {e.key[len(folder) + 1 :] for e in self.storage.entries(f"{folder}/")}
        top = self.resolve(folder)
        return {p.relative_to(top).as_posix() for p in top.rglob("*") if p.is_file()} if top.is_dir() else set()

    def _quarantine(self, folder: str, name: str) -> None:
        """Move the image `name` of the scan folder `folder` to its orphans/ (in the storage and on this machine)."""
        aside = f"{folder}/orphans/{PurePosixPath(name).name}"
        if self.remote:
            self.storage.move(f"{folder}/{name}", aside)
        path = self.resolve(f"{folder}/{name}")
        if path.is_file():
            target = self.resolve(aside)
            target.parent.mkdir(exist_ok=True)
            path.replace(target)

    def reconcile(self, session: Session, rig: str | None = None, unowned: bool = False) -> Reconciliation:
        """Check every scan (or only `rig`'s, or with `unowned` only those of no registered rig). A scan that a
        worker is writing must be checked by that worker alone: an image on disk whose row is about to commit
        would look like an orphan to anyone else."""
        report = Reconciliation()
        query = select(Scan).options(selectinload(Scan.samples))
        if rig is not None:
            query = query.where(Scan.rig == rig)
            report.scope = f"rig {rig}'s scans"
        if unowned:
            query = query.where(or_(Scan.rig.is_(None), Scan.rig.not_in(select(RigRow.name))))
            report.scope = "the scans of no configured rig (each rig's worker checks its own)"
        for scan in session.scalars(query):
            report.scans += 1
            known = {s.image for s in scan.samples}
            present = self._files(scan.folder)
            # images with no row, then writes that never finished (no row has them either)
            names = sorted(n for n in present - known if n.startswith("images/") and n.count("/") == 1)
            strays = [n for n in names if n.endswith(".exr")]
            unfinished = [n for n in names if n.startswith("images/.") and n.endswith(".tmp")]
            for name in strays + unfinished:
                self._quarantine(scan.folder, name)
                report.orphans.append(f"{scan.folder}/{name}")
            lost = [s for s in scan.samples if s.image not in present]
            if lost:
                report.missing += [f"{scan.folder}/{s.image}" for s in lost]
                note = f"missing images: {', '.join(s.image for s in lost)}"
                if note not in scan.notes:
                    scan.notes = f"{scan.notes}\n{note}".strip()
                scan.status = "damaged"
        if unowned:
            report.strays = self._strays(session)
            report.cleaned = self.clean_scratch()
        session.commit()
        return report
