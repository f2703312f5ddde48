"""A GenICam camera through a GenTL producer (harvesters): the path to the FLIR Blackfly S on the rig.

Contract: `capture(exposure)` sets ExposureTime (microseconds) when the device has it, fires a software
trigger when it has one, fetches one frame within `fetch_timeout`, and returns it as a `RawFrame`. Where the
device has no ExposureTime node (the simulated producer `viky.cti` shipped with the `genicam` package) the
exposure is emulated by scaling the counts linearly from `reference_exposure`, clipped at saturation.

Raw path: when the device offers a raw Bayer pixel format (BayerRG16, then BayerRG12) it is chosen, with
gamma off, automatic exposure, gain and white balance off, gain 0 and the configured black level; frames
are then the sensor's (height, width) counts and `raw` is true (a calibration turns them into images).
`SimulatedDevice` is a Blackfly S-like node map in front of the virtual perspective camera, so that path
runs through this same code without the hardware.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
from typing import Any

import numpy as np

from btfscan.rig.camera import RawFrame
from btfscan.rig.errors import ConnectionLost, DeviceError, StageTimeout

CHANNELS = {"Mono8": (1, 8), "Mono12": (1, 12), "Mono16": (1, 16), "RGB8": (3, 8), "BGR8": (3, 8), "RGBa8": (4, 8)}
BAYER = {"BayerRG16": 16, "BayerRG12": 12}  # raw formats, in the order they are preferred


def simulated_producer() -> str:
    """The simulated GenTL producer that ships with the `genicam` package."""
    import genicam

    return os.path.join(os.path.dirname(genicam.__file__), "viky.cti")


class CameraTimeout(StageTimeout):
    """No frame arrived in time."""


class GenICamCamera:
    def __init__(
        self,
        cti: str | None = None,
        device: int = 0,
        fetch_timeout: float = 2.0,
        reference_exposure: float = 0.004,
        black_level: float | None = None,
        acquirer: Any = None,
    ) -> None:
        self.fetch_timeout, self.reference_exposure = fetch_timeout, reference_exposure
        self._lock = threading.Lock()
        self._h: Any = None
        if acquirer is None:
            from harvesters.core import Harvester

            self._h = Harvester()
            path = cti or simulated_producer()
            if not os.path.isfile(path):
                raise ConnectionLost(f"GenTL producer {path} does not exist")
            self._h.add_file(path)
            self._h.update()
            if device >= len(self._h.device_info_list):
                self._h.reset()
                raise ConnectionLost(
                    f"GenICam: no device {device} behind {path} ({len(self._h.device_info_list)} found)"
                )
            acquirer = self._h.create(device)
        self._ia: Any = acquirer
        nodes = self._ia.remote_device.node_map
        self._nodes = nodes
        self.has_exposure = hasattr(nodes, "ExposureTime")
        self.has_trigger = hasattr(nodes, "TriggerSoftware") and hasattr(nodes, "TriggerMode")
        if self.has_trigger:
            nodes.TriggerMode.value = "On"
            nodes.TriggerSource.value = "Software"
        self.settings = configure_raw(nodes, black_level)
        self.pixel_format = str(nodes.PixelFormat.value)
        self.raw = self.pixel_format in BAYER
        self.black = round(black_level or 0) if self.raw else 0
        if self.pixel_format not in CHANNELS and not self.raw:
            known = ", ".join([*BAYER, *CHANNELS])
            raise DeviceError(f"GenICam: pixel format {self.pixel_format} is not supported ({known})")
        self._ia.start()

    async def capture(self, exposure: float) -> RawFrame:
        if not exposure > 0:
            raise ValueError(f"exposure must be positive, got {exposure}")
        return await asyncio.to_thread(self._capture, exposure)

    def _capture(self, exposure: float) -> RawFrame:
        channels, bits = (1, BAYER[self.pixel_format]) if self.raw else CHANNELS[self.pixel_format]
        white = (1 << bits) - 1
        with self._lock:
            if self.has_exposure:
                self._nodes.ExposureTime.value = exposure * 1e6
            if self.has_trigger:
                self._nodes.TriggerSoftware.execute()
            try:
                with self._ia.fetch(timeout=self.fetch_timeout) as buffer:
                    c = buffer.payload.components[0]
                    data = np.array(c.data, dtype=np.float64).reshape(c.height, c.width, channels)
            except Exception as e:  # harvesters raises its own TimeoutException and GenTL errors
                if "timeout" in type(e).__name__.lower() or "timeout" in str(e).lower():
                    raise CameraTimeout(f"GenICam: no frame within {self.fetch_timeout:g} s") from e
                raise DeviceError(f"GenICam: fetching a frame failed ({e})") from e
        if self.raw:  # the sensor's counts as they are: a calibration linearises and demosaics them
            return RawFrame(data[..., 0].astype(np.uint16), exposure, self.black, white, 1.0)
        rgb = np.repeat(data, 3, axis=2) if channels == 1 else data[..., :3]
        if self.pixel_format == "BGR8":
            rgb = rgb[..., ::-1]
        if not self.has_exposure:  # a linear sensor's counts grow with exposure until they saturate
            rgb = np.clip(rgb * (exposure / self.reference_exposure), 0, white)
        return RawFrame(np.round(rgb).astype(np.uint16), exposure, 0, white, 1.0)

    async def close(self) -> None:
        await asyncio.to_thread(self._close)

    def _close(self) -> None:
        self._ia.stop()
        self._ia.destroy()
        if self._h is not None:
            self._h.reset()


def configure_raw(nodes: Any, black_level: float | None) -> dict[str, Any]:
    """Choose a raw Bayer pixel format where the device has one, and turn off what would make its counts
    non-linear or variable (gamma, automatic exposure, gain and white balance); returns what was set."""
    done: dict[str, Any] = {}
    offered = tuple(getattr(nodes.PixelFormat, "symbolics", ()))
    chosen = next((f for f in BAYER if f in offered), None)
    if chosen is None:
        return done
    nodes.PixelFormat.value = chosen
    done["PixelFormat"] = chosen
    for name, value in (("GammaEnable", False), ("ExposureAuto", "Off"), ("GainAuto", "Off"),
                        ("BalanceWhiteAuto", "Off"), ("Gain", 0.0)):  # fmt: skip
        if hasattr(nodes, name):
            getattr(nodes, name).value = value
            done[name] = value
    if black_level is not None:
        if not hasattr(nodes, "BlackLevel"):
            raise DeviceError("GenICam: a black level is configured but the device has no BlackLevel node")
        nodes.BlackLevel.value = float(black_level)
        done["BlackLevel"] = float(black_level)
    return done


class _Node:
    def __init__(self, value: Any, symbolics: tuple[str, ...] = (), on_execute: Any = None) -> None:
        self.value, self.symbolics, self._on_execute = value, symbolics, on_execute

    def execute(self) -> None:
        if self._on_execute is not None:
            self._on_execute()


class SimulatedDevice:
    """A Blackfly S-like GenICam device (the nodes btfscan sets, a software trigger, a one-frame buffer) whose
    frames are the virtual perspective camera's raw Bayer counts at a simulated stage's position. Gamma, gain
    or a black level other than the sensor's would change the counts, so the device refuses to deliver while
    they are set otherwise: the driver must configure them."""

    def __init__(self, camera: Any, stage: Any) -> None:
        self.camera, self.stage = camera, stage
        h, w = camera.shape
        nodes = {
            "PixelFormat": _Node("BayerRG8", ("Mono8", "BayerRG8", "BayerRG12", "BayerRG16")),
            "GammaEnable": _Node(True),
            "ExposureAuto": _Node("Continuous"),
            "GainAuto": _Node("Continuous"),
            "BalanceWhiteAuto": _Node("Continuous"),
            "Gain": _Node(6.0),
            "BlackLevel": _Node(0.0),
            "ExposureTime": _Node(4000.0),
            "TriggerMode": _Node("Off"),
            "TriggerSource": _Node("Line0"),
            "TriggerSoftware": _Node(None, on_execute=self._trigger),
            "Width": _Node(w),
            "Height": _Node(h),
        }
        self.remote_device = type("Remote", (), {"node_map": type("NodeMap", (), nodes)()})()
        self._frames: list[Any] = []

    def _trigger(self) -> None:
        n = self.remote_device.node_map
        wrong = [
            f"{k} is {getattr(n, k).value!r}"
            for k, v in (("GammaEnable", False), ("Gain", 0.0))
            if getattr(n, k).value != v
        ]
        if n.BlackLevel.value != self.camera.sensor.black:
            wrong.append(f"BlackLevel is {n.BlackLevel.value!r}, not the sensor's {self.camera.sensor.black}")
        if wrong:
            raise DeviceError(f"simulated device: counts would not be linear ({'; '.join(wrong)})")
        frame = self.camera.expose(self.stage.motion.now(), n.ExposureTime.value / 1e6)
        bits = BAYER.get(str(n.PixelFormat.value), 8)
        counts = (
            frame.counts.astype(np.uint32) << (bits - self.camera.sensor.bits)
            if bits > self.camera.sensor.bits
            else frame.counts
        )
        self._frames.append(np.asarray(counts, dtype=np.uint16))

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def destroy(self) -> None:
        pass

    def fetch(self, timeout: float = 2.0) -> Any:
        if not self._frames:
            raise DeviceError("simulated device: timeout, no frame was triggered")
        data = self._frames.pop(0)
        component = type("Component", (), {"data": data.ravel(), "height": data.shape[0], "width": data.shape[1]})()
        buffer = type("Buffer", (), {"payload": type("Payload", (), {"components": [component]})()})()
        return contextlib.nullcontext(buffer)
