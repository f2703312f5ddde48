"""A rig: a stage, a camera and the kinematics joining them; moves to sample-frame directions and captures HDR.

Contract: `measure(light, view)` moves (least travel, within limits), waits, captures, and returns the
reached axes, the directions they really give, and the merged radiance; any fault leaves the stage stopped.
A rig with a `processor` (a real camera, or the virtual one in camera mode) measures in two steps:
`expose` moves and takes the raw frames, `develop` (CPU only, for a thread) turns them into the sample's
texture-space image and says how it was registered; `measure` does both.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from btfscan.geometry import Direction
from btfscan.imaging import Image
from btfscan.rig.camera import DEFAULT_EXPOSURES, Camera, RawFrame, merge_hdr
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.stage import Stage, move_time, stop_after


@dataclass(frozen=True)
class Measurement:
    axes: Axes  # positions the stage reported after the move
    light: Direction  # the directions those positions give (forward kinematics)
    view: Direction
    image: Image
    exposures: tuple[float, ...]
    move_s: float
    capture_s: float
    frames: tuple[RawFrame, ...] = ()  # the raw frames, until developed (a rig with a processor)
    registration: dict[str, float | int | str] | None = None  # how a developed image was placed on the grid


class Processor(Protocol):
    def __call__(self, frames: Sequence[RawFrame], axes: Axes) -> tuple[Image, dict[str, float | int | str]]: ...


@dataclass
class Rig:
    name: str
    stage: Stage
    camera: Camera
    kinematics: Kinematics
    exposures: tuple[float, ...] = DEFAULT_EXPOSURES
    settle_margin: float = 2.0  # a move may take this many times the motion model's time (+1 s) before it fails
    raw: bool = False  # the camera gives raw sensor frames: a calibration must turn them into images
    texels: int = 512  # the texture grid's side (camera mode)
    processor: Processor | None = None  # raw frames -> texture-space image, set from the rig's calibration

    async def prepare(self) -> None:
        """Take over the stage: stop whatever it is doing (a worker killed mid-move left it running, and a
        controller takes no new command while it moves), then bring the controller in line with the
        configuration (the SHOT-304GS takes its speeds by D:)."""
        await self.stage.stop()
        configure = getattr(self.stage, "configure_speeds", None)
        if configure is not None:
            await configure()

    def move_time(self, start: Axes, target: Axes) -> float:
        """Seconds the motion model expects for a move, at real time."""
        return move_time(self.stage.config, start, target)

    async def move_to(self, target: Axes) -> Axes:
        """Move to `target` and wait until the stage stands there. Any fault from the first byte of the move on
        (a garbled reply to a command the controller obeyed, an axis refused after others started, a timeout)
        ends with the stage stopped and raises that first fault (a failed stop is added to its message)."""
        self.kinematics.check(target)
        start = await self.stage.position()
        try:
            await self.stage.move_to(target)
            return await self.stage.wait_idle(self.settle_margin * self.move_time(start, target) + 1.0)
        except Exception as e:
            await stop_after(self.stage, e)
            raise

    async def point(self, light: Direction, view: Direction) -> Axes:
        """Move so the sample sees `light` and `view`; returns the axes reached."""
        target = self.kinematics.inverse(light, view, await self.stage.position())
        return await self.move_to(target)

    async def capture_hdr(self, exposures: Sequence[float] | None = None) -> tuple[Image, tuple[float, ...]]:
        direct = getattr(self.camera, "capture_radiance", None)
        if direct is not None:
            return await direct(), ()
        chosen = tuple(exposures or self.exposures)
        frames = [await self.camera.capture(e) for e in chosen]
        if self.processor is not None:  # raw Bayer frames: the sample's texture-space image at this pose
            processor, axes = self.processor, await self.stage.position()
            image, _ = await asyncio.to_thread(processor, frames, axes)
            return image, chosen
        return merge_hdr(frames), chosen

    async def expose(self, light: Direction, view: Direction) -> Measurement:
        """Move and take the raw frames of every exposure (no image yet: `develop` makes it)."""
        t0 = time.perf_counter()
        axes = await self.point(light, view)
        t1 = time.perf_counter()
        frames = tuple([await self.camera.capture(e) for e in self.exposures])
        t2 = time.perf_counter()
        got_light, got_view = self.kinematics.forward(axes)
        empty = np.zeros((0, 0, 3), np.float32)
        return Measurement(axes, got_light, got_view, empty, tuple(self.exposures), t1 - t0, t2 - t1, frames)

    def develop(self, m: Measurement) -> Measurement:
        """The exposed frames processed into the sample's image (raises RegistrationFailed, saying why)."""
        if self.processor is None or not m.frames:
            return m
        image, registration = self.processor(m.frames, m.axes)
        return replace(m, image=image, frames=(), registration=registration)

    async def measure(self, light: Direction, view: Direction) -> Measurement:
        if self.processor is not None:
            return await asyncio.to_thread(self.develop, await self.expose(light, view))
        t0 = time.perf_counter()
        axes = await self.point(light, view)
        t1 = time.perf_counter()
        image, exposures = await self.capture_hdr()
        t2 = time.perf_counter()
        got_light, got_view = self.kinematics.forward(axes)
        return Measurement(axes, got_light, got_view, image, exposures, t1 - t0, t2 - t1)
