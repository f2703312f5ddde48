"""/api/scans/{id}: the previews of a scan — the cylinder (in-plane) and the sphere (hemisphere), tone-mapped
or linear, and the score of a scan against a dense one; made and cached by `btfscan.service.previews`.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from btfscan.api.deps import MAX_ID, ApiError, Db, DbId, State, Viewer
from btfscan.api.routes_scans import EXR, PNG, scan_row
from btfscan.api.schemas import MethodName, ScanScoreOut
from btfscan.evaluation.sphere import parse_light
from btfscan.service.offload import Cancelled
from btfscan.service.previews import cylinder_score, exr_bytes, png, sphere_file
from btfscan.store.models import Scan

router = APIRouter(prefix="/api", tags=["scans"])


@router.get("/scans/{scan_id:id}/score", response_model=ScanScoreOut)
def score_against(
    scan_id: DbId,
    _: Viewer,
    state: State,
    session: Db,
    reference: Annotated[
        int, Query(ge=1, le=MAX_ID, description="a dense in-plane scan (of the same material, as a rule)")
    ],
) -> ScanScoreOut:
    """How well this scan's samples stand in for a dense scan: the cylinder interpolated from them against the
    dense scan's own (SSIM, and FLIP where it is installed), over the dense scan's path. In-plane scans only."""
    scan, dense = scan_row(session, scan_id), scan_row(session, reference)
    found = cylinder_score(state.archive, state.previews.cylinders, scan, dense)
    return ScanScoreOut(scan=scan_id, reference=reference, samples=found.samples, ssim=found.ssim, flip=found.flip)


@router.get("/scans/{scan_id:id}/cylinder.png", response_class=Response, responses=PNG)
def cylinder_png(
    scan_id: DbId, _: Viewer, state: State, session: Db, width: Annotated[int, Query(ge=16, le=4096)] = 512
) -> Response:
    """The paper's cylinder rendered from the samples stored so far, tone-mapped."""
    cylinder = state.previews.cylinders.get(state.archive, scan_row(session, scan_id), width)
    return Response(png(cylinder), media_type="image/png")


@router.get("/scans/{scan_id:id}/cylinder.exr", response_class=Response, responses=EXR)
def cylinder_exr(
    scan_id: DbId, _: Viewer, state: State, session: Db, width: Annotated[int, Query(ge=16, le=4096)] = 512
) -> Response:
    """The cylinder as linear radiance."""
    cylinder = state.previews.cylinders.get(state.archive, scan_row(session, scan_id), width)
    return exr_response(exr_bytes(cylinder), f"scan{scan_id:06d}-cylinder.exr")


def exr_response(exr: bytes, filename: str) -> Response:
    """A rendered image's linear EXR file as a download."""
    return Response(
        exr,
        media_type="image/x-exr",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


async def _sphere(
    request: Request, state: State, scan_id: int, light: str, size: int, method: str, kind: str
) -> Response:
    """The sphere file, made in the server's work process (a render holds an interpreter for up to a second);
    the render is stopped if the client leaves before it is done. One made before is sent again at once."""
    where = _light(light)
    state.offload.refuse_if_full("sphere")  # the 503 costs no database read: a client may ask again at once
    scan = await run_in_threadpool(_with_samples, state, scan_id)
    key = (state.archive.url, scan.id, len(scan.samples), *where, size, method, kind)
    made = state.previews.sphere_files.get(key)
    if made is None:
        try:
            made = await state.offload.run(
                "sphere", sphere_file, state.archive, scan, where, size, method, kind, gone=request.is_disconnected
            )
        except Cancelled:
            return Response(status_code=499)  # no one is there to read it (nginx's "client closed request")
        state.previews.sphere_files.put(key, made)
    if kind == "png":
        return Response(made, media_type="image/png")
    return exr_response(made, f"scan{scan_id:06d}-sphere.exr")


def _with_samples(state: State, scan_id: int) -> Scan:
    """The scan with its samples loaded, to be sent to the work process."""
    with state.sessions() as session:
        scan = scan_row(session, scan_id)
        scan.samples  # noqa: B018 (loaded now, while the session is open)
        return scan


def _light(text: str) -> tuple[float, float]:
    try:
        return parse_light(text)
    except ValueError as e:
        raise ApiError(422, f"light: {e}", "light") from None


LightQuery = Annotated[str, Query(max_length=40, description="THETA,PHI in degrees, from the view")]
SphereSize = Annotated[int, Query(ge=16, le=1024, description="pixels across")]
MethodQuery = Annotated[
    MethodName, Query(description="the reconstructor of the pairs not measured (auto: chosen per scan)")
]


@router.get("/scans/{scan_id:id}/sphere.png", response_class=Response, responses=PNG)
async def sphere_png(
    request: Request,
    scan_id: DbId,
    _: Viewer,
    state: State,
    light: LightQuery = "45,0",
    size: SphereSize = 256,
    method: MethodQuery = "auto",
) -> Response:
    """A hemisphere scan's sphere, lit from `light`, rendered from the samples stored so far (the pairs not
    measured made by the reconstructor `method`), tone-mapped."""
    return await _sphere(request, state, scan_id, light, size, method, "png")


@router.get("/scans/{scan_id:id}/sphere.exr", response_class=Response, responses=EXR)
async def sphere_exr(
    request: Request,
    scan_id: DbId,
    _: Viewer,
    state: State,
    light: LightQuery = "45,0",
    size: SphereSize = 256,
    method: MethodQuery = "auto",
) -> Response:
    """The sphere as linear radiance."""
    return await _sphere(request, state, scan_id, light, size, method, "exr")
