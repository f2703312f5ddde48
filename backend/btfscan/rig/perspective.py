"""A virtual camera that sees what a real one sees: the plate (sample, marker frame, white reference) at the pose
the stage really holds, in perspective through a distorting lens, vignetted, on an RGGB Bayer sensor.

Contract: `PerspectiveCamera.capture(exposure)` gives a `RawFrame` of (height, width) Bayer counts; `present`
chooses what is in front of it (the sample plate, the ChArUco board, the colour chart, a flat-field diffuser,
or darkness). The truth (lens, camera pose, the plate's mount, the stage's errors) is in `Truth`; nothing in
the processing reads it, so the calibration has something to find.

The scene's radiance is the material's texture-space render for the pose's central light and view (distant
light and viewer), so perspective changes where a texel lands in the image, not its radiance, and the texture
render at the sample's directions is the ground truth a rectified image is compared with.
"""

from __future__ import annotations

import asyncio
import hashlib
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from btfscan.imaging import Image
from btfscan.materials import Material
from btfscan.rig.camera import RawFrame, Sensor, mounted
from btfscan.rig.kinematics import Axes, Kinematics, Unreachable
from btfscan.rig.optics import Board, Chart, Lens, Plate, Pose, nominal_camera_pose, plate_to_camera
from btfscan.rig.rectify import bayer_channels
from btfscan.rig.stage import Stage

Target = Literal["sample", "board", "chart", "flat", "dark"]
TARGETS: tuple[Target, ...] = ("sample", "board", "chart", "flat", "dark")
SUPERSAMPLE = 2  # scene samples per camera pixel along each axis (the pixel integrates its footprint)
FLAT_RADIANCE = 0.25  # the flat-field diffuser's radiance
CAMERA_MM = 305.0  # from the stage's centre: the 80 mm sample spans about 760 pixels of a 10 mm lens


@dataclass(frozen=True)
class Truth:
    """What the processing must find out: the lens, where the camera stands, how the plate sits on the stage,
    the stage's constant axis offsets and its repeatability (a fresh error per move, in degrees rms)."""

    lens: Lens = field(default_factory=lambda: Lens(2911.0, 2906.0, 963.2, 596.1, (-0.085, 0.06, 0.0004, -0.0003, 0.0)))
    camera: Pose = field(
        default_factory=lambda: _perturbed(nominal_camera_pose(CAMERA_MM), (0.3, -0.4, 0.2), (1.5, -1.0, 2.0))
    )
    mount: Pose = field(default_factory=lambda: Pose((0.0, 0.0, 0.0035), (0.3, -0.2, 0.15)))
    offsets: tuple[float, float, float, float] = (0.02, -0.015, 0.03, 0.0)  # pan, tilt, roll, light
    repeatability: float = 0.01
    # camera RGB from scene Rec. 709 RGB: channel crosstalk of the colour filters and the light's colour
    response: tuple[tuple[float, float, float], ...] = ((0.56, 0.12, 0.02), (0.08, 0.82, 0.10), (0.02, 0.15, 0.63))
    seed: int = 7

    def axes(self, reported: Axes) -> Axes:
        """The stage's true position for a reported one: its offsets plus this move's repeatability error."""
        values = reported.as_dict()
        digest = hashlib.sha256(repr(sorted(values.items())).encode()).digest()
        rng = np.random.default_rng([self.seed, int.from_bytes(digest[:8], "little")])
        err = rng.normal(0.0, self.repeatability, 4) + np.asarray(self.offsets)
        return Axes(*(v + float(e) for v, e in zip(values.values(), err, strict=True)))


@dataclass(frozen=True)
class Overlay:
    """Something on or over the plate the processing must notice: inside the plate rectangle (u0, u1, v0, v1,
    in mm) the scene's radiance is multiplied by `gain` (a clamp: about 0.05; a shadow band) and `add` is added
    (glare, a specular spot)."""

    box: tuple[float, float, float, float]
    gain: float = 1.0
    add: float = 0.0


def _perturbed(pose: Pose, degrees: tuple[float, float, float], mm: tuple[float, float, float]) -> Pose:
    tilt, _ = cv2.Rodrigues(np.radians(np.asarray(degrees)))
    return Pose.of(tilt @ pose.rotation, np.asarray(pose.tvec) + np.asarray(mm))


@dataclass(frozen=True)
class BayerSensor(Sensor):
    """The linear sensor behind an RGGB colour filter array, with its fixed patterns: a per-pixel gain (PRNU,
    `prnu` rms), a per-pixel dark offset (DSNU, `dsnu` counts rms) and a few hot pixels."""

    prnu: float = 0.01
    dsnu: float = 1.5
    hot_fraction: float = 2e-4
    seed: int = 11

    def patterns(self, shape: tuple[int, int]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        rng = np.random.default_rng(self.seed)
        gain = (1.0 + self.prnu * rng.standard_normal(shape)).astype(np.float32)
        offset = self.dsnu * rng.standard_normal(shape)
        hot = rng.random(shape) < self.hot_fraction
        offset[hot] += rng.uniform(50, 400, int(hot.sum()))
        return gain, offset.astype(np.float32)


class PerspectiveCamera:
    """The fixed camera of a rig, rendering what is presented to it at the stage's true pose."""

    def __init__(
        self,
        material: Material,
        stage: Stage,
        kinematics: Kinematics,
        truth: Truth | None = None,
        sensor: BayerSensor | None = None,
        seed: int = 0,
    ) -> None:
        self.material, self.configured = material, material
        self.stage, self.kinematics = stage, kinematics
        self.truth = truth or Truth()
        self.sensor = sensor or BayerSensor()
        self.plate = Plate(texels=material.shape[0])
        self.board, self.chart = Board(), Chart()
        self.target: Target = "sample"
        self.overlays: tuple[Overlay, ...] = ()  # on the sample plate (`cover` sets them)
        self.rng = np.random.default_rng(seed)
        lens = self.truth.lens
        self.shape = (lens.height, lens.width)
        self._channel = bayer_channels(self.shape)
        self._gain, self._offset = self.sensor.patterns(self.shape)
        self._rays: NDArray[np.float32] | None = None
        self._vignette = _vignetting(lens)
        self._key: tuple[object, ...] | None = None
        self._mosaic: NDArray[np.float32] | None = None

    def mount(self, name: str) -> str:
        """As `VirtualCamera.mount`: the job's simulated material, or the configured one."""
        chosen = mounted(name, self.material, self.configured)
        if chosen is not self.material:
            self.material, self._key = chosen, None
        return chosen.name

    def cover(self, *overlays: Overlay) -> None:
        """Put `overlays` on the plate (none: take them off)."""
        self.overlays, self._key = overlays, None

    async def present(self, target: Target) -> None:
        """Put `target` in front of the camera (a lab mounts the board or the chart, or caps the lens)."""
        if target not in TARGETS:
            raise ValueError(f"nothing to present called {target!r}; one of {', '.join(TARGETS)}")
        self.target, self._key = target, None

    async def capture(self, exposure: float) -> RawFrame:
        axes = await self.stage.position()
        return await asyncio.to_thread(self.expose, axes, exposure)  # rendering and noise: a thread's work

    def expose(self, axes: Axes, exposure: float) -> RawFrame:
        """One raw frame at a stage position (what `capture` takes at the stage's present one)."""
        if not exposure > 0:
            raise ValueError(f"exposure must be positive, got {exposure}")
        frame = self.sensor.expose(self.irradiance_at(axes), exposure, self.rng)
        counts = np.clip(frame.counts + np.round(self._offset), 0, self.sensor.white).astype(np.uint16)
        return replace(frame, counts=counts)

    async def irradiance(self) -> NDArray[np.float32]:
        return self.irradiance_at(await self.stage.position())

    def irradiance_at(self, axes: Axes) -> NDArray[np.float32]:
        """The sensor's mosaic of radiance for the present target and pose (cached per pose)."""
        key = (self.target, self.material.name, *axes.as_dict().values())
        if key != self._key or self._mosaic is None:
            rgb = self.render(axes)
            camera_rgb = rgb @ np.asarray(self.truth.response, dtype=np.float32).T
            picked = np.take_along_axis(camera_rgb, self._channel[..., None], axis=2)[..., 0]
            self._mosaic = np.asarray(picked * self._vignette * self._gain, dtype=np.float32)
            self._key = key
        return self._mosaic

    def render(self, reported: Axes) -> Image:
        """Scene radiance (height, width, 3) in Rec. 709 at a reported stage position."""
        h, w = self.shape
        if self.target == "dark":
            return np.zeros((h, w, 3), np.float32)
        if self.target == "flat":
            return np.full((h, w, 3), FLAT_RADIANCE, np.float32)
        axes = self.truth.axes(reported)
        try:
            light, view = self.kinematics.forward(axes)
        except Unreachable:
            return np.zeros((h, w, 3), np.float32)
        if view.theta >= 90.0:  # the camera sees the plate's back
            return np.zeros((h, w, 3), np.float32)
        lit = max(float(np.cos(np.radians(light.theta))), 0.0) / np.pi
        pose = plate_to_camera(self.kinematics, self.truth.camera, axes, self.truth.mount)
        lit32 = np.float32(lit)
        if self.target == "sample":  # printed paper and markers (sharp edges), and the sample's texels
            p, n = self.plate, self.plate.texels
            side = p.side_texels * p.fine
            paper = self._draw(p.albedo, pose, p.pitch / p.fine, (side / 2, side / 2), cv2.INTER_LINEAR)
            texels = self._draw(self.material.render(light, view), pose, p.pitch, (n / 2, n / 2), cv2.INTER_NEAREST)
            scene = np.asarray(texels + (paper * lit32)[..., None], np.float32)
            for o in self.overlays:
                where = self._draw(
                    self._overlay_raster(o), pose, p.pitch / p.fine, (side / 2, side / 2), cv2.INTER_LINEAR
                )
                scene = (
                    scene * (1.0 - where * np.float32(1.0 - o.gain))[..., None] + (where * np.float32(o.add))[..., None]
                )
            return np.asarray(scene, np.float32)
        if self.target == "board":
            b = self.board
            h_b, w_b = b.albedo.shape
            board = self._draw(b.albedo, pose, b.pitch, (h_b / 2, w_b / 2), cv2.INTER_LINEAR)
            return np.repeat((board * lit32)[..., None], 3, axis=2)
        c = self.chart
        patches = np.asarray(c.reflectances, np.float32).reshape(c.rows, c.cols, 3) * lit32
        return self._draw(patches, pose, c.patch_mm, (c.rows / 2, c.cols / 2), cv2.INTER_NEAREST)

    def _overlay_raster(self, o: Overlay) -> NDArray[np.float32]:
        """1 inside the overlay's rectangle, on the plate's print raster."""
        p = self.plate
        side = p.side_texels * p.fine
        centres = (np.arange(side) + 0.5) / p.fine  # texels from the raster's top-left corner
        u, v = p.raster_uv(centres[:, None], centres[None, :])
        u0, u1, v0, v1 = o.box
        return ((u >= u0) & (u <= u1) & (v >= v0) & (v <= v1)).astype(np.float32)

    def rays(self) -> NDArray[np.float32]:
        """Undistorted normalised image coordinates of every scene sample ((h*S) * (w*S), 1, 2), computed once."""
        if self._rays is None:
            lens, s = self.truth.lens, SUPERSAMPLE
            ys, xs = np.mgrid[0 : lens.height * s, 0 : lens.width * s].astype(np.float32)
            px = np.stack([(xs + 0.5) / s - 0.5, (ys + 0.5) / s - 0.5], axis=-1).reshape(-1, 1, 2)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)
            und = cv2.undistortPoints(px, lens.matrix, lens.coefficients, None, None, None, criteria)
            self._rays = np.asarray(und, dtype=np.float32)
        return self._rays

    def _draw(
        self, raster: NDArray[np.float32], pose: Pose, pitch: float, centre_rc: tuple[float, float], interpolation: int
    ) -> NDArray[np.float32]:
        """The raster (lying in the plate plane, `pitch` mm per pixel, its centre at the plate's origin) as the
        camera sees it, each camera pixel the mean of S x S scene samples. Texels are drawn with the nearest
        sample (a texel is an area of one value: the pixel integrates the ones it covers); print, finely
        rastered, with linear interpolation."""
        r, t = pose.rotation, np.asarray(pose.tvec)
        to_image = np.column_stack([r[:, 0], r[:, 1], t])  # plate (u, v, 1) -> camera (x, y, 1) up to scale
        cy, cx = centre_rc
        to_raster = np.array([[1 / pitch, 0.0, cx - 0.5], [0.0, -1 / pitch, cy - 0.5], [0.0, 0.0, 1.0]])
        h = to_raster @ np.linalg.inv(to_image)
        lens, s = self.truth.lens, SUPERSAMPLE
        mapped = cv2.perspectiveTransform(self.rays(), h).reshape(lens.height * s, lens.width * s, 2)
        fine = cv2.remap(
            raster,
            mapped[..., 0],
            mapped[..., 1],
            interpolation,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0.0, 0.0, 0.0),
        )
        return np.asarray(cv2.resize(fine, (lens.width, lens.height), interpolation=cv2.INTER_AREA), np.float32)


def _vignetting(lens: Lens) -> NDArray[np.float32]:
    """Natural vignetting (cos^4 of the angle off the axis) and a lens's optical falloff towards the corners."""
    y, x = np.indices((lens.height, lens.width), dtype=np.float64)
    dx, dy = (x - lens.cx) / lens.fx, (y - lens.cy) / lens.fy
    cos2 = 1.0 / (1.0 + dx * dx + dy * dy)
    corner = np.hypot(lens.width / 2, lens.height / 2)
    r = np.hypot(x - lens.cx, y - lens.cy) / corner
    return np.asarray(cos2 * cos2 * (1.0 - 0.12 * r * r), dtype=np.float32)


def registration_error(camera: PerspectiveCamera, reported: Axes, lens: Lens, pose: Pose) -> float:
    """Texels rms, over the sample, between where a registration (`lens`, plate -> camera `pose`) puts each
    texel in the image and where the camera's truth puts it: what rectification would misplace."""
    from btfscan.rig.rectify import project, texel_scale

    truth, plate = camera.truth, camera.plate
    true_pose = plate_to_camera(camera.kinematics, truth.camera, truth.axes(reported), truth.mount)
    u, v = plate.texel_uv(32)
    d = project(lens, pose, u, v) - project(truth.lens, true_pose, u, v)
    texels = d.reshape(-1, 2) @ np.linalg.inv(texel_scale(truth.lens, true_pose, plate)).T
    return float(np.sqrt((texels**2).sum(axis=1).mean()))


def ground_truth(camera: PerspectiveCamera, reported: Axes) -> Image:
    """The texture-space render at the directions the stage reports, in reflectance factor (pi L / cos theta_l):
    what a rectified, white-referenced sample should read."""
    light, view = camera.kinematics.forward(reported)
    lit = float(np.cos(np.radians(light.theta))) / np.pi
    return np.asarray(camera.material.render(light, view) / np.float32(lit), dtype=np.float32)
