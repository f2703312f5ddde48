"""/api/scans: a scan out of the archive as a zip (the dataset format or the Bonn database layout), and a
dataset or Bonn zip into it as a new scan; the work is `btfscan.service.transfer`'s.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, BackgroundTasks, Form, Query, UploadFile
from fastapi.responses import FileResponse, Response

from btfscan.api.deps import ApiError, Db, DbId, Operator, State, Viewer
from btfscan.api.routes_scans import ZIP, scan_outs, scan_row
from btfscan.api.schemas import ScanOut, has_nul
from btfscan.service.jobs import MAX_TAGS
from btfscan.service.transfer import export_bonn, export_dataset, import_zip

router = APIRouter(prefix="/api", tags=["scans"])


@router.get("/scans/{scan_id:id}/export.zip", response_class=Response, responses=ZIP)
def export_zip(scan_id: DbId, _: Viewer, state: State, session: Db, background: BackgroundTasks) -> FileResponse:
    """The scan folder as a zip in the dataset format (the manifest made from the rows, so a scan still
    running exports what it has)."""
    scan = scan_row(session, scan_id)
    file = export_dataset(state.archive, scan)
    background.add_task(file.unlink, missing_ok=True)
    return FileResponse(file, media_type="application/zip", filename=f"scan{scan.id:06d}.zip")


@router.get("/scans/{scan_id:id}/export", response_class=Response, responses=ZIP)
def export(
    scan_id: DbId,
    _: Viewer,
    state: State,
    session: Db,
    background: BackgroundTasks,
    layout: Annotated[
        Literal["ubo2003", "dataset"], Query(alias="format", description="the Bonn database layout or ours")
    ],
    images: Annotated[
        Literal["exr", "half", "jpeg"],
        Query(
            description="ubo2003: linear EXR (32-bit floats), half (16-bit floats: half the size) or 8-bit sRGB JPEG"
        ),
    ] = "exr",
) -> FileResponse:
    """The scan as a zip: `format=ubo2003` names each image by its four angles in whole degrees as the Bonn BTF
    database does (two samples that round to one name: 409); `format=dataset` is `export.zip`."""
    if layout == "dataset":
        return export_zip(scan_id, _, state, session, background)
    scan = scan_row(session, scan_id)
    file = export_bonn(state.archive, scan, images)
    background.add_task(file.unlink, missing_ok=True)
    return FileResponse(file, media_type="application/zip", filename=f"scan{scan.id:06d}-ubo2003.zip")


@router.post("/scans/import", response_model=ScanOut, status_code=201)
def import_scan(
    file: UploadFile,
    who: Operator,
    state: State,
    session: Db,
    material: Annotated[str | None, Form(min_length=1, max_length=200)] = None,
    notes: Annotated[str, Form(max_length=10_000)] = "",
    tags: Annotated[str, Form(description="comma-separated, each at most 100 characters", max_length=5_100)] = "",
) -> ScanOut:
    """A dataset folder zip (as `export.zip` makes, or `btfscan simulate` writes) as a new archived scan; or a
    Bonn BTF database zip (UBO2003, ATRIUM: images named by their angles), as a dense hemisphere scan."""
    for name, text in (("material", material), ("notes", notes), ("tags", tags)):  # before any unpacking
        if has_nul(text):
            raise ApiError(422, f"{name}: text must not contain NUL characters", name)
    given_tags = [t.strip() for t in tags.split(",") if t.strip()]
    if len(given_tags) > MAX_TAGS or any(len(t) > 100 for t in given_tags):
        raise ApiError(422, f"tags: at most {MAX_TAGS} tags of at most 100 characters each", "tags")
    limit = state.settings.max_upload_mb << 20
    scan = import_zip(state.archive, session, file.file, file.filename, limit, who.who, material, notes, given_tags)
    return scan_outs(state, session, [scan])[0]
