"""Calibration of a rig's camera, as a lab does it: dark frames, a flat field, the lens from a ChArUco board at
a set of stage poses, the camera's pose relative to the stage from the plate's markers at known stage
positions, and a colour matrix from a colour chart.

Contract: `calibrate(rig, steps, present, previous)` runs the steps asked for (any of `STEPS`, in that order;
what a step needs and was not asked for comes from `previous`) and returns a `Record`: the `Calibration`
processing uses, with when each part was made, its residuals and the images it used. `save` and `load`
keep records under `<archive>/calibration/<rig>/<UTC time>/`; `latest` finds a rig's newest.
`present(target)` puts a target in front of the camera: the virtual camera does it itself, a real rig asks
the operator.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from btfscan.imaging import Image
from btfscan.rig.camera import RawFrame, merge_hdr
from btfscan.rig.kinematics import Axes
from btfscan.rig.optics import Board, Chart, Lens, Plate, Pose, plate_to_camera
from btfscan.rig.rectify import (
    Calibration,
    dark_at,
    dark_excess,
    demosaic,
    marker_detector,
    match_markers,
    project,
    subtract_dark,
    to_detect,
)
from btfscan.rig.rig import Rig

STEPS = ("dark", "flat", "camera", "rig", "colour")
DARK_FRAMES = 4
LIGHT = -25.0  # the light arm during calibration captures (deg): the board and the plate are well lit

# stage poses (pan, tilt, roll) for the board: tilted several ways (to 55 deg) and turned, panned to 50 deg, so
# the lens is seen in depth (the board turns about the stage's centre: it never reaches the frame's edges)
CAMERA_POSES = (
    (0, 0, 0), (0, 0, 45), (30, 0, 0), (-30, 0, 90), (0, 30, 0), (0, 30, 135), (25, 25, 20), (-25, 25, 70),
    (40, 10, 160), (-40, 10, 200), (15, 40, 250), (-15, 40, 300), (0, 55, 0), (0, 55, 180), (30, 50, 90),
    (-30, 50, 270), (50, 0, 0), (-50, 0, 90), (50, 20, 200), (-50, 20, 300),
)  # fmt: skip
RIG_POSES = (
    (0, 0, 0),
    (30, 0, 0),
    (-30, 0, 45),
    (0, 30, 90),
    (20, 20, 180),
    (-20, 35, 270),
    (35, 15, 135),
    (-10, 45, 315),
)

Present = Callable[[str], Awaitable[None]]


class CalibrationError(RuntimeError):
    """A calibration step that could not be carried out; says which and why."""


@dataclass
class Record:
    """A rig's calibration as stored: what processing uses and how each part was obtained."""

    rig: str
    calibration: Calibration
    parts: dict[str, dict[str, Any]] = field(default_factory=dict)  # per step: made (ISO time), residuals, images
    images: dict[str, Image | NDArray[np.uint8]] = field(default_factory=dict)  # file name -> picture used

    def summary(self) -> str:
        lines = []
        for step in STEPS:
            p = self.parts.get(step)
            if p is None:
                lines.append(f"  {step:7s} not calibrated")
                continue
            lines.append(f"  {step:7s} {p['made']}  {p.get('summary', '')}")
        return "\n".join(lines)


def _now() -> str:
    return datetime.now(UTC).replace(microsecond=0).isoformat()


async def _capture(rig: Rig) -> list[RawFrame]:
    return [await rig.camera.capture(e) for e in rig.exposures]


def _mosaic(frames: Sequence[RawFrame], dark: dict[float, NDArray[np.float32]], flat: Any = None) -> Image:
    """Dark-subtracted, HDR-merged (and, given one, flat-fielded) raw mosaic, as processing makes it."""
    mosaic = merge_hdr([subtract_dark(f, dark_excess(dark_at(dark, f.exposure), f.black)) for f in frames])
    return np.asarray(mosaic if flat is None else mosaic / flat, np.float32)


def _merged_rgb(frames: Sequence[RawFrame], dark: dict[float, NDArray[np.float32]], flat: Any) -> Image:
    return demosaic(_mosaic(frames, dark, flat))


async def dark_frames(rig: Rig, present: Present) -> tuple[dict[float, NDArray[np.float32]], dict[str, Any]]:
    """Mean of DARK_FRAMES frames per exposure with no light reaching the sensor."""
    await present("dark")
    dark = {}
    for e in rig.exposures:
        frames = [(await rig.camera.capture(e)).counts.astype(np.float32) for _ in range(DARK_FRAMES)]
        dark[e] = np.asarray(np.mean(frames, axis=0, dtype=np.float32), dtype=np.float32)
    hot = int((dark[max(dark)] > np.median(dark[max(dark)]) + 30).sum())
    noise = float(np.std(dark[min(dark)]))
    return dark, {"summary": f"{len(dark)} exposures x {DARK_FRAMES} frames; {hot} hot pixels", "hot_pixels": hot,
                  "dark_rms_counts": noise}  # fmt: skip


async def flat_field(
    rig: Rig, present: Present, dark: dict[float, NDArray[np.float32]]
) -> tuple[NDArray[np.float32], dict[str, Any]]:
    """Relative gain per pixel from a uniformly lit diffuser, each Bayer channel 1 at the image's centre."""
    await present("flat")
    stacks = [await _capture(rig) for _ in range(DARK_FRAMES)]
    mosaic = np.mean([await asyncio.to_thread(_mosaic, s, dark) for s in stacks], axis=0)
    h, w = mosaic.shape
    flat = np.empty_like(mosaic, dtype=np.float32)
    for dy in (0, 1):
        for dx in (0, 1):
            plane = mosaic[dy::2, dx::2]
            centre = float(np.median(plane[h // 4 - 32 : h // 4 + 32, w // 4 - 32 : w // 4 + 32]))
            if not centre > 0:
                raise CalibrationError("flat field: the diffuser gave no light at the image's centre")
            flat[dy::2, dx::2] = plane / centre
    corner = float(np.median(flat[:64, :64]))
    return flat, {"summary": f"corner at {corner:.2f} of the centre", "corner": corner}


async def _move(rig: Rig, pan: float, tilt: float, roll: float) -> Axes:
    return await rig.move_to(Axes(pan=pan, tilt=tilt, roll=roll, light=LIGHT))


async def camera_lens(
    rig: Rig, present: Present, dark: Any, flat: Any, board: Board | None = None
) -> tuple[Lens, dict[str, Any], dict[str, NDArray[np.uint8]]]:
    """Intrinsics from the ChArUco board at CAMERA_POSES (OpenCV's calibrateCamera, k3 fixed at 0)."""
    board = board or Board()
    await present("board")
    detector = cv2.aruco.CharucoDetector(board.charuco)
    objects, pixels, images, used = [], [], {}, []
    size = None
    for k, (pan, tilt, roll) in enumerate(CAMERA_POSES):
        axes = await _move(rig, pan, tilt, roll)
        frames = await _capture(rig)
        gray, corners, ids = await asyncio.to_thread(_board_view, frames, dark, flat, detector)
        size = gray.shape[::-1]
        if ids is None or len(ids) < 12:
            continue
        obj, img = board.charuco.matchImagePoints(corners, ids)
        objects.append(obj.astype(np.float32))
        pixels.append(img.astype(np.float32))
        name = f"board-{k:02d}.png"
        images[name] = gray
        used.append({"image": name, "axes": axes.as_dict(), "corners": len(ids)})
    if len(objects) < 6 or size is None:
        raise CalibrationError(f"camera: the board was found in {len(objects)} of {len(CAMERA_POSES)} poses (6 needed)")
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    width, height = size

    def solve() -> tuple[float, Any, Any]:
        rms, k, dist, _, _ = cv2.calibrateCamera(
            objects, pixels, (width, height), None, None, flags=cv2.CALIB_FIX_K3, criteria=criteria
        )
        return float(rms), k, dist

    rms, m, dist = await asyncio.to_thread(solve)
    d = [float(x) for x in np.ravel(dist)[:5]]
    lens = Lens(float(m[0, 0]), float(m[1, 1]), float(m[0, 2]), float(m[1, 2]), (d[0], d[1], d[2], d[3], d[4]),
                width, height)  # fmt: skip
    centre = f"centre ({lens.cx:.1f}, {lens.cy:.1f})"
    summary = f"f {lens.fx:.1f} x {lens.fy:.1f} px, {centre}, {rms:.3f} px rms, {len(used)} views"
    return lens, {"summary": summary, "rms_px": float(rms), "views": used}, images


def _board_view(frames: Sequence[RawFrame], dark: Any, flat: Any, detector: Any) -> tuple[NDArray[np.uint8], Any, Any]:
    gray = to_detect(_merged_rgb(frames, dark, flat)[..., 1])
    corners, ids, _, _ = detector.detectBoard(gray)
    return gray, corners, ids


def _plate_view(
    frames: Sequence[RawFrame], dark: Any, flat: Any, plate: Plate
) -> tuple[NDArray[np.float64], NDArray[np.float64], int, NDArray[np.uint8]]:
    rgb = _merged_rgb(frames, dark, flat)
    return (*_plate_points(rgb, plate), to_detect(rgb[..., 1]))


def _plate_points(rgb: Image, plate: Plate) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """The plate's markers found anywhere in the frame (before the rig is calibrated there is no prediction)."""
    corners, ids, _ = marker_detector().detectMarkers(to_detect(rgb[..., 1]))
    return match_markers(corners, ids, plate)


def _pose_vector(p: Pose) -> NDArray[np.float64]:
    return np.array([*p.rvec, *p.tvec])


def _pose_of(x: NDArray[np.float64]) -> Pose:
    return Pose((float(x[0]), float(x[1]), float(x[2])), (float(x[3]), float(x[4]), float(x[5])))


async def rig_pose(
    rig: Rig, present: Present, lens: Lens, dark: Any, flat: Any, plate: Plate
) -> tuple[Pose, Pose, dict[str, Any], dict[str, NDArray[np.uint8]]]:
    """The camera's pose relative to the stage and the plate's mount on it, from the plate's markers at
    RIG_POSES: every marker corner of every view reprojected through one camera pose and one mount."""
    await present("sample")
    views: list[tuple[Axes, NDArray[np.float64], NDArray[np.float64]]] = []
    images, used = {}, []
    for k, (pan, tilt, roll) in enumerate(RIG_POSES):
        axes = await _move(rig, pan, tilt, roll)
        frames = await _capture(rig)
        objects, pixels, found, gray = await asyncio.to_thread(_plate_view, frames, dark, flat, plate)
        if found < 4:
            continue
        views.append((axes, objects, pixels))
        name = f"plate-{k:02d}.png"
        images[name] = gray
        used.append({"image": name, "axes": axes.as_dict(), "markers": found})
    if len(views) < 4:
        raise CalibrationError(
            f"rig: the plate's markers were found in {len(views)} of {len(RIG_POSES)} poses (4 needed)"
        )
    kin = rig.kinematics
    axes0, obj0, px0 = views[0]
    ok, rvec, tvec = cv2.solvePnP(obj0.reshape(-1, 1, 3), px0.reshape(-1, 1, 2), lens.matrix, lens.coefficients)
    if not ok:
        raise CalibrationError("rig: the plate's pose could not be solved in the first view")
    seen = cv2.Rodrigues(rvec)[0]
    start = Pose.of(
        np.asarray(seen, np.float64) @ kin.orientation(axes0).T, np.asarray(tvec, np.float64)
    )  # the mount taken as exact to begin with

    def residuals(x: NDArray[np.float64]) -> NDArray[np.float64]:
        camera, mount = _pose_of(x[:6]), _pose_of(x[6:])
        out = []
        for axes, obj, px in views:
            pose = plate_to_camera(kin, camera, axes, mount)
            out.append((project(lens, pose, obj[:, 0], obj[:, 1]) - px).ravel())
        return np.concatenate(out)

    start_x = np.concatenate([_pose_vector(start), np.zeros(6)])
    fit = await asyncio.to_thread(least_squares, residuals, start_x, x_scale="jac")
    camera, mount = _pose_of(fit.x[:6]), _pose_of(fit.x[6:])
    r = fit.fun.reshape(-1, 2)
    rms = float(np.sqrt((r**2).sum(axis=1).mean()))
    distance = float(np.linalg.norm(camera.rotation.T @ -np.asarray(camera.tvec)))
    summary = f"camera {distance:.1f} mm from the stage's centre, {rms:.3f} px rms over {len(views)} poses"
    return camera, mount, {"summary": summary, "rms_px": rms, "views": used}, images


async def colour_matrix(
    rig: Rig, present: Present, lens: Lens, camera: Pose, mount: Pose, dark: Any, flat: Any, chart: Chart | None = None
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """A 3 x 3 matrix taking camera RGB to the chart's Rec. 709 reflectances (least squares in numpy, up to the
    light's level, which the white reference sets per sample)."""
    chart = chart or Chart()
    await present("chart")
    axes = await _move(rig, 0, 0, 0)
    rgb = await asyncio.to_thread(_merged_rgb, await _capture(rig), dark, flat)
    pose = plate_to_camera(rig.kinematics, camera, axes, mount)
    seen = []
    for u, v in chart.patch_centres():
        du, dv = np.meshgrid(np.linspace(-0.3, 0.3, 7), np.linspace(-0.3, 0.3, 7))
        px = project(lens, pose, u + du * chart.patch_mm, v + dv * chart.patch_mm).astype(np.float32)
        seen.append(cv2.remap(rgb, px[..., 0], px[..., 1], cv2.INTER_LINEAR).reshape(-1, 3).mean(axis=0))
    cam = np.asarray(seen, dtype=np.float64)
    ref = np.asarray(chart.reflectances, dtype=np.float64)
    solution, *_ = np.linalg.lstsq(cam, ref, rcond=None)
    matrix = np.asarray(solution.T, dtype=np.float64)
    fitted = cam @ matrix.T
    err = float(np.sqrt(np.mean((fitted - ref) ** 2)))
    return matrix, {"summary": f"24 patches, {err:.4f} rms after the fit", "rms": err, "matrix": matrix.tolist()}


async def calibrate(rig: Rig, steps: Sequence[str], present: Present, previous: Record | None = None) -> Record:
    """Run `steps` (in STEPS' order); the parts not asked for are taken from `previous`."""
    unknown = sorted(set(steps) - set(STEPS))
    if unknown:
        raise CalibrationError(f"unknown calibration step {', '.join(unknown)}; the steps are {', '.join(STEPS)}")
    old = previous.calibration if previous is not None else None
    parts = dict(previous.parts) if previous is not None else {}
    images: dict[str, Image | NDArray[np.uint8]] = {}
    plate = old.plate if old is not None else Plate(texels=_texels(rig))

    def need(step: str) -> None:
        if step not in steps and step not in parts:
            raise CalibrationError(f"{step} is not calibrated yet: calibrate it first (or all)")

    dark = old.dark if old is not None else {}
    if "dark" in steps:
        dark, parts["dark"] = await dark_frames(rig, present)
        parts["dark"]["made"] = _now()
    need("dark")
    flat = old.flat if old is not None else None
    if "flat" in steps:
        flat, parts["flat"] = await flat_field(rig, present, dark)
        parts["flat"]["made"] = _now()
    need("flat")
    lens = old.lens if old is not None else None
    if "camera" in steps:
        lens, parts["camera"], shots = await camera_lens(rig, present, dark, flat)
        parts["camera"]["made"] = _now()
        images.update(shots)
    need("camera")
    camera, mount = (old.camera, old.mount) if old is not None else (None, None)
    if "rig" in steps:
        assert lens is not None
        camera, mount, parts["rig"], shots = await rig_pose(rig, present, lens, dark, flat, plate)
        parts["rig"]["made"] = _now()
        images.update(shots)
    need("rig")
    colour = old.colour if old is not None else None
    if "colour" in steps:
        assert lens is not None
        assert camera is not None
        assert mount is not None
        colour, parts["colour"] = await colour_matrix(rig, present, lens, camera, mount, dark, flat)
        parts["colour"]["made"] = _now()
    need("colour")
    await present("sample")
    assert lens is not None  # `need` made sure of every part
    assert camera is not None
    assert mount is not None
    assert flat is not None
    assert colour is not None
    return Record(rig.name, Calibration(lens, camera, mount, dark, flat, colour, plate), parts, images)


def _texels(rig: Rig) -> int:
    plate = getattr(rig.camera, "plate", None)
    return int(plate.texels) if plate is not None else 512


def folder_of(root: Path, rig: str) -> Path:
    return root / "calibration" / rig


def save(record: Record, root: Path) -> Path:
    """Write a record to a new folder under `<root>/calibration/<rig>/` (the newest is the rig's calibration)."""
    base = folder_of(root, record.rig)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    tmp, final = base / f".{stamp}.tmp", base / stamp
    tmp.mkdir(parents=True)
    cal = record.calibration
    darks = {}
    for e, d in cal.dark.items():
        name = f"dark-{e * 1000:g}ms.npy"
        np.save(tmp / name, d)
        darks[name] = e
    np.save(tmp / "flat.npy", cal.flat)
    for name, picture in record.images.items():
        cv2.imwrite(str(tmp / name), np.asarray(picture))
    doc = {
        "rig": record.rig,
        "saved": _now(),
        "lens": cal.lens.to_dict(),
        "camera": cal.camera.to_dict(),
        "mount": cal.mount.to_dict(),
        "colour": np.asarray(cal.colour).tolist(),
        "plate": {"texels": cal.plate.texels, "sample_mm": cal.plate.sample_mm, "white": cal.plate.white},
        "dark": darks,
        "flat": "flat.npy",
        "parts": record.parts,
    }
    (tmp / "calibration.json").write_text(json.dumps(doc, indent=2) + "\n")
    tmp.rename(final)
    return final


def load(folder: Path) -> Record:
    """A record written by `save`; a missing or damaged file is named."""
    path = folder / "calibration.json"
    try:
        doc = json.loads(path.read_text())
        dark = {float(e): np.load(folder / name) for name, e in doc["dark"].items()}
        flat = np.load(folder / doc["flat"])
        p = doc["plate"]
        cal = Calibration(
            Lens.from_dict(doc["lens"]),
            Pose.from_dict(doc["camera"]),
            Pose.from_dict(doc["mount"]),
            dark,
            flat,
            np.asarray(doc["colour"], dtype=np.float64),
            Plate(texels=int(p["texels"]), sample_mm=float(p["sample_mm"]), white=float(p["white"])),
        )
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CalibrationError(f"{path}: not a readable calibration ({type(e).__name__}: {e})") from e
    if cal.colour.shape != (3, 3):
        raise CalibrationError(f"{path}: colour must be a 3 x 3 matrix, got shape {cal.colour.shape}")
    return Record(str(doc["rig"]), cal, dict(doc.get("parts", {})))


def latest(root: Path, rig: str) -> Path | None:
    """The newest calibration folder of a rig, or None."""
    base = folder_of(root, rig)
    found = sorted(p for p in base.glob("*Z") if (p / "calibration.json").is_file()) if base.is_dir() else []
    return found[-1] if found else None
