"""/api/scans/{id}/reconstruction: the whole BTF of a hemisphere scan, reconstructed in the background
(`btfscan reconstruct` on the server), followed, and downloaded as the dataset zip or in the Bonn layout; the
work is `btfscan.service.reconstructions`'s.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, BackgroundTasks, Query
from fastapi.responses import FileResponse, Response

from btfscan.api.deps import ApiError, Db, DbId, Operator, State, Viewer
from btfscan.api.routes_scans import ZIP, scan_row
from btfscan.api.schemas import ReconstructionIn
from btfscan.service.reconstructions import ReconstructionOut
from btfscan.service.transfer import export_bonn, export_folder

router = APIRouter(prefix="/api", tags=["scans"])


@router.post("/scans/{scan_id:id}/reconstruction", response_model=ReconstructionOut, status_code=202)
def run_reconstruction(
    scan_id: DbId, body: ReconstructionIn, _: Operator, state: State, session: Db
) -> ReconstructionOut:
    """Start `btfscan reconstruct` on an archived hemisphere scan, in the background: every pair of its plan
    from its samples. Answers at once (202) with the reconstruction running; GET this address for its progress,
    then `.../reconstruction/export` for the reconstructed BTF."""
    scan = scan_row(session, scan_id)
    return state.reconstructions.start(state.archive, scan, body.method)


@router.get("/scans/{scan_id:id}/reconstruction", response_model=ReconstructionOut)
def get_reconstruction(scan_id: DbId, _: Viewer, state: State, session: Db) -> ReconstructionOut:
    """The scan's reconstruction: running (with its progress), failed (with the error), or done."""
    found = state.reconstructions.get(state.archive, scan_row(session, scan_id))
    if found is None:
        raise ApiError(404, f"scan {scan_id} has not been reconstructed (POST to this address to make it)")
    return found


@router.get("/scans/{scan_id:id}/reconstruction/export", response_class=Response, responses=ZIP)
def export_reconstruction(
    scan_id: DbId,
    _: Viewer,
    state: State,
    session: Db,
    background: BackgroundTasks,
    layout: Annotated[
        Literal["dataset", "ubo2003"], Query(alias="format", description="our dataset format or the Bonn layout")
    ] = "dataset",
    images: Annotated[
        Literal["exr", "half", "jpeg"],
        Query(
            description="ubo2003: linear EXR (32-bit floats), half (16-bit floats: half the size) or 8-bit sRGB JPEG"
        ),
    ] = "exr",
) -> FileResponse:
    """The reconstructed BTF (every plan pair; the manifest says which were measured and by what the others were
    made) as a zip in the dataset format or the Bonn layout."""
    scan = scan_row(session, scan_id)
    folder = state.reconstructions.done(state.archive, scan)
    root = f"scan{scan.id:06d}-reconstructed"
    if layout == "dataset":
        file = export_folder(state.archive, folder, root)
        name = f"{root}.zip"
    else:
        file = export_bonn(state.archive, scan, images, folder, root)
        name = f"{root}-ubo2003.zip"
    background.add_task(file.unlink, missing_ok=True)
    return FileResponse(file, media_type="application/zip", filename=name)
