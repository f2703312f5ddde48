"""OpenEXR images as btfscan stores them: linear float32 R, G, B channels, ZIP compression.

`write_exr` writes atomically (temporary name, fsync, rename); `read_exr` raises `ExrError` naming the file.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenEXR

from btfscan.imaging import Image


class ExrError(ValueError):
    """An EXR file that is missing, unreadable or not linear RGB."""


HALF_MAX = 65504.0  # the largest finite half float


def write_exr(path: Path, image: Image, half: bool = False) -> None:
    """Write (h, w, 3) radiance to `path` as 32-bit floats (or `half`: 16-bit, half the size, 11 bits of
    mantissa, values beyond HALF_MAX clipped to it), replacing it only once the new file is complete."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"an image must be (h, w, 3), got shape {image.shape}")
    data: np.ndarray = np.asarray(image, dtype=np.float32)
    if half:
        data = np.clip(data, -HALF_MAX, HALF_MAX).astype(np.float16)
    channels = {name: np.ascontiguousarray(data[..., i]) for i, name in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with OpenEXR.File(header, channels) as f:
        f.write(str(tmp))
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def exr_size(path: Path) -> tuple[int, int]:
    """The image's width and height, from its header alone (nothing is decoded)."""
    try:
        with OpenEXR.File(str(path), header_only=True) as f:
            low, high = f.header()["dataWindow"]
    except Exception as e:  # the binding raises RuntimeError/KeyError with the library's message
        raise ExrError(f"{path}: not a readable OpenEXR file ({e})") from e
    return int(high[0]) - int(low[0]) + 1, int(high[1]) - int(low[1]) + 1


def read_exr(path: Path) -> Image:
    """Read a linear RGB EXR as (h, w, 3) float32; half-float channels are widened."""
    if not path.is_file():
        raise ExrError(f"{path}: image file is missing")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            channels = f.channels()
            planes = {}
            for name in "RGB":
                if name not in channels:
                    raise ExrError(f"{path}: no {name} channel (has {', '.join(sorted(channels)) or 'none'})")
                pixels = channels[name].pixels
                if pixels.dtype not in (np.float32, np.float16):
                    raise ExrError(f"{path}: channel {name} is {pixels.dtype}, not floating point")
                planes[name] = pixels
    except ExrError:
        raise
    except Exception as e:  # the binding raises RuntimeError/ValueError with the library's message
        raise ExrError(f"{path}: not a readable OpenEXR file ({e})") from e
    image = np.stack([planes[c] for c in "RGB"], axis=-1).astype(np.float32)
    if not np.isfinite(image).all():
        raise ExrError(f"{path}: image holds NaN or infinite values")
    return image
