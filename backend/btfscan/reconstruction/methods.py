"""Reconstructors by name, and the choice between them per scan by cross-validation over the measured pairs.

- `interpolation`: the renderer's barycentric blend of the measured pairs (what every score used before);
- `prior`: the learned prior fitted to the scan (`prior.PriorFit`);
- `auto` (the default): whichever of the two predicts the scan's own held-out pairs better.

Cross-validation (`cross_validate`): the measured pairs are dealt into FOLDS folds in their order (a scan's
order is its acquisition order, so each fold is spread like the whole); each fold is reconstructed from the
others and compared with what was measured there: SSIM of the tone-mapped luminance (the white of all the
measured images), as the cylinder and sphere scores compare. The mean over the held-out images is the
method's estimate; with a fold missing, the pairs are a fifth sparser than the scan's, so the estimate is
of a slightly smaller scan (conservative). A caller's `cancelled`, asked before each fold, stops it
(`ReconstructionCancelled`): the folds are most of auto's time (ten fits of the prior).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from skimage.metrics import structural_similarity

from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance, tone_map, white_point
from btfscan.reconstruction.base import (
    Interpolation,
    Reconstruction,
    ReconstructionCancelled,
    ReconstructionError,
    Stack,
)
from btfscan.reconstruction.interpolate import BTFInterpolator
from btfscan.reconstruction.prior import PriorError, PriorFit

FOLDS = 5
MIN_FOLD = 2  # measured pairs per fold at least (fewer: no cross-validation, the interpolation)
Maker = Callable[[HemispherePlan, Sequence[int], Stack], Reconstruction]


def cross_validate(
    make: Maker,
    plan: HemispherePlan,
    measured: Sequence[int],
    images: Stack,
    cancelled: Callable[[], bool] | None = None,
) -> float:
    """The mean SSIM of each held-out measured image against its reconstruction from the other folds."""
    m = list(measured)
    folds = min(FOLDS, len(m) // MIN_FOLD)
    if folds < 2:
        raise ReconstructionError(f"{len(m)} measured pairs are too few to cross-validate")
    y = _luminance(images)
    white = white_point(y)
    scores: list[float] = []
    for f in range(folds):
        if cancelled is not None and cancelled():
            raise ReconstructionCancelled("the cross-validation was cancelled")
        out = list(range(f, len(m), folds))
        keep = [i for i in range(len(m)) if i % folds != f]
        guess = make(plan, [m[i] for i in keep], images[keep]).at([m[i] for i in out])
        g = _luminance(guess)
        for j, i in enumerate(out):
            scores.append(_ssim(tone_map(y[i], white), tone_map(g[j], white)))
    return float(np.mean(scores))


def _luminance(images: Stack) -> Stack:
    """Luminance of colour images; a one-channel stack is luminance already."""
    return np.asarray(images[..., 0]) if images.shape[-1] == 1 else luminance(images)


def _ssim(a: NDArray[np.floating], b: NDArray[np.floating]) -> float:
    side = min(a.shape)
    window = min(7, side if side % 2 else side - 1)
    return float(structural_similarity(a, b, data_range=1.0, win_size=window))  # type: ignore[no-untyped-call]


class Auto(Reconstruction):
    """The interpolation or the prior, whichever cross-validates better on this scan (module docstring)."""

    method = "auto"

    def __init__(
        self,
        plan: HemispherePlan,
        measured: Sequence[int],
        images: Stack,
        cancelled: Callable[[], bool] | None = None,
    ) -> None:
        super().__init__(plan, measured, images)
        self.cancelled = cancelled  # asked before each fold of the cross-validation

    @cached_property
    def candidates(self) -> dict[str, Reconstruction]:
        """The candidates that can reconstruct this plan (`skipped`: the others, and why not)."""
        self.skipped: dict[str, str] = {}
        out = {}
        for name, make in CANDIDATES.items():
            try:
                out[name] = make(self.plan, self.measured, self.images)
            except PriorError as e:
                self.skipped[name] = str(e)
        return out

    @cached_property
    def estimates(self) -> dict[str, float]:
        """Each candidate's cross-validated SSIM on this scan; none if only one candidate can reconstruct the plan
        or the pairs are too few to validate."""
        if len(self.candidates) < 2 or len(self.measured) < 2 * MIN_FOLD:
            return {}
        return {
            name: cross_validate(CANDIDATES[name], self.plan, self.measured, self.images, self.cancelled)
            for name in self.candidates
        }

    @cached_property
    def chosen(self) -> Reconstruction:
        """The candidate with the best estimate (the interpolation when there is nothing to choose between)."""
        if not self.estimates:
            return self.candidates.get("interpolation") or next(iter(self.candidates.values()))
        return self.candidates[max(self.estimates, key=lambda k: self.estimates[k])]

    def dense(self) -> Stack:
        return self.chosen.dense()

    def at(self, positions: Sequence[int]) -> Stack:
        return self.chosen.at(positions)

    def btf(self) -> BTFInterpolator:
        return self.chosen.btf()

    def _predict(self, images: Stack, at: list[int] | None = None) -> Stack:
        return self.chosen._predict(images, at)

    def uncertainty(self) -> NDArray[np.float64]:
        return self.chosen.uncertainty()


CANDIDATES: dict[str, Maker] = {"interpolation": Interpolation, "prior": PriorFit}
METHODS: dict[str, Maker] = {"auto": Auto, **CANDIDATES}
DEFAULT = "auto"


def reconstruct(
    method: str,
    plan: HemispherePlan,
    measured: Sequence[int],
    images: Stack,
    cancelled: Callable[[], bool] | None = None,
) -> Reconstruction:
    """The reconstruction of `plan` from its `measured` positions and their `images` by the method named;
    `cancelled`: asked while auto cross-validates (the other methods' fits take a fold's time)."""
    make = METHODS.get(method)
    if make is None:
        raise ReconstructionError(f"unknown reconstruction method {method!r}; known: {', '.join(METHODS)}")
    if make is Auto:
        return Auto(plan, measured, images, cancelled)
    return make(plan, measured, images)
