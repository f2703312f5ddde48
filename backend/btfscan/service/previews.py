"""What the archive shows of a scan besides its images: white points, the cylinder and sphere previews and a
score against a dense scan, each kept in a small cache the server holds, and the encodings it sends.

Contract: the caches are keyed by archive, scan and what was stored, so a live scan's preview is rebuilt only
when a sample arrives and two archives never share an entry; a scan that has no such preview (not on an
in-plane path, not a hemisphere, no samples yet) is `NotPossible` with the reason.
"""

from __future__ import annotations

import io
import tempfile
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from threading import Lock
from typing import Any, cast

import numpy as np
from PIL import Image as PILImage

from btfscan.evaluation.cylinder import DEFAULT_WIDTH, render_cylinder
from btfscan.evaluation.metrics import flip, ssim
from btfscan.evaluation.sphere import RenderCancelled, render_from, render_sphere
from btfscan.exr import write_exr
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image, block_mean, luminance, to_srgb8, white_point
from btfscan.reconstruction.base import Reconstruction, ReconstructionCancelled, ReconstructionError
from btfscan.reconstruction.interpolate import BTFInterpolator
from btfscan.reconstruction.methods import METHODS, reconstruct
from btfscan.reconstruction.prior import PriorError
from btfscan.service import offload
from btfscan.service.errors import Invalid, NotPossible
from btfscan.service.scans import position, scan_path, scan_plan
from btfscan.store.archive import Archive
from btfscan.store.models import Sample, Scan


def png(image: Image, size: int | None = None, white: float | None = None) -> bytes:
    """The image tone-mapped (gamma 2.2, sRGB, `white` shown as white) as PNG, at most `size` pixels across."""
    rgb = to_srgb8(image, white)
    picture = PILImage.fromarray(rgb)
    if size is not None and max(picture.size) > size:
        picture.thumbnail((size, size))
    out = io.BytesIO()
    picture.save(out, format="PNG")
    return out.getvalue()


def exr_bytes(image: Image) -> bytes:
    """The image as a linear OpenEXR file's bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        write_exr(Path(tmp) / "image.exr", image)
        return (Path(tmp) / "image.exr").read_bytes()


class WhiteCache:
    """Each sample's own white point (P99.5 of its luminance), keyed by archive, scan, order and checksum: a
    scan's shared white is the largest of them, and a live scan reads only its new images for it."""

    def __init__(self, size: int = 100_000) -> None:
        self.items: OrderedDict[tuple[str, int, int, str], float] = OrderedDict()
        self.size, self.lock = size, Lock()

    def of(self, archive: Archive, scan: Scan, sample: Sample, image: Image | None = None) -> float:
        key = (archive.url, scan.id, sample.order, sample.sha256)
        with self.lock:
            if key in self.items:
                return self.items[key]
        if image is None:
            image = archive.read_image(scan.folder, sample.image)
        white = white_point(luminance(image))
        with self.lock:
            self.items[key] = white
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return white

    def shared(self, archive: Archive, scan: Scan) -> float:
        return max((self.of(archive, scan, s) for s in scan.samples), default=1.0)


class CylinderCache:
    """The last few cylinders, keyed by archive, scan, samples stored and width: a live scan's preview is rebuilt
    only when a sample arrives (the archive: scan ids are an archive's own)."""

    def __init__(self, size: int = 8) -> None:
        self.items: OrderedDict[tuple[str, int, int, int], Image] = OrderedDict()
        self.size, self.lock = size, Lock()

    def get(self, archive: Archive, scan: Scan, width: int) -> Image:
        key = (archive.url, scan.id, len(scan.samples), width)
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        path = scan_path(scan)
        if path is None:
            raise NotPossible(f"scan {scan.id} is not on an in-plane path; it has no cylinder preview")
        if not scan.samples:
            raise NotPossible(f"scan {scan.id} has no samples yet")
        images: dict[float, Image] = {}
        for s in scan.samples:
            t = position(path, s)
            if t is not None:
                images[t] = archive.read_image(scan.folder, s.image)
        cylinder = render_cylinder(path, images, width)
        with self.lock:
            self.items[key] = cylinder
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return cylinder


class SphereCache:
    """A hemisphere scan's sphere previews, bounded per request and in all. The samples' images are kept per
    scan at the preview's texture size, stacked once and shared by every request (each image read once, a live
    scan's new ones as they arrive; the few most recent scans); the last renders are keyed by samples stored,
    light and rendered size. A render is at most `RENDER_MAX` px across (a larger size is that render
    enlarged: the texture has `TEXTURE` texels). The server keeps it in its work process (`sphere_file`), which
    also bounds how many are asked for at once."""

    TEXTURE = 128  # the texture the preview samples: the sphere shows each texel about once at 128 px
    RENDER_MAX = 256  # px across rendered; beyond, the work grows as size squared and shows nothing more
    SCANS = 2
    SCAN_LOCKS = 16

    def __init__(self) -> None:
        self.images: OrderedDict[tuple[str, int], dict[int, Image]] = OrderedDict()  # (archive, scan) -> order -> image
        # what renders are made from, per (archive, scan, samples stored[, method]): the interpolator over the
        # stacked images, a reconstruction of them
        self.interpolators: OrderedDict[tuple[str, int, int], BTFInterpolator] = OrderedDict()
        self.reconstructions: OrderedDict[tuple[str, int, int, str], Reconstruction] = OrderedDict()
        self.renders: OrderedDict[tuple[str, int, int, float, float, int, str], Image] = OrderedDict()
        self.lock = Lock()
        # one reader of a scan's images at a time: a fixed set of locks, a scan's chosen by its key's hash (two
        # scans may share one and take turns; nothing to add or evict)
        self.scan_locks = [Lock() for _ in range(self.SCAN_LOCKS)]

    def get(
        self,
        archive: Archive,
        scan: Scan,
        light: tuple[float, float],
        size: int,
        method: str = "interpolation",
        cancelled: Callable[[], bool] | None = None,
    ) -> Image:
        """The sphere lit from `light`, `size` px across, from the samples stored so far, the pairs not measured
        made by the reconstructor `method` (what it builds kept for the other lights and sizes); `cancelled`:
        asked between images read, folds of auto's cross-validation and pixels rendered, True stops it
        (`RenderCancelled`)."""
        which = (archive.url, scan.id)  # scan ids are an archive's own
        rendered = min(size, self.RENDER_MAX)
        key = (*which, len(scan.samples), *light, rendered, method)
        with self.lock:
            if key in self.renders:
                self.renders.move_to_end(key)
                return enlarge(self.renders[key], size)
        plan = scan_plan(scan)
        if not isinstance(plan, HemispherePlan):
            raise NotPossible(f"scan {scan.id} is not a hemisphere scan; it has no sphere preview")
        if not scan.samples:
            raise NotPossible(f"scan {scan.id} has no samples yet")
        if method not in METHODS:
            raise Invalid(f"method: {method!r} is not one of {', '.join(METHODS)}", "method")
        source = self._source(archive, scan, which, plan, method, cancelled)
        if isinstance(source, BTFInterpolator):
            sphere = render_sphere(source, light, rendered, cancelled=cancelled)
        else:
            sphere = render_from(source, light, rendered, cancelled=cancelled)
        with self.lock:
            self.renders[key] = sphere
            while len(self.renders) > 16:
                self.renders.popitem(last=False)
        return enlarge(sphere, size)

    def _source(
        self,
        archive: Archive,
        scan: Scan,
        which: tuple[str, int],
        plan: HemispherePlan,
        method: str,
        cancelled: Callable[[], bool] | None,
    ) -> BTFInterpolator | Reconstruction:
        """What the spheres of this scan's samples are rendered from: the interpolator over their stacked images,
        or the reconstruction `method` makes of them; built by one request, the others wait for it and share it."""
        samples = sorted(scan.samples, key=lambda s: s.order)
        kept: OrderedDict[Any, Any] = self.interpolators if method == "interpolation" else self.reconstructions
        key: tuple[Any, ...] = (*which, len(samples)) if method == "interpolation" else (*which, len(samples), method)
        with self.scan_locks[hash(which) % self.SCAN_LOCKS]:
            with self.lock:
                if key in kept:
                    kept.move_to_end(key)
                    return cast(BTFInterpolator | Reconstruction, kept[key])
                known = dict(self.images.get(which, {}))
            for s in samples:
                if cancelled is not None and cancelled():
                    raise RenderCancelled("the render was cancelled")
                if s.order not in known:
                    image = archive.read_image(scan.folder, s.image)
                    known[s.order] = block_mean(image, max(1, min(image.shape[:2]) // self.TEXTURE))
            source: BTFInterpolator | Reconstruction
            if method == "interpolation":
                source = BTFInterpolator([s.directions() for s in samples], [known[s.order] for s in samples])
            else:
                source = self._reconstruction(plan, samples, known, method, cancelled)
            with self.lock:
                self.images[which] = known
                self.images.move_to_end(which)
                while len(self.images) > self.SCANS:
                    self.images.popitem(last=False)
                kept[key] = source
                while len(kept) > self.SCANS:
                    kept.popitem(last=False)
            return source

    @staticmethod
    def _reconstruction(
        plan: HemispherePlan,
        samples: list[Sample],
        known: dict[int, Image],
        method: str,
        cancelled: Callable[[], bool] | None,
    ) -> Reconstruction:
        try:
            positions = [int(plan.t_of(*s.directions())) for s in samples]
            rec = reconstruct(method, plan, positions, np.stack([known[s.order] for s in samples]), cancelled)
            render_from(rec, (0.0, 0.0), 16)  # the fit, and auto's choice, here: errors are the request's
        except ReconstructionCancelled:
            raise RenderCancelled("the render was cancelled") from None
        except PriorError as e:
            raise Invalid(f"method: {e}", "method") from None
        except (ValueError, ReconstructionError) as e:
            raise NotPossible(f"the scan's samples cannot be reconstructed by {method}: {e}") from None
        return rec


def sphere_file(archive: Archive, scan: Scan, light: tuple[float, float], size: int, method: str, kind: str) -> bytes:
    """In the work process (`Offload`): the sphere as PNG (tone-mapped) or OpenEXR bytes, from that process's
    own `SphereCache`; a client that left stops the render (`offload.Cancelled`)."""
    spheres = offload.kept("spheres", SphereCache)
    try:
        image = spheres.get(archive, scan, light, size, method, offload.cancelled)
    except RenderCancelled:
        raise offload.Cancelled("the client left") from None
    return png(image) if kind == "png" else exr_bytes(image)


def enlarge(image: Image, size: int) -> Image:
    """`image` (square) at `size` px across, each channel resampled bilinearly; itself if it is that size."""
    if image.shape[0] == size:
        return image
    channels = [
        np.asarray(
            PILImage.fromarray(np.ascontiguousarray(image[..., c])).resize((size, size), PILImage.Resampling.BILINEAR)
        )
        for c in range(image.shape[2])
    ]
    return np.stack(channels, axis=-1).astype(np.float32)


class FileCache:
    """Files made before (a sphere preview's PNG), keyed by what made them, at most `max_bytes` in all: a preview
    asked for again is sent without the work process."""

    def __init__(self, max_bytes: int = 32 << 20) -> None:
        self.items: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
        self.max_bytes, self.bytes, self.lock = max_bytes, 0, Lock()

    def get(self, key: tuple[Any, ...]) -> bytes | None:
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
            return None

    def put(self, key: tuple[Any, ...], data: bytes) -> None:
        with self.lock:
            if key in self.items or len(data) > self.max_bytes:
                return
            self.items[key] = data
            self.bytes += len(data)
            while self.bytes > self.max_bytes:
                _, gone = self.items.popitem(last=False)
                self.bytes -= len(gone)


@dataclass(frozen=True)
class Previews:
    """The caches one server keeps (the spheres' renders are its work process's: `sphere_file`)."""

    whites: WhiteCache = field(default_factory=WhiteCache)
    cylinders: CylinderCache = field(default_factory=CylinderCache)
    sphere_files: FileCache = field(default_factory=FileCache)


@dataclass(frozen=True)
class Score:
    """How well a scan's samples stand in for a dense scan, on its cylinder."""

    samples: int
    ssim: float
    flip: float | None


def cylinder_score(archive: Archive, cylinders: CylinderCache, scan: Scan, dense: Scan) -> Score:
    """The cylinder interpolated from `scan`'s samples against `dense`'s own (SSIM, and FLIP where it is
    installed), over the dense scan's path. In-plane scans only; `NotPossible` says why not."""
    ref_path = scan_path(dense)
    if ref_path is None or scan_path(scan) is None:
        raise NotPossible("scores compare in-plane scans (the cylinder); a hemisphere's sphere score is its evaluation")
    if len(dense.samples) != ref_path.grid.size:
        raise NotPossible(
            f"scan {dense.id} is not dense: {len(dense.samples)} of its path's {ref_path.grid.size} points"
        )
    if not scan.samples:
        raise NotPossible(f"scan {scan.id} has no samples yet")
    images: dict[float, Image] = {}
    for s in scan.samples:
        t = position(ref_path, s)
        if t is None:
            light, view = s.directions()
            where = f"light {light.theta:g}/{light.phi:g} deg, view {view.theta:g}/{view.phi:g} deg"
            raise NotPossible(f"sample {s.order} of scan {scan.id} ({where}) is not on scan {dense.id}'s path")
        images[t] = archive.read_image(scan.folder, s.image)
    # the dense scan's own cylinder is the one its page shows: cached, so scoring A and B reads it once
    first = archive.read_image(dense.folder, dense.samples[0].image)
    shapes = {im.shape for im in (*images.values(), first)}
    if len(shapes) != 1:
        raise NotPossible(f"the two scans' images differ in size: {sorted(shapes)}")
    ours, theirs = render_cylinder(ref_path, images), cylinders.get(archive, dense, DEFAULT_WIDTH)
    return Score(len(images), ssim(theirs, ours), flip(theirs, ours))
