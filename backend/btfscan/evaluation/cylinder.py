"""The paper's evaluation image: a cylinder rendered from an in-plane BTF scan.

Seen side-on, the cylinder's normal turns about the vertical axis from column to column while light and
camera stay fixed, so column j shows the BTF at t = beta_j; columns are uniform in x = sin(beta).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import InPlanePath
from btfscan.imaging import Image

DEFAULT_WIDTH = 512


def column_angles(path: InPlanePath, width: int = DEFAULT_WIDTH) -> NDArray[np.float64]:
    """beta_j = asin(x_j), x_j uniform over [sin(start), sin(stop)] (both ends included), degrees."""
    if width < 2:
        raise ValueError(f"cylinder width must be at least 2 columns, got {width}")
    lo, hi = math.sin(math.radians(path.start)), math.sin(math.radians(path.stop))
    return np.degrees(np.arcsin(np.clip(np.linspace(lo, hi, width), -1.0, 1.0)))


def render_cylinder(path: InPlanePath, samples: Mapping[float, Image], width: int = DEFAULT_WIDTH) -> Image:
    """The cylinder (h, width, 3) from images at the signed angles `samples` maps.

    Column j shows texture column u = round((beta - start) / (stop - start) * (w - 1)) of the image at
    t = beta, linearly interpolated between the two samples that bracket beta; outside the outermost
    samples, the nearest end sample is used.
    """
    if not samples:
        raise ValueError("a cylinder needs at least one sample")
    ts = np.array(sorted(samples))
    images = [samples[float(t)] for t in ts]
    h, w = images[0].shape[:2]
    if any(im.shape != images[0].shape for im in images):
        raise ValueError("all samples of a cylinder must have the same image size")
    out = np.empty((h, width, 3), dtype=np.float32)
    span = path.stop - path.start
    for j, beta in enumerate(column_angles(path, width)):
        u = round((beta - path.start) / span * (w - 1))
        i = int(np.searchsorted(ts, beta, side="right"))  # ts[i - 1] <= beta < ts[i]
        if i == 0:
            out[:, j] = images[0][:, u]
        elif i == len(ts):
            out[:, j] = images[-1][:, u]
        else:
            weight = np.float32((beta - ts[i - 1]) / (ts[i] - ts[i - 1]))
            out[:, j] = (1 - weight) * images[i - 1][:, u] + weight * images[i][:, u]
    return out
