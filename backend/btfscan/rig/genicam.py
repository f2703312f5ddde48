"""A GenICam camera through a GenTL producer (harvesters): the path to the FLIR Blackfly S on the rig.

Contract: `capture(exposure)` sets ExposureTime (microseconds) when the device has it, fires a software
trigger when it has one, fetches one frame within `fetch_timeout`, and returns it as a `RawFrame`. Where the
device has no ExposureTime node (the simulated producer `viky.cti` shipped with the `genicam` package) the
exposure is emulated by scaling the counts linearly from `reference_exposure`, clipped at saturation.
"""

from __future__ import annotations

import asyncio
import os
import threading
from typing import Any

import numpy as np

from btfscan.rig.camera import RawFrame
from btfscan.rig.errors import ConnectionLost, DeviceError, StageTimeout

CHANNELS = {"Mono8": (1, 8), "Mono12": (1, 12), "Mono16": (1, 16), "RGB8": (3, 8), "BGR8": (3, 8), "RGBa8": (4, 8)}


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
    ) -> None:
        from harvesters.core import Harvester

        self.fetch_timeout, self.reference_exposure = fetch_timeout, reference_exposure
        self._lock = threading.Lock()
        self._h = Harvester()
        path = cti or simulated_producer()
        if not os.path.isfile(path):
            raise ConnectionLost(f"GenTL producer {path} does not exist")
        self._h.add_file(path)
        self._h.update()
        if device >= len(self._h.device_info_list):
            self._h.reset()
            raise ConnectionLost(f"GenICam: no device {device} behind {path} ({len(self._h.device_info_list)} found)")
        self._ia: Any = self._h.create(device)
        nodes = self._ia.remote_device.node_map
        self._nodes = nodes
        self.has_exposure = hasattr(nodes, "ExposureTime")
        self.has_trigger = hasattr(nodes, "TriggerSoftware") and hasattr(nodes, "TriggerMode")
        if self.has_trigger:
            nodes.TriggerMode.value = "On"
            nodes.TriggerSource.value = "Software"
        self.pixel_format = str(nodes.PixelFormat.value)
        if self.pixel_format not in CHANNELS:
            raise DeviceError(f"GenICam: pixel format {self.pixel_format} is not supported ({', '.join(CHANNELS)})")
        self._ia.start()

    async def capture(self, exposure: float) -> RawFrame:
        if not exposure > 0:
            raise ValueError(f"exposure must be positive, got {exposure}")
        return await asyncio.to_thread(self._capture, exposure)

    def _capture(self, exposure: float) -> RawFrame:
        channels, bits = CHANNELS[self.pixel_format]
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
        self._h.reset()
