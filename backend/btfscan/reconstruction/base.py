"""The reconstruction contract: from the measured pairs of a hemisphere plan and their images, every pair.

A `Reconstruction` is made from the plan, the plan positions measured and their images (one array, in the
order of the positions). It gives:

- `dense()`: the image at every plan pair (pairs, h, w, c), the measured ones exactly as measured;
- `btf()`: what a renderer blends for any (light, view) direction pair, as `BTFInterpolator` weights;
- `uncertainty()`: per plan pair, the expected relative error of its image (0 where measured), in the
  reconstructor's own terms: what the next sample should reduce.

Reconstructors are taken by name (`METHODS`); `reconstruct(name, ...)` makes one. An image array whose
channels are all equal (the benchmark's grey scans) is reconstructed once and broadcast back.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import NDArray

from btfscan.hemisphere import HemispherePlan
from btfscan.reconstruction.interpolate import BTFInterpolator

Stack = NDArray[np.float32]


class ReconstructionError(ValueError):
    """A reconstruction that cannot be made from what it was given (the message says what is wrong)."""


class ReconstructionCancelled(RuntimeError):
    """A reconstruction stopped because its caller no longer wanted it (its `cancelled` said so)."""


class Reconstruction(ABC):
    method: str = ""

    def __init__(self, plan: HemispherePlan, measured: Sequence[int], images: Stack) -> None:
        positions = [int(k) for k in measured]
        if not positions:
            raise ReconstructionError("no measured pairs to reconstruct from")
        if len(set(positions)) != len(positions):
            raise ReconstructionError("a plan position is measured twice")
        if min(positions) < 0 or max(positions) >= len(plan.pairs):
            raise ReconstructionError(f"measured positions must be in 0..{len(plan.pairs) - 1}")
        if len(images) != len(positions) or np.ndim(images) != 4:
            raise ReconstructionError(f"{len(positions)} positions need as many images (n, h, w, c)")
        self.plan = plan
        self.measured = tuple(positions)
        self.images = images

    @cached_property
    def grey(self) -> bool:
        """Every channel holds the same values (a grey scan): reconstructed once, broadcast back."""
        first = self.images[..., :1]
        return bool(
            self.images.shape[-1] > 1 and np.array_equal(self.images, np.broadcast_to(first, self.images.shape))
        )

    def dense(self) -> Stack:
        return self._dense

    @cached_property
    def _dense(self) -> Stack:
        if self.grey:
            one = self._predict(np.ascontiguousarray(self.images[..., :1]))
            return np.broadcast_to(one, (*one.shape[:-1], self.images.shape[-1]))
        return self._predict(np.asarray(self.images, dtype=np.float32))

    def btf(self) -> BTFInterpolator:
        """What a renderer blends: the dense reconstruction over the plan's pairs."""
        return BTFInterpolator(self.plan.pairs, self.dense())

    def at(self, positions: Sequence[int]) -> Stack:
        """The images at some plan positions (without making every pair's)."""
        if "_dense" in self.__dict__:
            return self._dense[list(positions)]
        if self.grey:
            one = self._predict(np.ascontiguousarray(self.images[..., :1]), list(positions))
            return np.broadcast_to(one, (*one.shape[:-1], self.images.shape[-1]))
        return self._predict(np.asarray(self.images, dtype=np.float32), list(positions))

    @abstractmethod
    def _predict(self, images: Stack, at: list[int] | None = None) -> Stack:
        """The image at each plan position of `at` (every pair's if None) from the measured `images`; a measured
        position's is its image."""

    @abstractmethod
    def uncertainty(self) -> NDArray[np.float64]:
        """Per plan pair: the expected relative error of its image; 0 at the measured pairs."""

    def texels(self, pairs: NDArray[np.intp], rows: NDArray[np.intp], cols: NDArray[np.intp]) -> Stack:
        """The values (q, m, channels) at plan pairs (q, m) of the texels (rows[q], cols[q]) (a renderer's
        lookup; here from every pair's image, a reconstructor may do it without them)."""
        dense = self.dense()
        return np.asarray(dense[pairs, rows[:, None], cols[:, None]], dtype=np.float32)


class Interpolation(Reconstruction):
    """The renderer's barycentric blend between the measured pairs (views, then lights within each view)."""

    method = "interpolation"

    @cached_property
    def sparse(self) -> BTFInterpolator:
        return BTFInterpolator([self.plan.pairs[k] for k in self.measured], self.images)

    def btf(self) -> BTFInterpolator:
        return self.sparse  # a renderer blends the measured pairs directly, not the blend of the blend

    def _predict(self, images: Stack, at: list[int] | None = None) -> Stack:
        rows = list(range(len(self.plan.pairs))) if at is None else at
        index, weight = self.sparse.weights(self.plan.light_vectors[rows], self.plan.view_vectors[rows])
        out = np.empty((len(rows), *images.shape[1:]), dtype=np.float32)
        for s in range(0, len(out), 256):
            w = weight[s : s + 256].astype(np.float32)
            out[s : s + 256] = np.einsum("qk,qk...->q...", w, images[index[s : s + 256]])
        return keep_measured(out, rows, self.measured, images)

    def uncertainty(self) -> NDArray[np.float64]:
        """The 4-D angle (degrees) to the nearest measured pair over 90: the blend's error grows with it."""
        return nearest_angle(self.plan, self.measured) / 90.0


@lru_cache(maxsize=4)
def plan_mesh(plan: HemispherePlan) -> BTFInterpolator:
    """The renderer's blend over every pair of a plan (its weights only: the images are a placeholder)."""
    return BTFInterpolator(plan.pairs, np.zeros((len(plan.pairs), 1, 1, 1), dtype=np.float32))


def keep_measured(out: Stack, rows: Sequence[int], measured: Sequence[int], images: Stack) -> Stack:
    """`out` (one image per plan position of `rows`) with each measured position's image as measured."""
    where = {k: i for i, k in enumerate(measured)}
    for r, k in enumerate(rows):
        i = where.get(k)
        if i is not None:
            out[r] = images[i]
    return out


def nearest_angle(plan: HemispherePlan, measured: Sequence[int]) -> NDArray[np.float64]:
    """Per plan pair, the angle (degrees) to the nearest measured pair, light and view angles combined."""
    lights, views = plan.light_vectors, plan.view_vectors
    m = list(measured)
    cos_l = np.clip(lights @ lights[m].T, -1.0, 1.0)
    cos_v = np.clip(views @ views[m].T, -1.0, 1.0)
    angle = np.hypot(np.degrees(np.arccos(cos_l)), np.degrees(np.arccos(cos_v)))
    return np.asarray(angle.min(axis=1))
