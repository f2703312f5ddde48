"""The whole BTF of an archived hemisphere scan, reconstructed in the background (`btfscan reconstruct` on the
server), kept beside the scan and offered as the dataset zip and in the Bonn layout.

Contract: `Reconstructions.start` refuses a scan that is still running, one that is not a hemisphere scan, a
method that cannot reconstruct its plan, a second reconstruction of one scan and more than
`MAX_RECONSTRUCTIONS` at once (`Invalid`, `NotPossible`), then reconstructs on a thread of its own into a
hidden folder of the scan's and moves it into place whole (`reconstruction/`, a dense dataset folder) with its
record (`reconstruction.json`) once done: a failed or interrupted one leaves the previous in place. `get`
answers the running or failed one with its progress or error, else the stored record, else None. The scan's
own samples, rows and manifest are never touched.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import threading
from collections.abc import Iterable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field

from btfscan.dataset import load_dataset
from btfscan.hemisphere import HemispherePlan
from btfscan.reconstruction.methods import DEFAULT as DEFAULT_METHOD
from btfscan.reconstruction.methods import METHODS
from btfscan.reconstruction.output import reconstruct_dataset
from btfscan.service.background import Tasks, check_prior
from btfscan.service.errors import Invalid, NotPossible
from btfscan.store.archive import Archive
from btfscan.store.models import Scan, utcnow
from btfscan.store.states import SCAN_OPEN
from btfscan.store.storage import StorageUnavailable

log = logging.getLogger(__name__)

MAX_RECONSTRUCTIONS = 1  # at once on one server: each holds every pair's image in memory (about 1 GB at 64 px)
FOLDER = "reconstruction"


class ReconstructionOut(BaseModel):
    scan_id: int
    state: Literal["running", "done", "failed"] = "done"
    method: str = Field(description="the method asked for")
    made_by: str | None = Field(None, description="the reconstructor that made the pairs (auto's choice)")
    samples: int = Field(description="the measured samples it is made from")
    pairs: int = Field(description="the plan's pairs: what the reconstructed BTF holds")
    done: int = Field(0, description="pairs written so far")
    error: str | None = None
    created_at: datetime


def reconstruction_folder(archive: Archive, scan: Scan) -> Path:
    return archive.resolve(f"{scan.folder}/{FOLDER}")


def reconstruction_record(archive: Archive, scan: Scan, fetch: bool = False) -> Path:
    """The finished reconstruction's record; with `fetch`, taken from object storage if it is only there."""
    key = f"{scan.folder}/{FOLDER}.json"
    path = archive.resolve(key)
    if fetch and archive.remote and not path.is_file():
        with contextlib.suppress(FileNotFoundError, StorageUnavailable):  # none (or not now: the bucket is away)
            archive.local(key)
    return path


class Reconstructions:
    """One server's reconstructions: the running and failed ones by scan id, the finished ones in the archive."""

    def __init__(self) -> None:
        self.tasks: Tasks[ReconstructionOut] = Tasks(
            ReconstructionOut, "reconstruction", "reconstructed", MAX_RECONSTRUCTIONS
        )

    def start(self, archive: Archive, scan: Scan, method: str = DEFAULT_METHOD) -> ReconstructionOut:
        """Check the scan and the method, then reconstruct in the background; the reconstruction as it starts."""
        if scan.status in SCAN_OPEN:
            raise NotPossible(f"scan {scan.id} is {scan.status}; reconstruct it once it has ended")
        if method not in METHODS:
            raise Invalid(f"method: {method!r} is not one of {', '.join(METHODS)}", "method")
        dataset = archive.dataset(scan, images=archive.remote)  # what the reconstruction reads, on this machine
        plan = dataset.path
        if not isinstance(plan, HemispherePlan):
            raise NotPossible(f"scan {scan.id} is not a hemisphere scan: there is nothing to reconstruct")
        if not dataset.samples:
            raise NotPossible(f"scan {scan.id} has no samples to reconstruct from")
        check_prior(plan, method)
        started = ReconstructionOut(
            scan_id=scan.id,
            state="running",
            method=method,
            samples=len(dataset.samples),
            pairs=len(plan.pairs),
            created_at=utcnow(),
        )
        self.tasks.claim(
            scan.id,
            started,
            lambda r: f"{r.done} of its pairs done",
            lambda busy: f"scan {', '.join(map(str, busy))} is being reconstructed; start this one after it",
            reconstruction_record(archive, scan),
        )
        archive.write_manifest(scan)  # the folder's manifest as the rows say (what the reconstruction reads)
        root = archive.resolve(scan.folder)
        threading.Thread(
            target=self._run,
            args=(
                archive,
                scan,
                root,
                reconstruction_folder(archive, scan),
                reconstruction_record(archive, scan),
                method,
            ),
            daemon=True,
        ).start()
        return started

    def get(self, archive: Archive, scan: Scan) -> ReconstructionOut | None:
        """The scan's reconstruction: running (with its progress), failed (with the error), done, or None."""
        return self.tasks.get(scan.id, reconstruction_record(archive, scan, fetch=True), "POST to remake it")

    def done(self, archive: Archive, scan: Scan) -> Path:
        """The finished reconstruction's dataset folder; `NotPossible` (saying why) if there is none."""
        found = self.get(archive, scan)
        if found is None:
            raise NotPossible(f"scan {scan.id} has not been reconstructed (POST .../reconstruction to make it)")
        if found.state != "done":
            raise NotPossible(f"the reconstruction of scan {scan.id} is {found.state}" + _reason(found))
        archive.fetch_tree(f"{scan.folder}/{FOLDER}")  # from object storage, if it is not on this machine
        return reconstruction_folder(archive, scan)

    def _run(self, archive: Archive, scan: Scan, root: Path, folder: Path, record: Path, method: str) -> None:
        """The work, on its own thread: progress in `current`, the folder moved into place whole when done (and
        stored, where the archive is object storage, before its record)."""
        scan_id = scan.id

        def counted(pairs: Iterable[int]) -> Iterator[int]:
            for k, pair in enumerate(pairs):
                if k % 64 == 0:
                    self.tasks.update(scan_id, done=k)
                yield pair

        hidden = folder.with_name(f".{FOLDER}.tmp")
        try:
            shutil.rmtree(hidden, ignore_errors=True)  # a crashed run's leftovers
            written = reconstruct_dataset(root, hidden, method, counted)
            load_dataset(hidden)  # what is offered reads back
            out = self.tasks.ended(scan_id, state="done", done=written.pairs, made_by=written.method)
            old = folder.with_name(f".{FOLDER}.old")
            shutil.rmtree(old, ignore_errors=True)
            if folder.exists():
                folder.rename(old)
            hidden.rename(folder)
            archive.publish_tree(f"{scan.folder}/{FOLDER}")
            self.tasks.finish(scan_id, out, record)
            archive.publish(f"{scan.folder}/{FOLDER}.json")
            shutil.rmtree(old, ignore_errors=True)
        except Exception as e:  # reported on the reconstruction, not lost on a thread: GET shows it
            log.exception("reconstruction of scan %s failed", scan_id)
            shutil.rmtree(hidden, ignore_errors=True)
            self.tasks.fail(scan_id, e, root, record)


def _reason(found: ReconstructionOut) -> str:
    return f": {found.error}" if found.error else f" ({found.done} of {found.pairs} pairs written)"
