"""Pixel arithmetic shared by the sampler, the evaluation and the exporters.

Images are linear HDR float32 arrays of shape (h, w, 3) in Rec. 709 primaries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.float32]
Gray = NDArray[np.float32]

REC709_Y = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
DISPLAY_GAMMA = 2.2


def luminance(image: Image) -> Gray:
    """Y = 0.2126 R + 0.7152 G + 0.0722 B, per pixel."""
    return np.asarray(image @ REC709_Y, dtype=np.float32)


def mean_luminance(image: Image) -> float:
    """Mean of Y over the whole image (the paper's appearance measure)."""
    return float(luminance(image).mean(dtype=np.float64))


def white_point(y: NDArray[np.floating], percentile: float = 99.5) -> float:
    """The luminance mapped to display white: a high percentile, so a few glints do not darken all."""
    w = float(np.percentile(y, percentile))
    return w if w > 0 else 1.0


def tone_map(y: NDArray[np.floating], white: float) -> Gray:
    """clip(Y / white, 0, 1) ** (1 / 2.2): display-referred luminance in [0, 1]."""
    return np.asarray(np.clip(y / white, 0.0, 1.0) ** (1.0 / DISPLAY_GAMMA), dtype=np.float32)


def block_mean(a: NDArray[np.float32], factor: int) -> NDArray[np.float32]:
    """Average over factor x factor blocks (the image is cropped to a multiple of factor)."""
    if factor <= 1:
        return a
    h, w = (a.shape[0] // factor) * factor, (a.shape[1] // factor) * factor
    if h == 0 or w == 0:
        raise ValueError(f"image {a.shape[:2]} is smaller than the block size {factor}")
    cropped = a[:h, :w]
    shape = (h // factor, factor, w // factor, factor, *a.shape[2:])
    return np.asarray(cropped.reshape(shape).mean(axis=(1, 3), dtype=np.float32), dtype=np.float32)


def to_srgb8(image: Image, white: float | None = None) -> NDArray[np.uint8]:
    """An 8-bit display image of a linear HDR image (gamma 2.2, white at P99.5 of its luminance)."""
    if white is None:
        white = white_point(luminance(image))
    display = np.clip(image / white, 0.0, 1.0) ** (1.0 / DISPLAY_GAMMA)
    return np.asarray(np.round(display * 255.0), dtype=np.uint8)


def _box(a: NDArray[np.float64], win: int) -> NDArray[np.float64]:
    """Means over every win x win window that fits (a "valid" box filter), from an integral image."""
    c = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    c[1:, 1:] = a.cumsum(0).cumsum(1)
    total = c[win:, win:] - c[:-win, win:] - c[win:, :-win] + c[:-win, :-win]
    return np.asarray(total / (win * win))


@dataclass(frozen=True)
class Windowed:
    """A grey image with its local means and variances over win x win windows, ready to compare by SSIM."""

    pixels: NDArray[np.float64]
    mean: NDArray[np.float64]
    var: NDArray[np.float64]
    win: int


def windowed(x: NDArray[np.floating]) -> Windowed:
    """Local statistics of a display-referred grey image in [0, 1] (7 x 7 windows, smaller for tiny images)."""
    win = min(7, *x.shape)
    win -= 1 - win % 2
    a = x.astype(np.float64)
    mean = _box(a, win)
    return Windowed(a, mean, _box(a * a, win) - mean * mean, win)


def dissimilarity(x: Windowed, y: Windowed) -> float:
    """1 - SSIM (K1 = 0.01, K2 = 0.03, box windows) of two display-referred grey images in [0, 1].

    The structural term compares local contrast patterns relative to their own strength, so a change of
    texture in a dark region counts as much as the same change in a bright one.
    """
    if x.pixels.shape != y.pixels.shape:
        raise ValueError(f"cannot compare images of shapes {x.pixels.shape} and {y.pixels.shape}")
    mx, my = x.mean, y.mean
    cxy = _box(x.pixels * y.pixels, x.win) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    ssim_map = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (x.var + y.var + c2))
    return float(1.0 - ssim_map.mean())
