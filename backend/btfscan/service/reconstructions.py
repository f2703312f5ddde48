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

import logging
import shutil
import threading
from collections.abc import Iterable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field, ValidationError

from btfscan.dataset import load_dataset
from btfscan.hemisphere import HemispherePlan
from btfscan.reconstruction.methods import DEFAULT as DEFAULT_METHOD
from btfscan.reconstruction.methods import METHODS
from btfscan.reconstruction.output import reconstruct_dataset
from btfscan.reconstruction.prior import PriorError, shipped
from btfscan.service.errors import Invalid, NotPossible
from btfscan.store.archive import Archive
from btfscan.store.models import Scan, utcnow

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


def reconstruction_record(archive: Archive, scan: Scan) -> Path:
    return archive.resolve(f"{scan.folder}/{FOLDER}.json")


class Reconstructions:
    """One server's reconstructions: the running and failed ones by scan id, the finished ones in the archive."""

    def __init__(self) -> None:
        self.current: dict[int, ReconstructionOut] = {}
        self.lock = threading.Lock()

    def start(self, archive: Archive, scan: Scan, method: str = DEFAULT_METHOD) -> ReconstructionOut:
        """Check the scan and the method, then reconstruct in the background; the reconstruction as it starts."""
        if scan.status in ("running", "paused"):
            raise NotPossible(f"scan {scan.id} is {scan.status}; reconstruct it once it has ended")
        if method not in METHODS:
            raise Invalid(f"method: {method!r} is not one of {', '.join(METHODS)}", "method")
        dataset = archive.dataset(scan)
        plan = dataset.path
        if not isinstance(plan, HemispherePlan):
            raise NotPossible(f"scan {scan.id} is not a hemisphere scan: there is nothing to reconstruct")
        if not dataset.samples:
            raise NotPossible(f"scan {scan.id} has no samples to reconstruct from")
        if method == "prior":
            try:
                shipped().rows_for(plan)
            except PriorError as e:
                raise Invalid(f"method: {e}", "method") from None
        started = ReconstructionOut(
            scan_id=scan.id,
            state="running",
            method=method,
            samples=len(dataset.samples),
            pairs=len(plan.pairs),
            created_at=utcnow(),
        )
        with self.lock:
            running = {k: r for k, r in self.current.items() if r.state == "running"}
            if scan.id in running:
                raise NotPossible(f"scan {scan.id} is being reconstructed ({running[scan.id].done} of its pairs done)")
            if len(running) >= MAX_RECONSTRUCTIONS:
                busy = ", ".join(str(k) for k in sorted(running))
                raise NotPossible(f"scan {busy} is being reconstructed; start this one after it")
            self.current[scan.id] = started
        archive.write_manifest(scan)  # the folder's manifest as the rows say (what the reconstruction reads)
        root = archive.resolve(scan.folder)
        threading.Thread(
            target=self._run,
            args=(scan.id, root, reconstruction_folder(archive, scan), reconstruction_record(archive, scan), method),
            daemon=True,
        ).start()
        return started

    def get(self, archive: Archive, scan: Scan) -> ReconstructionOut | None:
        """The scan's reconstruction: running (with its progress), failed (with the error), done, or None."""
        with self.lock:
            current = self.current.get(scan.id)
        if current is not None:
            return current
        file = reconstruction_record(archive, scan)
        if not file.is_file():
            return None
        try:
            return ReconstructionOut.model_validate_json(file.read_text(encoding="utf-8"))
        except (ValidationError, OSError, UnicodeDecodeError) as e:
            raise NotPossible(
                f"the stored reconstruction of scan {scan.id} cannot be read ({type(e).__name__}); POST to remake it"
            ) from None

    def done(self, archive: Archive, scan: Scan) -> Path:
        """The finished reconstruction's dataset folder; `NotPossible` (saying why) if there is none."""
        found = self.get(archive, scan)
        if found is None:
            raise NotPossible(f"scan {scan.id} has not been reconstructed (POST .../reconstruction to make it)")
        if found.state != "done":
            raise NotPossible(f"the reconstruction of scan {scan.id} is {found.state}" + _reason(found))
        return reconstruction_folder(archive, scan)

    def _run(self, scan_id: int, root: Path, folder: Path, record: Path, method: str) -> None:
        """The work, on its own thread: progress in `current`, the folder moved into place whole when done."""

        def counted(pairs: Iterable[int]) -> Iterator[int]:
            for k, pair in enumerate(pairs):
                if k % 64 == 0:
                    with self.lock:
                        self.current[scan_id] = self.current[scan_id].model_copy(update={"done": k})
                yield pair

        hidden = folder.with_name(f".{FOLDER}.tmp")
        try:
            shutil.rmtree(hidden, ignore_errors=True)  # a crashed run's leftovers
            written = reconstruct_dataset(root, hidden, method, counted)
            load_dataset(hidden)  # what is offered reads back
            with self.lock:
                out = self.current[scan_id].model_copy(
                    update={"state": "done", "done": written.pairs, "made_by": written.method}
                )
            old = folder.with_name(f".{FOLDER}.old")
            shutil.rmtree(old, ignore_errors=True)
            if folder.exists():
                folder.rename(old)
            hidden.rename(folder)
            tmp = record.with_name(f".{record.name}.tmp")
            tmp.write_text(out.model_dump_json(indent=1), encoding="utf-8")
            tmp.replace(record)
            shutil.rmtree(old, ignore_errors=True)
            with self.lock:
                del self.current[scan_id]
        except Exception as e:  # reported on the reconstruction, not lost on a thread: GET shows it
            log.exception("reconstruction of scan %s failed", scan_id)
            shutil.rmtree(hidden, ignore_errors=True)
            with self.lock:
                self.current[scan_id] = self.current[scan_id].model_copy(
                    update={"state": "failed", "error": f"{type(e).__name__}: {e}".replace(str(root), "the scan")}
                )


def _reason(found: ReconstructionOut) -> str:
    return f": {found.error}" if found.error else f" ({found.done} of {found.pairs} pairs written)"
