"""The default strategy: start on the uniform lattice, then spend samples where linear interpolation of the
images is expected to be most wrong in what a person would see.

Why each part is there (nothing here is fitted to a particular material):

- Appearance, not mean luminance. Each image is kept as a small luminance thumbnail, shown as a display
  would show it (white at the brightest P99.5 seen so far, gamma 2.2). Differences are mean per-pixel
  differences of those display values, so glints that move across the picture, or a dark region whose
  structure changes, count even when the average stays put (the paper's metal and velvet).
- Interpolation error, not difference. A renderer interpolates linearly between neighbouring samples.
  How far a measured sample departs from the line through its two neighbours is that error, measured; a
  quarter of the endpoints' difference is the midpoint error of a monotone change that bends steadily
  (f = x^2 on [0, 1]). An interval's estimated error is the larger of these.
- Foreshortening. A direction's share of any curved surface rendered with the BTF shrinks with cos(theta_v),
  so an interval counts by its projected extent sin(b) - sin(a), times its estimated error.
- The uniform lattice first. Half of the budget goes to the uniform points for this n, coarse to fine, so
  the whole range is covered early (a scan stopped early is still useful) and no change wider than the
  lattice spacing can hide. Later splits also land on unused lattice points while an interval has one.
  Splitting past the lattice must promise KAPPA times the gain of the best lattice point, because a lattice
  point also insures against what no sample has seen yet; so where nothing stands out the plan is uniform.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Grid
from btfscan.imaging import Image, block_mean, luminance, tone_map
from btfscan.sampling.base import LineSampler
from btfscan.sampling.uniform import uniform_indices

THUMBNAIL = 64  # pixels on the short side of the thumbnail that decisions are made on
SEED_FRACTION = 0.5  # share of n placed on the uniform lattice before any adaptive choice
KAPPA = 2.0  # how much more a split past the lattice must promise than the best lattice point


@dataclass(frozen=True)
class Thumb:
    y: NDArray[np.float32]  # linear luminance, block-averaged
    white: float  # its P99.5


def coarse_to_fine(points: list[int]) -> list[int]:
    """Order sorted points so each next one is the farthest from those before (ties: the smallest)."""
    if len(points) <= 2:
        return list(points)
    order = [points[0], points[-1]]
    rest = points[1:-1]
    while rest:
        chosen = np.array(order)
        gaps = [int(np.min(np.abs(chosen - p))) for p in rest]
        order.append(rest.pop(int(np.argmax(gaps))))
    return order


class AdaptiveSampler(LineSampler[Thumb]):
    """Uniform lattice seed of ceil(n / 2) points, coarse to fine; then split the interval with the largest
    projected extent x estimated interpolation error of the displayed luminance."""

    def __init__(self, grid: Grid, n: int) -> None:
        super().__init__(grid, n)
        self.lattice = uniform_indices(self.steps, self.n)
        self.on_lattice = set(self.lattice)
        self.seed = coarse_to_fine(self.lattice)[: max(min(2, self.n), math.ceil(self.n * SEED_FRACTION))]
        axis = grid.axes[0]
        sines = np.sin(np.radians([axis.value(k) for k in range(self.steps + 1)]))
        self.extent = (sines - sines[0]) / (sines[-1] - sines[0])

    def feature(self, image: Image) -> Thumb:
        y = luminance(image)
        thumb = block_mean(y, max(1, min(y.shape) // THUMBNAIL))
        return Thumb(thumb, float(np.percentile(thumb, 99.5)))

    def next_index(self) -> int | None:
        for k in self.seed:
            if k not in self.features:
                return k
        told = self.told
        white = max(self.features[k].white for k in told)
        white = white if white > 0 else 1.0
        shown = [tone_map(self.features[k].y, white) for k in told]
        departure = [self._departure(told, shown, white, j) for j in range(len(told))]
        best: tuple[float, int] | None = None
        for i, (a, b) in enumerate(itertools.pairwise(told)):
            if b - a < 2:
                continue
            difference = float(np.mean(np.abs(shown[i] - shown[i + 1])))
            error = max(departure[i], departure[i + 1], 0.25 * difference)
            split = self._split(a, b)
            loss = float(self.extent[b] - self.extent[a]) * error
            if split not in self.on_lattice:
                loss /= KAPPA
            if best is None or loss > best[0]:  # strict: ties go to the smallest a
                best = (loss, split)
        return None if best is None else best[1]

    def _split(self, a: int, b: int) -> int:
        """The unused lattice point nearest the middle of (a, b), else the grid midpoint."""
        inside = [u for u in self.lattice if a < u < b and u not in self.features]
        if inside:
            return min(inside, key=lambda u: (abs(2 * u - (a + b)), u))
        return a + (b - a) // 2

    def _departure(self, told: list[int], shown: list[NDArray[np.float32]], white: float, j: int) -> float:
        """How far sample j departs, as displayed, from the interpolation of its neighbours (0 at the ends)."""
        if j == 0 or j == len(told) - 1:
            return 0.0
        a, m, b = told[j - 1], told[j], told[j + 1]
        w = (m - a) / (b - a)
        # interpolation happens on linear radiance, as in rendering; only the result is tone-mapped
        predicted = (1.0 - w) * self.features[a].y + w * self.features[b].y
        return float(np.mean(np.abs(shown[j] - tone_map(predicted, white))))
