"""Periodic procedural textures made by filtering white noise in the Fourier domain.

Every field is deterministic for its generator, zero-mean and unit-variance, and tiles seamlessly.
Lengths are fractions of the image width, so a material looks the same at any resolution.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Field = NDArray[np.float32]


def _frequencies(shape: tuple[int, int]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    fy = np.asarray(np.fft.fftfreq(shape[0])[:, None], dtype=np.float64)
    fx = np.asarray(np.fft.rfftfreq(shape[1])[None, :], dtype=np.float64)
    return fy, fx


def _normalise(field: NDArray[np.float64]) -> Field:
    field = field - field.mean()
    std = field.std()
    return np.asarray(field / std if std > 0 else field, dtype=np.float32)


def gaussian_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    along: float,
    across: float | None = None,
    angle: float = 0.0,
) -> Field:
    """Noise whose features are about `along` x `across` long (fractions of the width), rotated by angle rad.

    Parameters
    ----------
    rng
        Source of the white noise.
    shape
        (height, width) in pixels.
    along, across
        Correlation lengths along and across the direction `angle` (measured from +x towards +y).
        `across=None` makes it isotropic.
    angle
        Orientation of the long axis.
    """
    across = along if across is None else across
    width = shape[1]
    fy, fx = _frequencies(shape)
    fu = fx * np.cos(angle) + fy * np.sin(angle)
    fv = -fx * np.sin(angle) + fy * np.cos(angle)
    su, sv = along * width, across * width
    transfer = np.exp(-2.0 * np.pi**2 * ((su * fu) ** 2 + (sv * fv) ** 2))
    spectrum = np.fft.rfft2(rng.standard_normal(shape)) * transfer
    return _normalise(np.fft.irfft2(spectrum, s=shape))


def fibres(rng: np.random.Generator, shape: tuple[int, int], length: float, width: float, layers: int) -> Field:
    """Sum of strongly anisotropic noise layers at random orientations: a felt of fibres."""
    total = np.zeros(shape, dtype=np.float64)
    for angle in rng.uniform(0.0, np.pi, size=layers):
        total += np.maximum(gaussian_noise(rng, shape, length, width, float(angle)), 0.0) ** 2
    return _normalise(total)


def smoothstep(edge0: float, edge1: float, x: NDArray[np.floating]) -> Field:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return np.asarray(t * t * (3.0 - 2.0 * t), dtype=np.float32)
