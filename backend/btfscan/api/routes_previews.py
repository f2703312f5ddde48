"""/api/scans/{id}: the previews of a scan — the cylinder (in-plane) and the sphere (hemisphere), tone-mapped
or linear, and the score of a scan against a dense one; made and cached by `btfscan.service.previews`.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response

from btfscan.api.deps import MAX_ID, ApiError, Db, DbId, State, Viewer
from btfscan.api.routes_scans import EXR, PNG, scan_row
from btfscan.api.schemas import MethodName, ScanScoreOut
from btfscan.evaluation.sphere import parse_light
from btfscan.imaging import Image
from btfscan.service.previews import cylinder_score, exr_bytes, png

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
    return exr_response(cylinder, f"scan{scan_id:06d}-cylinder.exr")


def exr_response(image: Image, filename: str) -> Response:
    """A rendered image as a linear EXR download."""
    return Response(
        exr_bytes(image),
        media_type="image/x-exr",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


def _sphere(state: State, session: Db, scan_id: int, light: str, size: int, method: str) -> Image:
    return state.previews.spheres.get(state.archive, scan_row(session, scan_id), _light(light), size, method)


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
def sphere_png(
    scan_id: DbId,
    _: Viewer,
    state: State,
    session: Db,
    light: LightQuery = "45,0",
    size: SphereSize = 256,
    method: MethodQuery = "auto",
) -> Response:
    """A hemisphere scan's sphere, lit from `light`, rendered from the samples stored so far (the pairs not
    measured made by the reconstructor `method`), tone-mapped."""
    return Response(png(_sphere(state, session, scan_id, light, size, method)), media_type="image/png")


@router.get("/scans/{scan_id:id}/sphere.exr", response_class=Response, responses=EXR)
def sphere_exr(
    scan_id: DbId,
    _: Viewer,
    state: State,
    session: Db,
    light: LightQuery = "45,0",
    size: SphereSize = 256,
    method: MethodQuery = "auto",
) -> Response:
    """The sphere as linear radiance."""
    image = _sphere(state, session, scan_id, light, size, method)
    return exr_response(image, f"scan{scan_id:06d}-sphere.exr")
