"""A scan's own estimate of its sphere score, from its measured pairs alone: what `--until` stops on.

The estimate is made on luminance thumbnails (THUMBNAIL px on the short side at least: a camera's full frames
would cost minutes per estimate, and the sphere score compares tone-mapped luminance anyway). Each reconstructor
that can reconstruct the plan is cross-validated over the measured pairs (`methods.cross_validate`: SSIM of each
held-out image against its reconstruction from the other folds), and the best is the one `auto` would choose.

Cross-validation scores single images at measured pairs; the sphere score renders a sphere from every pair.
The estimate is the raw cross-validated value, uncalibrated: lines fitted from it (and from the sample count
and the interpolation's value) to the sphere score on held-out design seeds were no closer out of sample
(leave-one-seed-out) than the raw value (docs/results/strategies.md). It is optimistic with few samples (a
held-out image predicted well by its neighbours says little about a highlight none of them caught) and close
with many; the benchmark reports its error on the report seeds (mean and P90 of |estimate - true|).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image, block_mean, luminance
from btfscan.reconstruction.base import ReconstructionError, Stack
from btfscan.reconstruction.methods import CANDIDATES, FOLDS, MIN_FOLD, cross_validate
from btfscan.reconstruction.prior import PriorError

THUMBNAIL = 32  # pixels on the short side (at least) of the luminance an estimate is made on
MIN_SAMPLES = FOLDS * MIN_FOLD * 2  # fewer measured pairs: no estimate (a fold of 2 says nothing)


def thumbnail(image: Image) -> Stack:
    """The luminance an estimate is made on: (h, w, 1), block means down to THUMBNAIL px on the short side."""
    y = luminance(image) if image.ndim == 3 and image.shape[-1] == 3 else np.asarray(image, dtype=np.float32)
    y = y[..., 0] if y.ndim == 3 else y
    return np.asarray(block_mean(y, max(1, min(y.shape) // THUMBNAIL))[..., None], dtype=np.float32)


@dataclass(frozen=True)
class Estimate:
    sphere: float  # the estimated sphere score of the scan reconstructed by `method`
    method: str  # the reconstructor it is of: the one cross-validating best
    validated: dict[str, float]  # each reconstructor's cross-validated SSIM
    samples: int
    views_measured: bool = True  # every view of the scan's layout has a sample: a scan may stop on it (the sampler's)

    def as_json(self) -> dict[str, object]:
        return {
            "samples": self.samples,
            "sphere": round(self.sphere, 5),
            "method": self.method,
            "views_measured": self.views_measured,
        }


def estimate(plan: HemispherePlan, measured: Sequence[int], thumbs: Stack) -> Estimate:
    """The estimate for the pairs `measured` (plan positions) with their thumbnails (n, h, w, 1)."""
    if len(measured) < MIN_SAMPLES:
        raise ReconstructionError(f"{len(measured)} measured pairs are too few to estimate (at least {MIN_SAMPLES})")
    validated: dict[str, float] = {}
    for name, make in CANDIDATES.items():
        try:
            validated[name] = cross_validate(make, plan, measured, thumbs)
        except PriorError:
            continue  # the prior does not cover this plan: the interpolation alone
    method = max(validated, key=lambda k: validated[k])
    return Estimate(validated[method], method, validated, len(measured))
