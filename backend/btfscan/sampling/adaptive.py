"""The default strategy: start on the uniform lattice, then spend samples where linear interpolation of the
images is expected to look most wrong.

Why each part is there (nothing here is fitted to a particular material):

- Appearance, not mean luminance. Each image is kept as a luminance thumbnail, shown as a display would
  show it (gamma 2.2, exposed for the seed: white at its brightest P99.5), and two images are compared by their
  structural dissimilarity (1 - SSIM): it compares local contrast patterns relative to their own
  strength, so glints that move across the picture, or a dark region whose texture changes, count even
  when the average stays put (the paper's metal and velvet).
- Interpolation error, not difference. A renderer interpolates linearly between neighbouring samples.
  How far a measured sample departs from the interpolation of its two neighbours is that error, measured;
  a quarter of the endpoints' difference is the midpoint error of a change that bends steadily (x^2 on
  [0, 1]). An interval's estimated error is the largest of these.
- Width. The error summed over the directions an interval stands for is its width times its error, so no
  region is starved because its ends happen to look alike (the paper's velvet: two samples for t < 0).
- The uniform lattice first. Half of the budget goes to the uniform points for this n, coarse to fine, so
  the whole range is covered early (a scan stopped early is still useful) and no change wider than the
  lattice spacing can hide. Later splits also land on unused lattice points while an interval has one.
  Splitting past the lattice must promise KAPPA times the gain of the best lattice point, because a
  lattice point also insures against what no sample has seen yet; where nothing stands out, the plan is
  the uniform one.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Grid
from btfscan.imaging import Image, Windowed, block_mean, dissimilarity, luminance, tone_map, windowed
from btfscan.sampling.base import LineSampler
from btfscan.sampling.uniform import uniform_indices

THUMBNAIL = 128  # pixels on the short side of the thumbnail that decisions are made on
SEED_FRACTION = 0.5  # share of n placed on the uniform lattice before any adaptive choice
KAPPA = 3.0  # how much more a split past the lattice must promise than the best lattice point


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
    width x estimated interpolation error of the displayed luminance."""

    def __init__(self, grid: Grid, n: int) -> None:
        super().__init__(grid, n)
        self.lattice = uniform_indices(self.steps, self.n)
        self.on_lattice = set(self.lattice)
        self.seed = coarse_to_fine(self.lattice)[: max(min(2, self.n), math.ceil(self.n * SEED_FRACTION))]
        self._white = 0.0
        self._shown: dict[int, Windowed] = {}
        self._cache: dict[tuple[int, int, int], float] = {}  # (a, a, b): difference; (a, m, b): departure

    def feature(self, image: Image) -> Thumb:
        y = luminance(image)
        thumb = block_mean(y, max(1, min(y.shape) // THUMBNAIL))
        return Thumb(thumb, float(np.percentile(thumb, 99.5)))

    def next_index(self) -> int | None:
        for k in self.seed:
            if k not in self.features:
                return k
        told = self.told
        if self._white == 0.0:
            # the display is exposed for the seed, as an operator sets exposure from a preview scan: it
            # stays fixed from here on, so no cached comparison ever goes stale (a later, brighter sample
            # saturates, as it would on that display)
            white = max(self.features[k].white for k in self.seed)
            self._white = white if white > 0 else 1.0
        departure = [0.0] + [self._departure(*told[j - 1 : j + 2]) for j in range(1, len(told) - 1)] + [0.0]
        best: tuple[float, int] | None = None
        for i, (a, b) in enumerate(itertools.pairwise(told)):
            if b - a < 2:
                continue
            difference = self._difference(a, b)
            error = max(departure[i], departure[i + 1], 0.25 * difference)
            split = self._split(a, b)
            loss = (b - a) * error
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

    def _display(self, k: int) -> Windowed:
        if k not in self._shown:
            self._shown[k] = windowed(tone_map(self.features[k].y, self._white))
        return self._shown[k]

    def _difference(self, a: int, b: int) -> float:
        """Perceptual difference between two samples as displayed (memoised for the current white)."""
        key = (a, a, b)
        if key not in self._cache:
            self._cache[key] = dissimilarity(self._display(a), self._display(b))
        return self._cache[key]

    def _departure(self, a: int, m: int, b: int) -> float:
        """How far sample m, as displayed, departs from the interpolation of its neighbours a and b."""
        key = (a, m, b)
        if key not in self._cache:
            w = (m - a) / (b - a)
            # interpolation happens on linear radiance, as in rendering; only the result is tone-mapped
            predicted = (1.0 - w) * self.features[a].y + w * self.features[b].y
            self._cache[key] = dissimilarity(self._display(m), windowed(tone_map(predicted, self._white)))
        return self._cache[key]
