"""Cameras: raw frames at an exposure, their HDR merge into linear radiance, and the virtual and replay cameras.

Contract: `Camera.capture(exposure_s)` gives a `RawFrame` (sensor counts and what is needed to linearise them);
`merge_hdr(frames)` gives float32 radiance in the camera's radiance unit. A camera that serves radiance
directly (the replay camera) has `capture_radiance()` instead of bracketing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from btfscan.dataset import DenseScan
from btfscan.geometry import Direction
from btfscan.imaging import Image
from btfscan.materials import Material, check_material
from btfscan.materials.family import PREFIX as FAMILY_PREFIX
from btfscan.rig.errors import DeviceError
from btfscan.rig.kinematics import Kinematics, Unreachable
from btfscan.rig.stage import Stage

DEFAULT_EXPOSURES = (0.00025, 0.001, 0.004, 0.016, 0.064)  # seconds, two stops apart


@dataclass(frozen=True)
class RawFrame:
    """Sensor counts (h, w, 3) of one exposure, with the numbers that turn them back into radiance."""

    counts: NDArray[np.uint16]
    exposure: float  # seconds
    black: int  # count of no light
    white: int  # count at saturation
    counts_per_unit: float  # counts per radiance unit per second above black (1 if uncalibrated)


class Camera(Protocol):
    async def capture(self, exposure: float) -> RawFrame: ...


@dataclass(frozen=True)
class Sensor:
    """A linear sensor: full well, read noise, a 12-bit ADC with a black level, and its sensitivity."""

    full_well: float = 10500.0  # electrons
    read_noise: float = 3.0  # electrons rms
    bits: int = 12
    black: int = 64
    electrons_per_unit: float = 1.0e6  # electrons per radiance unit per second

    @property
    def white(self) -> int:
        return (1 << self.bits) - 1

    @property
    def electrons_per_count(self) -> float:
        return self.full_well / (self.white - self.black)

    def expose(self, radiance: Image, exposure: float, rng: np.random.Generator) -> RawFrame:
        mean = np.minimum(
            np.clip(radiance, 0.0, None) * np.float32(self.electrons_per_unit * exposure),
            np.float32(4 * self.full_well),
        )
        # shot noise (Poisson, in its normal approximation) and read noise, in one draw
        sigma = np.sqrt(mean + np.float32(self.read_noise**2))
        electrons = mean + sigma * rng.standard_normal(mean.shape, dtype=np.float32)
        counts = np.clip(np.round(electrons * np.float32(1.0 / self.electrons_per_count)) + self.black, 0, self.white)
        return RawFrame(
            counts.astype(np.uint16),
            exposure,
            self.black,
            self.white,
            self.electrons_per_unit / self.electrons_per_count,
        )


def merge_hdr(frames: Sequence[RawFrame], low: float = 0.01, high: float = 0.92) -> Image:
    """Weighted merge of linear raw frames into radiance (numpy; OpenCV's merge wants 8-bit input).

    Each frame's estimate (counts - black) / (exposure * counts_per_unit) is weighted by its exposure (more
    light, less relative noise) times a hat that falls to zero towards black (`low`) and saturation (`high`,
    fractions of the range). A pixel no frame exposed well takes the shortest frame where all are saturated
    and the longest where all are dark.
    """
    if not frames:
        raise ValueError("an HDR merge needs at least one frame")
    shape = frames[0].counts.shape
    if any(f.counts.shape != shape for f in frames):
        raise ValueError("all frames of an HDR merge must have the same size")
    ramp, top = np.float32(0.2 - low), np.float32(0.2)
    levels = np.arange(max(int(f.counts.max(initial=0)) for f in frames) + 1, dtype=np.float32)
    total = np.zeros(shape, np.float32)
    weights = np.zeros(shape, np.float32)
    tables = {}
    for f in frames:  # every per-pixel quantity is a function of the integer count: look it up per frame
        above = levels - f.black
        x = above * np.float32(1.0 / (f.white - f.black))
        estimate = above * np.float32(1.0 / (f.exposure * f.counts_per_unit))
        hat = np.clip(np.minimum((x - low) / ramp, (high - x) / top), 0.0, 1.0) * np.float32(f.exposure)
        total += np.take(hat * estimate, f.counts)
        weights += np.take(hat, f.counts)
        tables[id(f)] = (x, estimate)
    merged = total / np.maximum(weights, np.float32(1e-30))
    unweighted = np.nonzero(weights <= 0)  # no frame exposed these well: few pixels, if any
    if unweighted[0].size:
        shortest = min(frames, key=lambda f: f.exposure)
        longest = max(frames, key=lambda f: f.exposure)
        (x_short, e_short), (_, e_long) = tables[id(shortest)], tables[id(longest)]
        short_counts, long_counts = shortest.counts[unweighted], longest.counts[unweighted]
        merged[unweighted] = np.where(x_short[short_counts] >= high, e_short[short_counts], e_long[long_counts])
    return np.asarray(np.clip(merged, 0.0, None), dtype=np.float32)


class VirtualCamera:
    """Renders the simulated material at the pose the stage actually reached, through a sensor model.

    The pose is the forward kinematics of the stage's reported position, so an error in the kinematics or
    a driver shows up in the pictures.
    """

    def __init__(
        self, material: Material, stage: Stage, kinematics: Kinematics, sensor: Sensor | None = None, seed: int = 0
    ) -> None:
        self.material, self.stage, self.kinematics = material, stage, kinematics
        self.configured = material  # what is "mounted" when a job names no simulated material
        self.sensor = sensor or Sensor()
        self.rng = np.random.default_rng(seed)
        self._pose: tuple[float, ...] | None = None
        self._radiance: Image | None = None

    def mount(self, name: str) -> str:
        """Render the simulated material `name` from now on (a job's material, when it names one of the
        library or `random:SEED`); any other name keeps the configured material. Returns what is rendered."""
        chosen = mounted(name, self.material, self.configured)
        if chosen is not self.material:
            self.material, self._pose, self._radiance = chosen, None, None
        return chosen.name

    async def radiance(self) -> Image:
        axes = await self.stage.position()
        pose = tuple(axes.as_dict().values())
        if pose != self._pose or self._radiance is None:
            try:
                light, view = self.kinematics.forward(axes)
                self._radiance = self.material.render(light, view)
            except Unreachable:  # the light is behind the sample or the camera sees its edge: darkness
                self._radiance = np.zeros((*self.material.shape, 3), np.float32)
            self._pose = pose
        return self._radiance

    async def capture(self, exposure: float) -> RawFrame:
        if not exposure > 0:
            raise ValueError(f"exposure must be positive, got {exposure}")
        return self.sensor.expose(await self.radiance(), exposure, self.rng)


def mounted(name: str, current: Material, configured: Material) -> Material:
    """The material a virtual camera renders for a job's `name`: that simulated material (the one rendered now
    if it is the same; the configured one keeps its maps; another is built, once per job that names it), or
    the configured one for a name that is no simulated material. A name of the family's form that is not one of
    it (`random:-4`) is a ValueError, not the configured material under that label."""
    try:
        check_material(name)
    except ValueError:
        if name.startswith(FAMILY_PREFIX):
            raise
        name = configured.name
    if name == current.name:
        return current
    return configured if name == configured.name else Material(name, configured.size, configured.seed)


class ReplayCamera:
    """Serves the images of a dense in-plane dataset for the pose the stage reached."""

    def __init__(self, scan: DenseScan, stage: Stage, kinematics: Kinematics, tolerance: float = 0.01) -> None:
        self.scan, self.stage, self.kinematics, self.tolerance = scan, stage, kinematics, tolerance

    async def capture_radiance(self) -> Image:
        axes = await self.stage.position()
        light, view = self.kinematics.forward(axes)
        try:
            t = self.scan.path.t_of(light, view)
        except ValueError:
            t = None
        if t is not None:
            nearest = min(self.scan.images, key=lambda s: abs(s - t))
            if abs(nearest - t) <= self.tolerance:
                return self.scan.images[nearest]
        best = min(self.scan.images, key=lambda s: _pose_distance(self.scan, s, light, view))
        bl, bv = self.scan.path.directions(best)
        raise DeviceError(
            f"replay of {self.scan.material}: no image for light ({light.theta:.3f}, {light.phi:.3f}), view "
            f"({view.theta:.3f}, {view.phi:.3f}); the nearest is t = {best:g}: light ({bl.theta:g}, {bl.phi:g}), "
            f"view ({bv.theta:g}, {bv.phi:g})"
        )

    async def capture(self, exposure: float) -> RawFrame:
        raise DeviceError("the replay camera serves merged radiance only (capture_radiance)")


def _pose_distance(scan: DenseScan, t: float, light: Direction, view: Direction) -> float:
    bl, bv = scan.path.directions(t)
    return float(
        np.arccos(np.clip(bl.vector() @ light.vector(), -1, 1)) + np.arccos(np.clip(bv.vector() @ view.vector(), -1, 1))
    )
