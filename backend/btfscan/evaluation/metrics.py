"""Scores of a cylinder against the reference: SSIM of tone-mapped luminance, and NVIDIA FLIP if installed.

Tone map: clip(Y / P99.5(Y_reference), 0, 1) ** (1 / 2.2), the same white for both images.
"""

from __future__ import annotations

import numpy as np
from skimage.metrics import structural_similarity

from btfscan.imaging import DISPLAY_GAMMA, Image, luminance, tone_map, white_point


def ssim(reference: Image, test: Image) -> float:
    """SSIM (scikit-image, data_range 1) between the tone-mapped luminances."""
    y_ref = luminance(reference)
    white = white_point(y_ref)
    value = structural_similarity(  # type: ignore[no-untyped-call]
        tone_map(y_ref, white), tone_map(luminance(test), white), data_range=1.0
    )
    return float(value)


def flip_available() -> bool:
    try:
        import flip_evaluator  # noqa: F401
    except ImportError:
        return False
    return True


def flip(reference: Image, test: Image) -> float | None:
    """Mean LDR-FLIP error (0 best) of the two images tone-mapped as above; None if FLIP is not installed."""
    try:
        import flip_evaluator
    except ImportError:
        return None
    white = white_point(luminance(reference))

    def display(im: Image) -> Image:
        return np.ascontiguousarray(np.clip(im / white, 0.0, 1.0) ** (1.0 / DISPLAY_GAMMA), dtype=np.float32)

    _, mean_error, _ = flip_evaluator.evaluate(display(reference), display(test), "LDR", applyMagma=False)
    return float(mean_error)
