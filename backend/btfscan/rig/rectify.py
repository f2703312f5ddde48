"""Per-sample processing of a real camera's frames into a texture-space image of reflectance.

Contract: `process(frames, axes, calibration, kinematics)` takes the raw Bayer frames of one sample (one per
exposure) and the stage position they were taken at, and returns a `Rectified`: the (N, N, 3) image on the
sample's texel grid in reflectance factor (a white diffuser lit as the sample reads 1), how it was registered
(by markers or by the pose alone), the residual of that registration in texels and the markers found.
`RegistrationFailed` says why a sample could not be placed on the grid.

Steps: dark frame out of every frame (the light and saturation checked on them); HDR merge of the raw
mosaic; flat field; demosaic; registration (the homography the calibrated camera pose predicts for the
stage's position, refined by the plate's markers found at sub-pixel accuracy); an anti-aliased warp to the
texel grid; the colour matrix; the white reference (checked before it is used).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from btfscan.imaging import Image
from btfscan.rig.camera import RawFrame, merge_hdr
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.optics import MARKER_DICT, Lens, Plate, Pose, plate_to_camera

MIN_MARKERS = 3  # to refine the pose by markers
MARKERS_NEEDED_UP_TO = 60.0  # deg of view: below it, finding fewer is a failure (beyond, the pose alone places it)
MAX_RESIDUAL_PX = 2.0  # camera pixels rms of the markers' corners after refinement: about 0.3 px face on, up to
# 1.5 px edge-on at theta 75 (sub-pixel refinement of a sharply foreshortened corner is biased, and the bias
# mostly cancels in the pose); a wrong detection is far beyond it (in texels it grows at grazing angles,
# where one pixel spans several texels)
OUTLIER_PX = 1.0  # a marker's corners this far off (rms) from the pose the others agree on are not used
MAX_SHIFT = 12.0  # texels: how far the markers may move the plate from where the pose puts it
MAX_MARKER_GAP = 180.0  # deg round the sample with no marker found: wider, they are on one side (the pose places it)
MAX_SUPERSAMPLE = 4  # samples per texel along each axis where texels are smaller than camera pixels
MIN_WHITE_COVERAGE = 0.9  # of the white reference's inner part in view
MAX_WHITE_SPREAD = 0.15  # its 95th percentile at most this much above its 5th (clean: see camera-mode.md)
DARK_FRACTION = 0.05  # of the sensor's range the plate's paper must reach at the longest exposure


class RegistrationFailed(RuntimeError):
    """A sample could not be placed on the texel grid; says why."""


class CalibrationMismatch(RuntimeError):
    """Frames the calibration does not cover (an exposure with no dark frame, say): measuring again will not help."""


@dataclass
class Calibration:
    """What processing needs of a rig's calibration."""

    lens: Lens
    camera: Pose  # world -> camera
    mount: Pose  # where the plate sits on the stage (sample frame)
    dark: dict[float, NDArray[np.float32]]  # mean dark counts per exposure (s), (h, w)
    flat: NDArray[np.float32]  # relative gain per pixel (vignetting, PRNU), 1 at the centre
    colour: NDArray[np.float64]  # 3 x 3: camera RGB -> Rec. 709 (fitted on the chart)
    plate: Plate
    _excess: dict[tuple[int, int], tuple[NDArray[np.uint16], NDArray[np.uint16]]] = field(
        default_factory=dict, repr=False
    )

    def dark_for(self, exposure: float) -> NDArray[np.float32]:
        return dark_at(self.dark, exposure)

    def excess(self, exposure: float, black: int) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
        """The dark frame's whole counts above and below the black level (worked out once per exposure)."""
        key = (round(exposure * 1e9), black)
        if key not in self._excess:
            self._excess[key] = dark_excess(self.dark_for(exposure), black)
        return self._excess[key]


def dark_at(dark: dict[float, NDArray[np.float32]], exposure: float) -> NDArray[np.float32]:
    """The dark frame taken at `exposure` (seconds)."""
    for e, d in dark.items():
        if math.isclose(e, exposure, rel_tol=1e-6):
            return d
    have = ", ".join(f"{e * 1000:g}" for e in sorted(dark))
    raise CalibrationMismatch(
        f"no dark frame for the exposure {exposure * 1000:g} ms (calibrated: {have} ms): calibrate dark again"
    )


@dataclass(frozen=True)
class Rectified:
    image: Image
    method: str  # "markers" or "pose"
    residual: float  # texels rms: the registration's standard error over the sample (0 placed by the pose alone)
    markers: int
    pose: Pose  # plate -> camera used for the warp
    white: tuple[float, float, float]  # the white reference as measured (colour-corrected, before scaling)
    clipped: float = 0.0  # the fraction of texels saturated even at the shortest exposure (their value is a floor)
    mount_seen: Pose | None = None  # where the markers put the plate on the stage (registered by markers)


def dark_excess(dark: NDArray[np.float32], black: int) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
    """A dark frame's whole counts above and below the black level."""
    e = np.round(dark - np.float32(black))
    return np.clip(e, 0, None).astype(np.uint16), np.clip(-e, 0, None).astype(np.uint16)


def subtract_dark(frame: RawFrame, excess: tuple[NDArray[np.uint16], NDArray[np.uint16]]) -> RawFrame:
    """The frame with each pixel's dark signal above the black level taken out (saturated pixels kept)."""
    above, below = excess
    counts = frame.counts
    out = cv2.add(cv2.subtract(counts, above), below)  # uint16 arithmetic saturates instead of wrapping
    np.copyto(out, np.uint16(frame.white), where=counts >= frame.white)
    np.minimum(out, np.uint16(frame.white), out=out)
    return RawFrame(np.asarray(out, np.uint16), frame.exposure, frame.black, frame.white, frame.counts_per_unit)


_K_RB = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 4
_K_G = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], np.float32) / 4


def bayer_channels(shape: tuple[int, int]) -> NDArray[np.intp]:
    """The colour channel (0 R, 1 G, 2 B) of every pixel of an RGGB mosaic."""
    y, x = np.indices(shape)
    return np.asarray(np.where((y % 2 == 0) & (x % 2 == 0), 0, np.where((y % 2 == 1) & (x % 2 == 1), 2, 1)))


@cache
def _masks(shape: tuple[int, int]) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    channel = bayer_channels(shape)
    r, g, b = ((channel == k).astype(np.float32) for k in range(3))
    return r, g, b


def demosaic_bilinear(mosaic: NDArray[np.float32]) -> Image:
    """Bilinear demosaic of a floating-point RGGB mosaic (the baseline `bench/camera.py` measures against)."""
    r, g, b = _masks(mosaic.shape[:2])
    planes = [
        cv2.filter2D(mosaic * m, -1, k, borderType=cv2.BORDER_REFLECT) for m, k in ((r, _K_RB), (g, _K_G), (b, _K_RB))
    ]
    return np.asarray(np.stack(planes, axis=-1), dtype=np.float32)


# Malvar, He and Cutler (2004): bilinear interpolation corrected by the Laplacian of the channel that is there
_M_G = (
    np.array([[0, 0, -1, 0, 0], [0, 0, 2, 0, 0], [-1, 2, 4, 2, -1], [0, 0, 2, 0, 0], [0, 0, -1, 0, 0]], np.float32) / 8
)
_M_ROW = (
    np.array(
        [[0, 0, 0.5, 0, 0], [0, -1, 0, -1, 0], [-1, 4, 5, 4, -1], [0, -1, 0, -1, 0], [0, 0, 0.5, 0, 0]], np.float32
    )
    / 8
)
_M_COL = np.ascontiguousarray(_M_ROW.T)
_M_DIAG = (
    np.array(
        [[0, 0, -1.5, 0, 0], [0, 2, 0, 2, 0], [-1.5, 0, 6, 0, -1.5], [0, 2, 0, 2, 0], [0, 0, -1.5, 0, 0]], np.float32
    )
    / 8
)


def demosaic(mosaic: NDArray[np.float32]) -> Image:
    """Demosaic of a floating-point RGGB mosaic by Malvar-He-Cutler's gradient-corrected linear filters
    (OpenCV's Bayer conversions take integers only, and an HDR mosaic does not fit 16 bits with its range)."""
    m = np.asarray(mosaic, np.float32)
    g_at, row, col, diag = (
        cv2.filter2D(m, -1, k, borderType=cv2.BORDER_REFLECT_101) for k in (_M_G, _M_ROW, _M_COL, _M_DIAG)
    )
    out = np.empty((*m.shape, 3), np.float32)
    r, g, b = out[..., 0], out[..., 1], out[..., 2]
    g[...] = g_at
    g[0::2, 1::2], g[1::2, 0::2] = m[0::2, 1::2], m[1::2, 0::2]
    r[0::2, 0::2], r[0::2, 1::2], r[1::2, 0::2], r[1::2, 1::2] = (
        m[0::2, 0::2],
        row[0::2, 1::2],
        col[1::2, 0::2],
        diag[1::2, 1::2],
    )
    b[1::2, 1::2], b[1::2, 0::2], b[0::2, 1::2], b[0::2, 0::2] = (
        m[1::2, 1::2],
        row[1::2, 0::2],
        col[0::2, 1::2],
        diag[0::2, 0::2],
    )
    return np.maximum(out, 0, out=out)


Box = tuple[int, int, int, int]  # x0, y0, x1, y1 of a part of the frame (even x0 and y0 keep the RGGB phase)


def dark_subtracted(frames: Sequence[RawFrame], calibration: Calibration, box: Box | None = None) -> list[RawFrame]:
    """The part `box` of each frame, its dark signal taken out (saturated pixels kept)."""
    x0, y0, x1, y1 = box or (0, 0, frames[0].counts.shape[1], frames[0].counts.shape[0])
    corrected = []
    for f in frames:
        above, below = calibration.excess(f.exposure, f.black)
        part = RawFrame(f.counts[y0:y1, x0:x1], f.exposure, f.black, f.white, f.counts_per_unit)
        corrected.append(subtract_dark(part, (above[y0:y1, x0:x1], below[y0:y1, x0:x1])))
    return corrected


def radiance_mosaic(corrected: Sequence[RawFrame], calibration: Calibration, box: Box | None = None) -> Image:
    """The HDR-merged and flat-fielded raw mosaic of the dark-subtracted frames (`dark_subtracted`, of the part
    `box` of the frames)."""
    x0, y0, x1, y1 = box or (0, 0, corrected[0].counts.shape[1], corrected[0].counts.shape[0])
    return np.asarray(merge_hdr(corrected) / calibration.flat[y0:y1, x0:x1], dtype=np.float32)


def plate_box(lens: Lens, pose: Pose, plate: Plate, margin: int = 64) -> Box | None:
    """The part of the frame where `pose` puts the plate, `margin` pixels wider; None if it is out of view."""
    half = plate.side_texels * plate.pitch / 2
    u, v = np.array([-half, half, half, -half]), np.array([-half, -half, half, half])
    outline = project(lens, pose, u, v)
    x0, y0 = (np.floor(outline.min(axis=0)) - margin).astype(int)
    x1, y1 = (np.ceil(outline.max(axis=0)) + margin).astype(int)
    x0, y0 = max(int(x0), 0) // 2 * 2, max(int(y0), 0) // 2 * 2
    x1, y1 = min(int(x1), lens.width), min(int(y1), lens.height)
    return (x0, y0, x1, y1) if x1 - x0 >= 32 and y1 - y0 >= 32 else None


def to_detect(gray: NDArray[np.float32], among: NDArray[np.bool_] | None = None) -> NDArray[np.uint8]:
    """An 8-bit image for the marker detector (gamma 2.2, white at P90 of the pixels `among`, all by default:
    the plate's print, whose paper is most of it, so that a highlight on the sample or glare on a part of the
    print does not leave the markers in the dark)."""
    values = gray[among] if among is not None and among.any() else gray
    white = float(np.percentile(values, 90)) or 1.0
    return np.asarray(np.round(np.clip(gray / white, 0, 1) ** (1 / 2.2) * 255), dtype=np.uint8)


@cache
def marker_detector() -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 4
    params.cornerRefinementMinAccuracy = 0.01
    params.cornerRefinementMaxIterations = 50
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(MARKER_DICT), params)


def project(lens: Lens, pose: Pose, u: NDArray[np.floating], v: NDArray[np.floating]) -> NDArray[np.float64]:
    """Pixels of plate points (u, v), shape (..., 2): OpenCV's projection (a homography to the ideal image,
    then the distortion), in numpy so a whole texel grid costs milliseconds."""
    r, t = pose.rotation, np.asarray(pose.tvec)
    to_image = np.column_stack([r[:, 0], r[:, 1], t])
    uv = np.stack([np.ravel(u), np.ravel(v)], axis=1).astype(np.float64).reshape(-1, 1, 2)
    x, y = cv2.perspectiveTransform(uv, to_image).reshape(-1, 2).T
    k1, k2, p1, p2, k3 = lens.dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    px = np.stack([lens.fx * xd + lens.cx, lens.fy * yd + lens.cy], axis=1)
    return np.asarray(px.reshape(*np.shape(u), 2), dtype=np.float64)


def texel_scale(lens: Lens, pose: Pose, plate: Plate) -> NDArray[np.float64]:
    """The 2 x 2 Jacobian of camera pixels by texels at the sample's centre (columns: along u, along v)."""
    p = plate.pitch
    px = project(lens, pose, np.array([0.0, p, 0.0]), np.array([0.0, 0.0, p]))
    return np.column_stack([px[1] - px[0], px[2] - px[0]])


def find_markers(
    rgb: Image, lens: Lens, predicted: Pose, plate: Plate
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """The plate markers found near where `predicted` puts them: (object points (k, 3), pixels (k, 2), count)."""
    box = plate_box(lens, predicted, plate, margin=40)
    if box is None:
        return match_markers(None, None, plate)
    x0, y0, x1, y1 = box
    half = plate.sample_mm / 2 + plate.gap_texels * plate.pitch / 2  # the sample and half the gap round it
    sample = project(lens, predicted, np.array([-half, half, half, -half]), np.array([-half, -half, half, half]))
    printed = np.ones((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(printed, np.round(sample - [x0, y0]).astype(np.int32), 0)
    crop = to_detect(rgb[y0:y1, x0:x1, 1], printed.astype(bool))
    corners, ids, _ = marker_detector().detectMarkers(crop)
    expected = {m.id: project(lens, predicted, m.corners[:, 0], m.corners[:, 1]) for m in plate.markers}
    return match_markers(corners, ids, plate, (x0, y0), expected)


def match_markers(
    corners: Any,
    ids: Any,
    plate: Plate,
    offset: tuple[int, int] = (0, 0),
    expected: dict[int, NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """The detector's markers that are the plate's (and, given where each is `expected`, near it): their
    corners' plate points (k, 3), pixels (k, 2) in the whole frame (`offset` of the part detected in), count."""
    if ids is None:
        return np.zeros((0, 3)), np.zeros((0, 2)), 0
    known = {m.id: m for m in plate.markers}
    objects, pixels = [], []
    for c, i in zip(corners, ids.ravel(), strict=True):
        marker = known.get(int(i))
        if marker is None:
            continue
        seen = c.reshape(4, 2).astype(np.float64) + np.array(offset)
        if expected is not None and np.abs(seen - expected[marker.id]).max() > 60:  # a false detection
            continue
        objects.append(np.column_stack([marker.corners, np.zeros(4)]))
        pixels.append(seen)
    if not objects:
        return np.zeros((0, 3)), np.zeros((0, 2)), 0
    return np.concatenate(objects), np.concatenate(pixels), len(objects)


def register(
    rgb: Image,
    axes: Axes,
    calibration: Calibration,
    kinematics: Kinematics,
    seen_by: Lens | None = None,
    mount: Pose | None = None,
) -> tuple[Pose, str, float, int]:
    """(plate -> camera pose, method, residual in texels, markers found) for a demosaiced frame (or the part of
    one that `seen_by`, the calibrated lens cropped to it, sees); the pose predicted with `mount` (where the
    plate sits on the stage) if given, else the calibration's."""
    cal, plate = calibration, calibration.plate
    lens: Lens = seen_by if seen_by is not None else cal.lens
    predicted = plate_to_camera(kinematics, cal.camera, axes, mount or cal.mount)
    objects, pixels, found = find_markers(rgb, lens, predicted, plate)
    _, view = kinematics.forward(axes)
    if found < MIN_MARKERS:
        if view.theta <= MARKERS_NEEDED_UP_TO:
            raise RegistrationFailed(
                f"{found} of the plate's markers found at view theta {view.theta:.1f} deg (at least {MIN_MARKERS} "
                f"are needed up to {MARKERS_NEEDED_UP_TO:g} deg): is the plate mounted, lit and in focus?"
            )
        return predicted, "pose", 0.0, found
    refined = _solve(objects, pixels, lens, predicted)
    off = project(lens, refined, objects[:, 0], objects[:, 1]) - pixels
    # a marker seen badly (at the frame's edge, edge-on at grazing views) is left out once, and the pose solved
    # again from the others
    per_marker = np.sqrt((off**2).sum(axis=1).reshape(-1, 4).mean(axis=1))
    keep = per_marker <= max(3 * float(np.median(per_marker)), OUTLIER_PX)
    if not keep.all() and keep.sum() >= MIN_MARKERS:
        objects, pixels = objects.reshape(-1, 4, 3)[keep].reshape(-1, 3), pixels.reshape(-1, 4, 2)[keep].reshape(-1, 2)
        refined = _solve(objects, pixels, lens, refined)
        off = project(lens, refined, objects[:, 0], objects[:, 1]) - pixels
    residual_px = float(np.sqrt(np.mean(np.sum(off**2, axis=1))))
    if residual_px > MAX_RESIDUAL_PX:
        raise RegistrationFailed(
            f"the {found} markers found do not agree on the plate's pose ({residual_px:.2f} px rms, more than "
            f"{MAX_RESIDUAL_PX:g})"
        )
    shift = _shift(lens, predicted, refined, plate)
    if shift > MAX_SHIFT:
        raise RegistrationFailed(
            f"the markers put the plate {shift:.1f} texels from where the stage position and the rig calibration "
            f"put it (more than {MAX_SHIFT:g}): has the plate moved on the stage, or is the calibration stale?"
        )
    gap = widest_gap(objects)
    if gap > MAX_MARKER_GAP:  # markers on one side only (a clamp, a shadow band): they tilt the plate unseen
        return predicted, "pose", 0.0, found
    return refined, "markers", pose_error(objects, off, lens, refined, plate), found


def widest_gap(objects: NDArray[np.float64]) -> float:
    """The widest angle (deg) round the sample's centre with no marker found in it (markers' centres, from the
    corners' plate points `objects`, 4 per marker): 360 for one marker, about 90 for all round the frame."""
    centres = objects[:, :2].reshape(-1, 4, 2).mean(axis=1)
    angles = np.sort(np.degrees(np.arctan2(centres[:, 1], centres[:, 0])) % 360.0)
    gaps = np.diff(np.concatenate([angles, angles[:1] + 360.0]))
    return float(gaps.max())


def pose_error(objects: NDArray[np.float64], off: NDArray[np.float64], lens: Lens, pose: Pose, plate: Plate) -> float:
    """The registration's standard error over the sample, in texels rms: the corners' scatter about the fitted
    pose (their residuals, 6 parameters fitted) carried through the fit (the Jacobian of the corners' pixels by
    the pose) to where the sample's texels land. Markers on one side, or few of them, leave the far side
    poorly placed, and this says so; the corners' own residual says only how well they fit."""
    sigma2 = float((off**2).sum()) / max(2 * len(objects) - 6, 1)  # per pixel coordinate

    def by_pose(points: NDArray[np.float64]) -> NDArray[np.float64]:
        """d(pixels)/d(rvec, tvec), (n, 2, 6): OpenCV's own derivatives of the projection."""
        _, jac = cv2.projectPoints(points, np.asarray(pose.rvec), np.asarray(pose.tvec), lens.matrix, lens.coefficients)
        return np.asarray(jac[:, :6], dtype=np.float64).reshape(-1, 2, 6)

    half = plate.sample_mm / 2
    su, sv = (g.ravel() for g in np.meshgrid(np.linspace(-half, half, 5), np.linspace(-half, half, 5)))
    corners = by_pose(objects).reshape(-1, 6)
    covariance = sigma2 * np.linalg.pinv(corners.T @ corners)
    at = np.einsum(
        "ab,pbk->pak", np.linalg.inv(texel_scale(lens, pose, plate)), by_pose(np.column_stack([su, sv, 0 * su]))
    )
    return float(np.sqrt(np.einsum("pak,kl,pal->p", at, covariance, at).mean()))


def _solve(objects: NDArray[np.float64], pixels: NDArray[np.float64], lens: Lens, start: Pose) -> Pose:
    ok, rvec, tvec = cv2.solvePnP(
        objects.reshape(-1, 1, 3),
        pixels.reshape(-1, 1, 2),
        lens.matrix,
        lens.coefficients,
        np.asarray(start.rvec).reshape(3, 1).copy(),
        np.asarray(start.tvec).reshape(3, 1).copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise RegistrationFailed(f"the pose could not be solved from {len(objects) // 4} markers")
    return Pose.of(np.asarray(cv2.Rodrigues(rvec)[0], np.float64), np.asarray(tvec, np.float64))


def _shift(lens: Lens, a: Pose, b: Pose, plate: Plate) -> float:
    """Largest distance in texels between where two poses put the sample's corners."""
    half = plate.sample_mm / 2
    u, v = np.array([-half, half, half, -half]), np.array([-half, -half, half, half])
    jac_inv = np.linalg.inv(texel_scale(lens, a, plate))
    d = (project(lens, a, u, v) - project(lens, b, u, v)) @ jac_inv.T
    return float(np.sqrt((d**2).sum(axis=1)).max())


def warp(rgb: Image, lens: Lens, pose: Pose, plate: Plate, size: int | None = None) -> Image:
    """The sample's texel grid (size x size) sampled from the camera image, anti-aliased to the camera's
    sampling: where a texel covers a camera pixel or more, one bilinear sample at its centre (the pixels have
    integrated the scene already; averaging over the texel would mix in its neighbours through the edge
    pixels); where it covers less (grazing views), the mean of k x k samples over it, k = 1 / the pixels per
    texel along the sample's most foreshortened direction, rounded up (at most 4)."""
    n = size or plate.texels
    jac = texel_scale(lens, pose, plate) * (plate.texels / n)  # camera pixels per texel of this grid
    k = int(np.clip(np.ceil(1.0 / max(float(np.linalg.svd(jac, compute_uv=False).min()), 1e-6)), 1, MAX_SUPERSAMPLE))
    u, v = plate.texel_uv(n, k)
    px = project(lens, pose, u, v).astype(np.float32)
    fine = cv2.remap(rgb, px[..., 0], px[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if k == 1:
        return np.asarray(fine, dtype=np.float32)
    return np.asarray(cv2.resize(fine, (n, n), interpolation=cv2.INTER_AREA), dtype=np.float32)


def white_reference(
    rgb: Image, lens: Lens, pose: Pose, plate: Plate, clipped: NDArray[np.float32] | None = None
) -> NDArray[np.float64]:
    """Mean camera RGB over the inner part of the white reference, once it is checked: in view
    (`MIN_WHITE_COVERAGE`), not saturated at the shortest exposure (`clipped`: 1 where it is), and uniform
    (`MAX_WHITE_SPREAD`): glare on it, a glare band or a shadow across it would set every texel's scale
    wrongly without a word."""
    u0, u1, v0, v1 = plate.white_box()
    u, v = np.meshgrid(np.linspace(u0, u1, 12), np.linspace(v0, v1, 12))
    px = project(lens, pose, u, v).astype(np.float32)
    h, w = rgb.shape[:2]
    inside = (px[..., 0] >= 0) & (px[..., 0] <= w - 1) & (px[..., 1] >= 0) & (px[..., 1] <= h - 1)
    if inside.mean() < MIN_WHITE_COVERAGE:
        raise RegistrationFailed(
            f"the white reference is {1 - inside.mean():.0%} out of the camera's view (at most "
            f"{1 - MIN_WHITE_COVERAGE:.0%} may be)"
        )
    if clipped is not None:
        saturated = float(cv2.remap(clipped, px[..., 0], px[..., 1], cv2.INTER_LINEAR)[inside].max())
        if saturated > 0:
            raise RegistrationFailed(
                "the white reference is saturated even at the shortest exposure: glare on it? (the scale of "
                "every texel would be wrong)"
            )
    samples = cv2.remap(rgb, px[..., 0], px[..., 1], cv2.INTER_LINEAR)[inside]
    level = samples.mean(axis=1)
    low, high = np.percentile(level, [5, 95])
    if not high > 0 or high > (1 + MAX_WHITE_SPREAD) * max(float(low), 1e-30):
        raise RegistrationFailed(
            f"the white reference is not uniform: its brightest part reads {high / max(float(low), 1e-30):.2f} "
            f"times its darkest (at most {1 + MAX_WHITE_SPREAD:.2f}): a shadow or glare across it?"
        )
    return np.asarray(samples.mean(axis=0), dtype=np.float64)


def clipped_mosaic(corrected: Sequence[RawFrame], high: float = 0.92) -> NDArray[np.float32]:
    """1 where the shortest of the (dark-subtracted) frames is saturated (no exposure measured it), else 0."""
    f = min(corrected, key=lambda f: f.exposure)
    return np.asarray(f.counts >= f.black + high * (f.white - f.black), dtype=np.float32)


def check_light(corrected: Sequence[RawFrame]) -> None:
    """The longest of the (dark-subtracted: no hot pixels) frames must expose the plate (its white reference
    and paper are the brightest things on it): a frame far too dark is named as such, not as markers that were
    not found."""
    f = max(corrected, key=lambda f: f.exposure)
    # the 90th percentile: the plate's paper, whatever a specular highlight on the sample does (a frame 1000
    # times too dark still shows one at a quarter of the range); at least 26 % on clean frames at every pose tried
    reached = (float(np.percentile(f.counts, 90)) - f.black) / (f.white - f.black)
    if reached < DARK_FRACTION:
        raise RegistrationFailed(
            f"the frames are dark: at the longest exposure ({f.exposure * 1000:g} ms) the plate's paper reaches "
            f"{reached:.2%} of the sensor's range (at least {DARK_FRACTION:.0%} expected): is the light on and the "
            "lens uncovered?"
        )


def process(
    frames: Sequence[RawFrame],
    axes: Axes,
    calibration: Calibration,
    kinematics: Kinematics,
    size: int | None = None,
    mount: Pose | None = None,
) -> Rectified:
    """One sample's frames -> its texture-space image of reflectance factor. Only the part of the frames where
    the calibration puts the plate (with a margin) is processed. `mount`: where the plate sits on the stage, if
    known better than the calibration's (measured on the scan's earlier samples)."""
    cal = calibration
    box = plate_box(cal.lens, plate_to_camera(kinematics, cal.camera, axes, mount or cal.mount), cal.plate)
    if box is None:
        raise RegistrationFailed("the plate is out of the camera's view at this stage position")
    lens = cal.lens.cropped(box)
    corrected = dark_subtracted(frames, cal, box)
    rgb = demosaic(radiance_mosaic(corrected, cal, box))
    check_light(corrected)
    clipped = clipped_mosaic(corrected)
    pose, method, residual, found = register(rgb, axes, cal, kinematics, lens, mount)
    colour = cal.colour.astype(np.float32)
    image = warp(rgb, lens, pose, cal.plate, size) @ colour.T
    white = colour.astype(np.float64) @ white_reference(rgb, lens, pose, cal.plate, clipped)
    if not (white > 0).all():
        raise RegistrationFailed(f"the white reference reads {white.round(6).tolist()}: is the light on?")
    scale = (calibration.plate.white / white).astype(np.float32)
    out = np.asarray(np.clip(image * scale, 0, None), dtype=np.float32)
    lost = float((warp(clipped, lens, pose, cal.plate, size) > 0).mean()) if clipped.any() else 0.0
    rgb_white = (float(white[0]), float(white[1]), float(white[2]))
    seen = mount_of(kinematics, cal.camera, axes, pose) if method == "markers" else None
    return Rectified(out, method, residual, found, pose, rgb_white, lost, seen)


def mount_of(kinematics: Kinematics, camera: Pose, axes: Axes, plate_pose: Pose) -> Pose:
    """Where a plate seen at `plate_pose` (plate -> camera) sits on the stage: `plate_to_camera` undone."""
    stage = kinematics.orientation(axes)
    rotation = stage.T @ camera.rotation.T @ plate_pose.rotation
    translation = stage.T @ camera.rotation.T @ (np.asarray(plate_pose.tvec) - np.asarray(camera.tvec))
    return Pose.of(rotation, translation)


def median_mount(mounts: Sequence[Pose]) -> Pose:
    """The mounts' median, parameter by parameter (they differ by a move's repeatability: small rotations)."""
    rv = np.median(np.array([m.rvec for m in mounts]), axis=0)
    tv = np.median(np.array([m.tvec for m in mounts]), axis=0)
    return Pose((float(rv[0]), float(rv[1]), float(rv[2])), (float(tv[0]), float(tv[1]), float(tv[2])))


class Rectifier:
    """A rig's processor in camera mode: `process` with one calibration, on a texel grid of `size`. Within a scan
    (`begin`), where the markers put the plate on the stage is carried forward: a plate mounted a little off the
    calibrated place (1 mm: 6 texels of a 512 grid) is placed where the scan's earlier samples found it when
    the pose alone places a sample (grazing views, markers hidden), and each such sample says which mount it used."""

    def __init__(
        self,
        calibration: Calibration,
        kinematics: Kinematics,
        size: int | None = None,
        folder: Path | None = None,
        described: dict[str, Any] | None = None,
    ) -> None:
        self.calibration, self.kinematics = calibration, kinematics
        self.size = size or calibration.plate.texels
        self.folder, self.described = folder, described or {}
        self.mounts: list[Pose] = []  # where this scan's samples registered by markers put the plate
        self._lock = threading.Lock()  # samples are developed in threads

    def begin(self, registrations: Iterable[dict[str, Any] | None]) -> None:
        """A scan starts (or resumes, with its stored samples' registrations): what its samples measured."""
        seen = [r["mount_seen"] for r in registrations if r and isinstance(r.get("mount_seen"), dict)]
        with self._lock:
            self.mounts = [Pose.from_dict(m) for m in seen]

    def __call__(self, frames: Sequence[RawFrame], axes: Axes) -> tuple[Image, dict[str, Any]]:
        with self._lock:
            known = list(self.mounts)
        carried = median_mount(known) if known else None
        r = process(frames, axes, self.calibration, self.kinematics, self.size, carried)
        described: dict[str, Any] = {
            "method": r.method,
            "residual_texels": round(r.residual, 4),
            "markers": r.markers,
            "clipped": round(r.clipped, 4),
        }
        if r.mount_seen is not None:
            described["mount_seen"] = {k: [round(x, 6) for x in v] for k, v in r.mount_seen.to_dict().items()}
            with self._lock:
                self.mounts.append(r.mount_seen)
        n = len(known)
        described["mount"] = f"carried from {n} sample{'' if n == 1 else 's'}" if carried is not None else "calibrated"
        return r.image, described
