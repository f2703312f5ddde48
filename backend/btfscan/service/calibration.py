"""A rig's calibration as the server uses it: the newest under the archive, recorded in the database.

Contract: `calibration_for(sessions, rig, archive)` gives the rig (camera mode) its processor from its newest
calibration and returns what a scan records of it (`Scan.processing`). A virtual camera with no calibration
yet is calibrated on first use; a real camera with none raises `CalibrationError` saying how to make one.
`record(sessions, rig, folder, archive_root, by)` enters a saved calibration in the database.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from btfscan.rig.calibrate import STEPS, CalibrationError, Record, calibrate, latest, load, save
from btfscan.rig.rectify import Rectifier
from btfscan.rig.rig import Rig
from btfscan.service.events import publish
from btfscan.store.archive import Archive
from btfscan.store.models import CalibrationRow


def record(sessions: sessionmaker[Session], rec: Record, folder: Path, root: Path, by: str) -> CalibrationRow:
    """The database's row of a saved calibration (with its event in the rig's log)."""
    relative = folder.resolve().relative_to(root.resolve()).as_posix()
    with sessions() as s:
        row = s.scalar(select(CalibrationRow).where(CalibrationRow.folder == relative))
        if row is None:
            row = CalibrationRow(rig=rec.rig, folder=relative, by=by, parts=rec.parts)
            s.add(row)
            summary = "; ".join(f"{k} {v['summary']}" for k, v in rec.parts.items() if v.get("summary"))
            publish(
                s, "calibration", {"rig": rec.rig, "state": "calibrated", "by": by, "summary": summary}, None, rec.rig
            )
            s.commit()
        s.refresh(row)
        s.expunge(row)
        return row


def processing(rec: Record, relative: str, texels: int) -> dict[str, Any]:
    """What a scan keeps of the calibration its images were made with (also in its manifest)."""
    cal = rec.calibration
    return {
        "calibration": relative,
        "made": {k: v.get("made") for k, v in rec.parts.items()},
        "units": "reflectance factor (a white diffuser lit as the sample reads 1)",
        "white_reference": cal.plate.white,
        "colour_matrix": [[round(float(x), 6) for x in row] for row in cal.colour],
        "colour_fit": "3 x 3 least squares (numpy) from camera RGB to the 24-patch chart's Rec. 709 reflectances",
        "texels": texels,
        "lens": cal.lens.to_dict(),
    }


async def calibration_for(sessions: sessionmaker[Session], rig: Rig, archive: Archive) -> dict[str, Any]:
    if archive.remote:  # the rig's calibrations, wherever they were made, on this machine
        await asyncio.to_thread(archive.fetch_tree, f"calibration/{rig.name}")
    folder = latest(archive.root, rig.name)
    if folder is None:
        present = getattr(rig.camera, "present", None)
        if present is None:
            raise CalibrationError(
                f"rig {rig.name} is not calibrated (its camera gives raw frames): run "
                f"`btfscan calibrate all --rig {rig.name}` with the board, the plate and the chart at hand"
            )
        with sessions() as s:
            publish(
                s, "calibration", {"rig": rig.name, "state": "calibrating", "by": "worker (first use)"}, None, rig.name
            )
            s.commit()
        made = await calibrate(rig, STEPS, present)
        folder = await asyncio.to_thread(save, made, archive.root)
        await asyncio.to_thread(archive.publish_tree, _rel(folder, archive))  # for every machine of the archive
        record(sessions, made, folder, archive.root, "worker (first use)")
    rectifier = rig.processor
    if not isinstance(rectifier, Rectifier) or rectifier.folder != folder:
        rec = await asyncio.to_thread(load, folder)
        record(sessions, rec, folder, archive.root, "found in the archive")  # a calibration copied in, say
        darks = sorted(rec.calibration.dark)
        if sorted(rig.exposures) != darks:
            raise CalibrationError(
                f"rig {rig.name} exposes {_ms(sorted(rig.exposures))} ms, but its dark frames were taken at "
                f"{_ms(darks)} ms: run `btfscan calibrate dark --rig {rig.name}` (and flat) again"
            )
        rectifier = Rectifier(
            rec.calibration, rig.kinematics, rig.texels, folder, processing(rec, _rel(folder, archive), rig.texels)
        )
        rig.processor = rectifier
    return dict(rectifier.described)


def _ms(seconds: list[float]) -> str:
    return ", ".join(f"{x * 1000:g}" for x in seconds)


def _rel(folder: Path, archive: Archive) -> str:
    return folder.resolve().relative_to(archive.root).as_posix()
