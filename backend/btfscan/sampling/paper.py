"""The paper's rule: bisect the neighbouring pair whose mean luminances differ most."""

from __future__ import annotations

import itertools

from btfscan.imaging import Image, mean_luminance
from btfscan.sampling.base import LineSampler


class PaperSampler(LineSampler[float]):
    """Start and stop first; then split the adjacent pair (a, b), b - a >= 2 steps, with the largest
    |L(a) - L(b)| (ties: the smallest a) at a + floor((b - a) / 2); L is the image's mean luminance."""

    def feature(self, image: Image) -> float:
        return mean_luminance(image)

    def next_index(self) -> int | None:
        for end in (0, self.steps):
            if end not in self.features:
                return end
        told = self.told
        best: tuple[float, int] | None = None
        for a, b in itertools.pairwise(told):
            if b - a < 2:
                continue
            d = abs(self.features[a] - self.features[b])
            if best is None or d > best[0]:  # strict: the first (smallest a) wins ties
                best = (d, a + (b - a) // 2)
        return None if best is None else best[1]
