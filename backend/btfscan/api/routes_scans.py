"""/api/scans: the archive — list, filter, search and edit scans; a scan's samples, their images and
thumbnails at any exposure.

Every file served is resolved through `Archive.resolve`, so no request reaches outside the archive. The scan
and sample look-ups here (404 naming what is missing) and the binary responses' descriptions serve the other
scan routes too (`routes_previews`, `routes_transfer`, `routes_evaluations`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import FileResponse, Response
from sqlalchemy import String, cast, func, select
from sqlalchemy.orm import Session

from btfscan.api.deps import MAX_ID, ApiError, Db, DbId, Operator, Order, State, Viewer
from btfscan.api.schemas import ExposureOut, IsoTime, SampleOut, ScanOut, ScanPage, ScanPatch, build
from btfscan.service.evaluations import evaluation_file
from btfscan.service.previews import png
from btfscan.service.reconstructions import reconstruction_record
from btfscan.service.scans import position, scan_plan
from btfscan.store.models import Sample, Scan
from btfscan.store.states import SCAN_OPEN

router = APIRouter(prefix="/api", tags=["scans"])

SORTS = {
    "rig": Scan.rig,
    "strategy": Scan.strategy,
    "created_at": Scan.created_at,
    "material": Scan.material,
    "n": Scan.n,
    "status": Scan.status,
    "id": Scan.id,
}


def _binary(media: str, description: str) -> dict[int | str, dict[str, Any]]:
    return {200: {"content": {media: {"schema": {"type": "string", "format": "binary"}}}, "description": description}}


PNG = _binary("image/png", "PNG, tone-mapped sRGB")
EXR = _binary("image/x-exr", "OpenEXR, linear float32 RGB")
ZIP = _binary("application/zip", "the scan folder in the dataset format")


def scan_outs(state: State, session: Session, scans: list[Scan]) -> list[ScanOut]:
    ids = [s.id for s in scans]
    counts = dict(
        session.execute(
            select(Sample.scan_id, func.count(Sample.id)).where(Sample.scan_id.in_(ids)).group_by(Sample.scan_id)
        ).all()
    )
    return [
        build(
            ScanOut,
            s,
            tags=list(s.tags),
            samples=int(counts.get(s.id, 0)),
            evaluated=evaluation_file(state.archive, s).is_file(),
            reconstructed=reconstruction_record(state.archive, s).is_file(),
        )
        for s in scans
    ]


def _like(text: str) -> str:
    return "%" + text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"


@router.get("/scans", response_model=ScanPage)
def list_scans(
    _: Viewer,
    state: State,
    session: Db,
    material: Annotated[str | None, Query(description="part of the material's name (any case)", max_length=200)] = None,
    tag: str | None = None,
    rig: Annotated[str | None, Query(description="part of the rig's name (any case)", max_length=200)] = None,
    status: str | None = None,
    since: Annotated[IsoTime | None, Query(description="created at or after (ISO 8601)")] = None,
    until: Annotated[IsoTime | None, Query(description="created before (ISO 8601)")] = None,
    q: Annotated[str | None, Query(description="text in the material, notes or tags", max_length=200)] = None,
    sort: Annotated[str, Query(pattern=r"^-?(created_at|material|n|status|id|rig|strategy)$")] = "-created_at",
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> ScanPage:
    if since and until and since > until:
        raise ApiError(
            422, f"since ({since.isoformat()}) is after until ({until.isoformat()}): nothing can match", "since"
        )
    where: list[Any] = []
    if material:
        where.append(func.lower(Scan.material).like(_like(material.lower()), escape="\\"))
    if tag:
        where.append(cast(Scan.tags, String).like(_like(json.dumps(tag)), escape="\\"))
    if rig:
        where.append(func.lower(Scan.rig).like(_like(rig.lower()), escape="\\"))
    if status:
        where.append(Scan.status == status)
    if since:
        where.append(Scan.created_at >= since)
    if until:
        where.append(Scan.created_at < until)
    if q:  # the search column holds material, notes and tags lower-cased: one LIKE per row
        where.append(Scan.search.like(_like(q.lower()), escape="\\"))
    column = SORTS[sort.lstrip("-")]
    order: list[Any] = [column.desc(), Scan.id.desc()] if sort.startswith("-") else [column.asc(), Scan.id.asc()]
    # two queries: a window count(*) over () would make SQLite materialise every matching row for each page
    total = session.scalar(select(func.count()).select_from(Scan).where(*where)) or 0
    scans = list(session.scalars(select(Scan).where(*where).order_by(*order).limit(limit).offset(offset)))
    return ScanPage(items=scan_outs(state, session, scans), total=total, limit=limit, offset=offset)


def scan_row(session: Session, scan_id: int) -> Scan:
    scan = session.get(Scan, scan_id)
    if scan is None:
        raise ApiError(404, f"no scan {scan_id}")
    return scan


@router.get("/scans/{scan_id:id}", response_model=ScanOut)
def get_scan(scan_id: DbId, _: Viewer, state: State, session: Db) -> ScanOut:
    return scan_outs(state, session, [scan_row(session, scan_id)])[0]


@router.patch("/scans/{scan_id:id}", response_model=ScanOut)
def patch_scan(scan_id: DbId, body: ScanPatch, _: Operator, state: State, session: Db) -> ScanOut:
    scan = scan_row(session, scan_id)
    if body.material is not None:
        scan.material = body.material
    if body.notes is not None:
        scan.notes = body.notes
    if body.tags is not None:
        scan.tags = [t.strip() for t in body.tags if t.strip()]
    session.commit()
    if scan.status not in SCAN_OPEN:
        session.refresh(scan)
        state.archive.write_manifest(scan)
    return scan_outs(state, session, [scan])[0]


@router.get("/scans/{scan_id:id}/samples", response_model=list[SampleOut])
def list_samples(
    scan_id: DbId,
    _: Viewer,
    session: Db,
    after: Annotated[
        int | None,
        Query(ge=-1, le=MAX_ID, description="only the samples after this order (what a page watching has)"),
    ] = None,
) -> list[SampleOut]:
    """The scan's samples in acquisition order (with `after`, the newer ones only)."""
    scan = scan_row(session, scan_id)
    plan = scan_plan(scan)
    samples: Iterable[Sample] = scan.samples
    if after is not None:
        newer = select(Sample).where(Sample.scan_id == scan.id, Sample.order > after).order_by(Sample.order)
        samples = session.scalars(newer)
    return [build(SampleOut, s, t=position(plan, s)) for s in samples]


def sample_row(session: Session, scan_id: int, order: int) -> tuple[Scan, Sample]:
    scan = scan_row(session, scan_id)
    sample = session.scalars(select(Sample).where(Sample.scan_id == scan_id, Sample.order == order)).first()
    if sample is None:
        raise ApiError(404, f"scan {scan_id} has no sample {order} (it has {len(scan.samples)})")
    return scan, sample


@router.get("/scans/{scan_id:id}/samples/{order:id}/image.exr", response_class=Response, responses=EXR)
def sample_exr(scan_id: DbId, order: Order, _: Viewer, state: State, session: Db) -> FileResponse:
    scan, sample = sample_row(session, scan_id, order)
    try:
        file = state.archive.local(f"{scan.folder}/{sample.image}")  # fetched once from object storage
    except FileNotFoundError:
        raise ApiError(404, f"the image of sample {order} of scan {scan_id} is missing from the archive") from None
    return FileResponse(file, media_type="image/x-exr", filename=f"scan{scan_id:06d}-{order:05d}.exr")


@router.get("/scans/{scan_id:id}/exposure", response_model=ExposureOut)
def scan_exposure(scan_id: DbId, _: Viewer, state: State, session: Db) -> ExposureOut:
    """The scan's shared white point: the largest of its samples' own (P99.5 of luminance), so that one
    exposure shows every sample on one scale and none clips more than it does alone."""
    scan = scan_row(session, scan_id)
    return ExposureOut(white=state.previews.whites.shared(state.archive, scan), samples=len(scan.samples))


@router.get("/scans/{scan_id:id}/samples/{order:id}/thumbnail.png", response_class=Response, responses=PNG)
def sample_png(
    scan_id: DbId,
    order: Order,
    _: Viewer,
    state: State,
    session: Db,
    size: Annotated[int, Query(ge=16, le=2048)] = 256,
    white: Annotated[
        str,
        Query(
            max_length=40,
            description="`own` (the sample's P99.5 of luminance, the default), `scan` (the scan's shared white: "
            "GET .../exposure), or a linear luminance > 0 to show as white",
        ),
    ] = "own",
    stops: Annotated[float, Query(ge=-10, le=10, description="brighter (+) or darker (-) by this many stops")] = 0.0,
) -> Response:
    """The sample tone-mapped for display (gamma 2.2, sRGB) at the exposure asked for."""
    scan, sample = sample_row(session, scan_id, order)
    image = state.archive.read_image(scan.folder, sample.image)
    if white == "own":
        level = state.previews.whites.of(state.archive, scan, sample, image)
    elif white == "scan":
        level = state.previews.whites.shared(state.archive, scan)
    else:
        try:
            level = float(white)
        except ValueError:
            level = float("nan")
        if not (math.isfinite(level) and level > 0):
            raise ApiError(422, f"white: {white[:40]!r} is not own, scan or a positive number", "white")
    # `scan` changes as samples arrive: cache it briefly; the others are fixed by the URL
    cache = "max-age=5" if white == "scan" else "max-age=86400"
    return Response(png(image, size, level / 2.0**stops), media_type="image/png", headers={"Cache-Control": cache})
