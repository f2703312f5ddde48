"""/api/scans: the archive — list, filter, search; a scan's samples and images; the cylinder preview; the
scan as a dataset zip; importing a dataset zip as a new scan; evaluating a dense scan.

Every file served is resolved through `Archive.resolve`, so no request reaches outside the archive.
"""

from __future__ import annotations

import io
import json
import logging
import math
import shutil
import tempfile
import threading
import zipfile
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from pathlib import Path
from threading import Lock
from typing import Annotated, Any, Literal

from fastapi import APIRouter, BackgroundTasks, Form, Query, UploadFile
from fastapi.responses import FileResponse, Response
from PIL import Image as PILImage
from pydantic import ValidationError
from sqlalchemy import String, cast, func, select
from sqlalchemy.orm import Session

from btfscan.api.deps import MAX_ID, ApiError, Db, DbId, Operator, Order, State, Viewer
from btfscan.api.schemas import (
    MAX_TAGS,
    EvaluationIn,
    EvaluationOut,
    ExposureOut,
    IsoTime,
    SampleOut,
    ScanOut,
    ScanPage,
    ScanPatch,
    ScanScoreOut,
    ScoreOut,
    build,
    has_nul,
)
from btfscan.api.zipimport import keep_images, manifest_tags, manifest_text, unpack
from btfscan.dataset import MANIFEST, Dataset, DatasetError, DenseScan, load_dataset, manifest
from btfscan.evaluation.cylinder import DEFAULT_WIDTH, render_cylinder
from btfscan.evaluation.interpolate import BTFInterpolator
from btfscan.evaluation.metrics import flip, ssim
from btfscan.evaluation.report import evaluate
from btfscan.evaluation.sphere import DenseHemisphere, budgets, evaluate_hemisphere, parse_light, render_sphere
from btfscan.exr import read_exr, write_exr
from btfscan.geometry import InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image, block_mean, luminance, mean_luminance, to_srgb8, white_point
from btfscan.plans import Plan, plan_from_json
from btfscan.sampling import STRATEGIES
from btfscan.store.archive import sha256_file
from btfscan.store.models import Sample, Scan, utcnow
from btfscan.ubo import UboError, export_ubo

log = logging.getLogger(__name__)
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
            evaluated=_evaluation_file(state, s).is_file(),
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
    rig: str | None = None,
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
        where.append(Scan.rig == rig)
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


def _scan(session: Session, scan_id: int) -> Scan:
    scan = session.get(Scan, scan_id)
    if scan is None:
        raise ApiError(404, f"no scan {scan_id}")
    return scan


@router.get("/scans/{scan_id:id}", response_model=ScanOut)
def get_scan(scan_id: DbId, _: Viewer, state: State, session: Db) -> ScanOut:
    return scan_outs(state, session, [_scan(session, scan_id)])[0]


@router.patch("/scans/{scan_id:id}", response_model=ScanOut)
def patch_scan(scan_id: DbId, body: ScanPatch, _: Operator, state: State, session: Db) -> ScanOut:
    scan = _scan(session, scan_id)
    if body.material is not None:
        scan.material = body.material
    if body.notes is not None:
        scan.notes = body.notes
    if body.tags is not None:
        scan.tags = [t.strip() for t in body.tags if t.strip()]
    session.commit()
    if scan.status not in ("running", "paused"):
        session.refresh(scan)
        state.archive.write_manifest(scan)
    return scan_outs(state, session, [scan])[0]


def _path(scan: Scan) -> InPlanePath | None:
    """The scan's in-plane path (what the cylinder needs), if its plan is one."""
    plan = _plan(scan)
    return plan if isinstance(plan, InPlanePath) else None


def _plan(scan: Scan) -> Plan | None:
    try:
        return plan_from_json(scan.plan)
    except ValueError:
        return None


def _t(path: Plan | None, s: Sample) -> float | None:
    if path is None:
        return None
    try:
        return path.t_of(*s.directions())
    except ValueError:
        return None


@router.get("/scans/{scan_id:id}/samples", response_model=list[SampleOut])
def list_samples(scan_id: DbId, _: Viewer, session: Db) -> list[SampleOut]:
    scan = _scan(session, scan_id)
    path = _plan(scan)
    return [build(SampleOut, s, t=_t(path, s)) for s in scan.samples]


def _sample(session: Session, scan_id: int, order: int) -> tuple[Scan, Sample]:
    scan = _scan(session, scan_id)
    sample = session.scalars(select(Sample).where(Sample.scan_id == scan_id, Sample.order == order)).first()
    if sample is None:
        raise ApiError(404, f"scan {scan_id} has no sample {order} (it has {len(scan.samples)})")
    return scan, sample


@router.get("/scans/{scan_id:id}/samples/{order:id}/image.exr", response_class=Response, responses=EXR)
def sample_exr(scan_id: DbId, order: Order, _: Viewer, state: State, session: Db) -> FileResponse:
    scan, sample = _sample(session, scan_id, order)
    file = state.archive.resolve(f"{scan.folder}/{sample.image}")
    if not file.is_file():
        raise ApiError(404, f"the image of sample {order} of scan {scan_id} is missing from the archive")
    return FileResponse(file, media_type="image/x-exr", filename=f"scan{scan_id:06d}-{order:05d}.exr")


def png(image: Image, size: int | None = None, white: float | None = None) -> bytes:
    rgb = to_srgb8(image, white)
    picture = PILImage.fromarray(rgb)
    if size is not None and max(picture.size) > size:
        picture.thumbnail((size, size))
    out = io.BytesIO()
    picture.save(out, format="PNG")
    return out.getvalue()


class WhiteCache:
    """Each sample's own white point (P99.5 of its luminance), keyed by archive, scan, order and checksum: a
    scan's shared white is the largest of them, and a live scan reads only its new images for it."""

    def __init__(self, size: int = 100_000) -> None:
        self.items: OrderedDict[tuple[str, int, int, str], float] = OrderedDict()
        self.size, self.lock = size, Lock()

    def of(self, state: State, scan: Scan, sample: Sample, image: Image | None = None) -> float:
        key = (str(state.archive.root), scan.id, sample.order, sample.sha256)
        with self.lock:
            if key in self.items:
                return self.items[key]
        if image is None:
            image = read_exr(state.archive.resolve(f"{scan.folder}/{sample.image}"))
        white = white_point(luminance(image))
        with self.lock:
            self.items[key] = white
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return white

    def shared(self, state: State, scan: Scan) -> float:
        return max((self.of(state, scan, s) for s in scan.samples), default=1.0)


whites = WhiteCache()


@router.get("/scans/{scan_id:id}/exposure", response_model=ExposureOut)
def scan_exposure(scan_id: DbId, _: Viewer, state: State, session: Db) -> ExposureOut:
    """The scan's shared white point: the largest of its samples' own (P99.5 of luminance), so that one
    exposure shows every sample on one scale and none clips more than it does alone."""
    scan = _scan(session, scan_id)
    return ExposureOut(white=whites.shared(state, scan), samples=len(scan.samples))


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
    scan, sample = _sample(session, scan_id, order)
    image = read_exr(state.archive.resolve(f"{scan.folder}/{sample.image}"))
    if white == "own":
        level = whites.of(state, scan, sample, image)
    elif white == "scan":
        level = whites.shared(state, scan)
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


class CylinderCache:
    """The last few cylinders, keyed by archive, scan, samples stored and width: a live scan's preview is rebuilt
    only when a sample arrives (the archive: scan ids are an archive's own)."""

    def __init__(self, size: int = 8) -> None:
        self.items: OrderedDict[tuple[str, int, int, int], Image] = OrderedDict()
        self.size, self.lock = size, Lock()

    def get(self, state: State, scan: Scan, width: int) -> Image:
        key = (str(state.archive.root), scan.id, len(scan.samples), width)
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        path = _path(scan)
        if path is None:
            raise ApiError(409, f"scan {scan.id} is not on an in-plane path; it has no cylinder preview")
        if not scan.samples:
            raise ApiError(409, f"scan {scan.id} has no samples yet")
        images: dict[float, Image] = {}
        for s in scan.samples:
            t = _t(path, s)
            if t is not None:
                images[t] = read_exr(state.archive.resolve(f"{scan.folder}/{s.image}"))
        cylinder = render_cylinder(path, images, width)
        with self.lock:
            self.items[key] = cylinder
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return cylinder


cylinders = CylinderCache()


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
    scan, dense = _scan(session, scan_id), _scan(session, reference)
    ref_path = _path(dense)
    if ref_path is None or _path(scan) is None:
        raise ApiError(
            409, "scores compare in-plane scans (the cylinder); a hemisphere's sphere score is its evaluation"
        )
    if len(dense.samples) != ref_path.grid.size:
        raise ApiError(
            409, f"scan {reference} is not dense: {len(dense.samples)} of its path's {ref_path.grid.size} points"
        )
    if not scan.samples:
        raise ApiError(409, f"scan {scan_id} has no samples yet")
    images: dict[float, Image] = {}
    for s in scan.samples:
        t = _t(ref_path, s)
        if t is None:
            light, view = s.directions()
            where = f"light {light.theta:g}/{light.phi:g} deg, view {view.theta:g}/{view.phi:g} deg"
            raise ApiError(409, f"sample {s.order} of scan {scan_id} ({where}) is not on scan {reference}'s path")
        images[t] = read_exr(state.archive.resolve(f"{scan.folder}/{s.image}"))
    # the dense scan's own cylinder is the one its page shows: cached, so scoring A and B reads it once
    first = read_exr(state.archive.resolve(f"{dense.folder}/{dense.samples[0].image}"))
    shapes = {im.shape for im in (*images.values(), first)}
    if len(shapes) != 1:
        raise ApiError(409, f"the two scans' images differ in size: {sorted(shapes)}")
    ours, theirs = render_cylinder(ref_path, images), cylinders.get(state, dense, DEFAULT_WIDTH)
    return ScanScoreOut(
        scan=scan_id, reference=reference, samples=len(images), ssim=ssim(theirs, ours), flip=flip(theirs, ours)
    )


@router.get("/scans/{scan_id:id}/cylinder.png", response_class=Response, responses=PNG)
def cylinder_png(
    scan_id: DbId, _: Viewer, state: State, session: Db, width: Annotated[int, Query(ge=16, le=4096)] = 512
) -> Response:
    """The paper's cylinder rendered from the samples stored so far, tone-mapped."""
    return Response(png(cylinders.get(state, _scan(session, scan_id), width)), media_type="image/png")


@router.get("/scans/{scan_id:id}/cylinder.exr", response_class=Response, responses=EXR)
def cylinder_exr(
    scan_id: DbId, _: Viewer, state: State, session: Db, width: Annotated[int, Query(ge=16, le=4096)] = 512
) -> Response:
    """The cylinder as linear radiance."""
    return exr_response(cylinders.get(state, _scan(session, scan_id), width), f"scan{scan_id:06d}-cylinder.exr")


def exr_response(image: Image, filename: str) -> Response:
    """A rendered image as a linear EXR download."""
    with tempfile.TemporaryDirectory() as tmp:
        write_exr(Path(tmp) / "image.exr", image)
        data = (Path(tmp) / "image.exr").read_bytes()
    return Response(
        data, media_type="image/x-exr", headers={"Content-Disposition": f'attachment; filename="{filename}"'}
    )


class SphereCache:
    """A hemisphere scan's sphere previews. The samples' images are kept per scan at the preview's texture
    size (each read once, a live scan's new ones as they arrive; the few most recent scans), and the last
    renders keyed by samples stored, light and size."""

    TEXTURE = 128  # the texture the preview samples: the sphere shows each texel about once at 128 px
    SCANS = 2

    def __init__(self) -> None:
        self.images: OrderedDict[tuple[str, int], dict[int, Image]] = OrderedDict()  # (archive, scan) -> order -> image
        self.renders: OrderedDict[tuple[str, int, int, float, float, int], Image] = OrderedDict()
        self.lock = Lock()

    def get(self, state: State, scan: Scan, light: tuple[float, float], size: int) -> Image:
        which = (str(state.archive.root), scan.id)  # scan ids are an archive's own
        key = (*which, len(scan.samples), *light, size)
        with self.lock:
            if key in self.renders:
                self.renders.move_to_end(key)
                return self.renders[key]
        plan = _plan(scan)
        if not isinstance(plan, HemispherePlan):
            raise ApiError(409, f"scan {scan.id} is not a hemisphere scan; it has no sphere preview")
        if not scan.samples:
            raise ApiError(409, f"scan {scan.id} has no samples yet")
        with self.lock:
            known = dict(self.images.get(which, {}))
        for s in scan.samples:
            if s.order not in known:
                image = read_exr(state.archive.resolve(f"{scan.folder}/{s.image}"))
                known[s.order] = block_mean(image, max(1, min(image.shape[:2]) // self.TEXTURE))
        samples = sorted(scan.samples, key=lambda s: s.order)
        btf = BTFInterpolator([s.directions() for s in samples], [known[s.order] for s in samples])
        sphere = render_sphere(btf, light, size)
        with self.lock:
            self.images[which] = known
            self.images.move_to_end(which)
            while len(self.images) > self.SCANS:
                self.images.popitem(last=False)
            self.renders[key] = sphere
            while len(self.renders) > 16:
                self.renders.popitem(last=False)
        return sphere


spheres = SphereCache()


def _light(text: str) -> tuple[float, float]:
    try:
        return parse_light(text)
    except ValueError as e:
        raise ApiError(422, f"light: {e}", "light") from None


LightQuery = Annotated[str, Query(max_length=40, description="THETA,PHI in degrees, from the view")]
SphereSize = Annotated[int, Query(ge=16, le=1024, description="pixels across")]


@router.get("/scans/{scan_id:id}/sphere.png", response_class=Response, responses=PNG)
def sphere_png(
    scan_id: DbId, _: Viewer, state: State, session: Db, light: LightQuery = "45,0", size: SphereSize = 256
) -> Response:
    """A hemisphere scan's sphere, lit from `light`, rendered from the samples stored so far, tone-mapped."""
    image = spheres.get(state, _scan(session, scan_id), _light(light), size)
    return Response(png(image), media_type="image/png")


@router.get("/scans/{scan_id:id}/sphere.exr", response_class=Response, responses=EXR)
def sphere_exr(
    scan_id: DbId, _: Viewer, state: State, session: Db, light: LightQuery = "45,0", size: SphereSize = 256
) -> Response:
    """The sphere as linear radiance."""
    image = spheres.get(state, _scan(session, scan_id), _light(light), size)
    return exr_response(image, f"scan{scan_id:06d}-sphere.exr")


@router.get("/scans/{scan_id:id}/export.zip", response_class=Response, responses=ZIP)
def export_zip(scan_id: DbId, _: Viewer, state: State, session: Db, background: BackgroundTasks) -> FileResponse:
    """The scan folder as a zip in the dataset format (the manifest made from the rows, so a scan still
    running exports what it has)."""
    scan = _scan(session, scan_id)
    root = f"scan{scan.id:06d}"
    handle = tempfile.NamedTemporaryFile(suffix=".zip", delete=False)  # noqa: SIM115 - removed after sending
    with zipfile.ZipFile(handle, "w", zipfile.ZIP_STORED) as z:  # EXRs are compressed already
        z.writestr(f"{root}/{MANIFEST}", json.dumps(manifest(state.archive.dataset(scan)), indent=1) + "\n")
        for s in scan.samples:
            z.write(state.archive.resolve(f"{scan.folder}/{s.image}"), f"{root}/{s.image}")
    handle.close()
    background.add_task(Path(handle.name).unlink, missing_ok=True)
    return FileResponse(handle.name, media_type="application/zip", filename=f"{root}.zip")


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
    images: Annotated[Literal["exr", "jpeg"], Query(description="ubo2003: linear EXR or 8-bit sRGB JPEG")] = "exr",
) -> FileResponse:
    """The scan as a zip: `format=ubo2003` names each image by its four angles in whole degrees as the Bonn BTF
    database does (two samples that round to one name: 409); `format=dataset` is `export.zip`."""
    if layout == "dataset":
        return export_zip(scan_id, _, state, session, background)
    scan = _scan(session, scan_id)
    root = f"scan{scan.id:06d}"
    handle = tempfile.NamedTemporaryFile(suffix=".zip", delete=False)  # noqa: SIM115 - removed after sending
    background.add_task(Path(handle.name).unlink, missing_ok=True)
    try:
        with handle:
            export_ubo(state.archive.dataset(scan), handle, images, folder=root)
    except UboError as e:
        raise ApiError(409, f"scan {scan.id} cannot be named in the Bonn layout: {e}") from None
    return FileResponse(handle.name, media_type="application/zip", filename=f"{root}-ubo2003.zip")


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
    incoming = state.archive.resolve("incoming")
    incoming.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(dir=incoming) as tmp:
        root = unpack(file, Path(tmp), state.settings.max_upload_mb << 20, material)  # a Bonn zip: converted
        try:
            dataset = load_dataset(root)
            if not dataset.samples:
                raise DatasetError(f"{root / MANIFEST}: the dataset has no samples")
            lums = [mean_luminance(image) for image in dataset.images()]  # every image must read
        except DatasetError as e:  # named inside the zip, not by where the server unpacked it
            raise ApiError(422, f"file: {str(e).replace(str(root), file.filename or 'the zip')}", "file") from None
        path = dataset.path
        if path is None:
            try:
                path = dataset.in_plane_path()
            except DatasetError:
                path = None
        clean = keep_images(state.archive, dataset, root, Path(tmp) / "clean")  # only what the format defines
        scan = Scan(
            rig=None,
            material=material or manifest_text(dataset.material, "material", 200),
            notes=notes or manifest_text(dataset.extra.get("notes", ""), "notes", 10_000),
            tags=given_tags or manifest_tags(dataset.extra.get("tags", [])),
            operator=who.who,
            plan=path.to_json() if path is not None else {},
            strategy=manifest_text(dataset.extra.get("strategy", "imported"), "strategy", 100),
            n=len(dataset.samples),
            status="imported",
            folder=f"pending-import-{Path(tmp).name}",
            started_at=utcnow(),
            finished_at=utcnow(),
        )
        session.add(scan)
        session.flush()
        scan.folder = state.archive.scan_folder(scan.id)
        target = state.archive.resolve(scan.folder)
        if target.exists():
            raise ApiError(409, f"the archive already has a folder {scan.folder}; run the start-up reconciliation")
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
        shutil.move(clean, target)  # the folder is in place before its rows commit
        try:
            session.commit()
        except Exception:
            shutil.rmtree(target, ignore_errors=True)
            raise
    session.refresh(scan)
    state.archive.write_manifest(scan)
    return scan_outs(state, session, [scan])[0]


def _evaluation_file(state: State, scan: Scan) -> Path:
    return state.archive.resolve(f"{scan.folder}/evaluation.json")


MAX_EVALUATIONS = 2  # running at once on one server: each keeps a core busy for seconds to minutes


@router.post("/scans/{scan_id:id}/evaluation", response_model=EvaluationOut, status_code=202)
def run_evaluation(scan_id: DbId, body: EvaluationIn, _: Operator, state: State, session: Db) -> EvaluationOut:
    """Start `btfscan evaluate` on an archived dense scan, in the background: each strategy at each n, scored on
    the cylinder (in-plane) or the sphere (hemisphere). Answers at once (202) with the evaluation running;
    GET this address for its progress and, once done, its scores."""
    scan = _scan(session, scan_id)
    if scan.status in ("running", "paused"):
        raise ApiError(409, f"scan {scan_id} is {scan.status}; evaluate it once it is complete")
    for st in body.strategies:
        if st not in STRATEGIES:
            raise ApiError(422, f"strategies: {st!r} is not one of {', '.join(sorted(STRATEGIES))}", "strategies")
    dataset = state.archive.dataset(scan)  # from the rows (the images are read in the background)
    plan = dataset.path
    if not isinstance(plan, HemispherePlan):
        try:
            plan = dataset.in_plane_path()
        except DatasetError as e:
            raise ApiError(409, f"scan {scan_id} cannot be evaluated: {e}") from None
    size = len(plan.pairs) if isinstance(plan, HemispherePlan) else plan.grid.size
    if len(dataset.samples) != size:
        what = "pairs of its hemisphere plan" if isinstance(plan, HemispherePlan) else "points of its path"
        raise ApiError(409, f"scan {scan_id} is not dense: it has {len(dataset.samples)} of the {size} {what}")
    ns = sorted(set(body.ns if body.ns is not None else (budgets(plan) if isinstance(plan, HemispherePlan) else NS)))
    for n in ns:
        if not 2 <= n <= size:
            raise ApiError(422, f"ns: {n} is not between 2 and {size} (the points of the scan)", "ns")
    kind: Literal["cylinder", "sphere"] = "sphere" if isinstance(plan, HemispherePlan) else "cylinder"
    started = EvaluationOut(
        scan_id=scan.id,
        material=scan.material,
        state="running",
        score=kind,
        done=0,
        of=len(body.strategies) * len(ns),
        scores=[],
        created_at=utcnow(),
    )
    with state.evaluations_lock:
        running = {e.scan_id: e for e in state.evaluations.values() if e.state == "running"}
        if scan.id in running:
            raise ApiError(409, f"scan {scan_id} is being evaluated ({running[scan.id].done} of {started.of} done)")
        if len(running) >= MAX_EVALUATIONS:
            busy = ", ".join(str(k) for k in sorted(running))
            raise ApiError(409, f"{len(running)} evaluations are running (scans {busy}); start this one after them")
        state.evaluations[scan.id] = started
    threading.Thread(
        target=_evaluate, args=(state, scan.id, dataset, body.strategies, ns, body.flip, kind), daemon=True
    ).start()
    return started


NS = (10, 20, 30, 40)  # an in-plane evaluation's default sample counts


def _evaluate(
    state: State,
    scan_id: int,
    dataset: Dataset,
    strategies: list[str],
    ns: list[int],
    flip: bool,
    kind: Literal["cylinder", "sphere"],
) -> None:
    """The evaluation's work, on its own thread: progress in `state.evaluations`, the result in the scan
    folder's evaluation.json (written whole), a failure kept with its message until the next POST."""

    def counted(jobs: Iterable[tuple[str, int]]) -> Iterator[tuple[str, int]]:
        for k, job in enumerate(jobs):
            with state.evaluations_lock:
                state.evaluations[scan_id] = state.evaluations[scan_id].model_copy(update={"done": k})
            yield job

    try:
        if kind == "sphere":
            result = evaluate_hemisphere(DenseHemisphere.from_dataset(dataset), strategies, ns, progress=counted)
            rows = result["scores"]
            assert isinstance(rows, list)
            scores = [
                ScoreOut(
                    strategy=str(r["strategy"]),
                    n=int(r["n"]),
                    ssim=float(r["sphere"]),
                    flip=None,
                    unsampled=float(r["unsampled"]),
                    per_light=[float(x) for x in r["per_light"]],
                    samples=[float(k) for k in r["samples"]],
                )
                for r in rows
            ]
        else:
            evaluation = evaluate(
                DenseScan.from_dataset(dataset), strategies, ns, None, with_flip=flip, progress=counted
            )
            scores = [
                ScoreOut(strategy=s.strategy, n=s.n, ssim=s.ssim, flip=s.flip, samples=list(s.samples))
                for s in evaluation.scores
            ]
        with state.evaluations_lock:
            out = state.evaluations[scan_id].model_copy(update={"state": "done", "done": len(scores), "scores": scores})
        file = dataset.root / "evaluation.json"
        tmp = file.with_name(".evaluation.json.tmp")
        tmp.write_text(out.model_dump_json(indent=1), encoding="utf-8")
        tmp.replace(file)
        with state.evaluations_lock:
            del state.evaluations[scan_id]
    except Exception as e:  # reported on the evaluation, not lost on a thread: GET shows it
        log.exception("evaluation of scan %s failed", scan_id)
        with state.evaluations_lock:
            state.evaluations[scan_id] = state.evaluations[scan_id].model_copy(
                update={"state": "failed", "error": f"{type(e).__name__}: {e}".replace(str(dataset.root), "the scan")}
            )


@router.get("/scans/{scan_id:id}/evaluation", response_model=EvaluationOut)
def get_evaluation(scan_id: DbId, _: Viewer, state: State, session: Db) -> EvaluationOut:
    """The scan's evaluation: running (with its progress), failed (with the error), or done (its scores)."""
    scan = _scan(session, scan_id)
    with state.evaluations_lock:
        current = state.evaluations.get(scan.id)
    if current is not None:
        return current
    file = _evaluation_file(state, scan)
    if not file.is_file():
        raise ApiError(404, f"scan {scan_id} has not been evaluated (POST to this address to run it)")
    try:
        return EvaluationOut.model_validate_json(file.read_text(encoding="utf-8"))
    except (ValidationError, OSError, UnicodeDecodeError) as e:
        raise ApiError(
            409, f"the stored evaluation of scan {scan_id} cannot be read ({type(e).__name__}); POST to run it again"
        ) from None
