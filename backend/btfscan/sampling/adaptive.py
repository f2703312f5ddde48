"""The default strategy: a small uniform seed, then each sample where linear interpolation of the images is
estimated to be most wrong over the widest stretch of directions.

Why each part is there (designed on the family's seeds 0-399 of the design range 0-999, never on the
report seeds 1000-1199; nothing here is fitted to a material, and each constant says where it comes from):

- Displayed images. Each image is kept as a luminance thumbnail (THUMBNAIL px) and compared as a display
  shows it: white at the brightest P99.5 told so far (rounded up to a quarter stop, WHITE_STEPS, so the
  white moves a bounded number of times in a scan, and every value cached under one white stays valid),
  gamma 2.2. Distances are RMS differences of those displays: they grow with the interpolation error in
  proportion (a blend half-way between two images is half as far from each), which the model below needs,
  and they are cheap enough to keep every decision in milliseconds.
- Measured interpolation error. For each told sample m with neighbours p < m < q, its departure D(m) is the
  distance between m and the interpolation of p and q at m (done on linear radiance, as a renderer does):
  the error a scan without m would have had there, measured.
- Two ways an interval (a, b) can be wrong inside, and it is as wrong as the worse of them:
  - it bends: a change that bends steadily has departure (m - p)(q - m) f''/2 at m and midpoint error
    (b - a)^2 f''/8 over (a, b), so the curvature measured at a and at b is carried over to (a, b)'s width;
  - it hides a step: the endpoints differ by Delta(a, b), and a change that is step-like here leaves an
    error of the same order inside. How step-like the material is near (a, b) is itself measured, as
    D(m) / Delta(p, q) at its endpoints: a smooth change scores near 0 (the blend is right), a glint that
    jumps across the picture near 1/2. So the estimate corrects itself with every sample: where the
    measured departures stay small, big differences between neighbours stop attracting samples.
- Width. An interval stands for its width of directions, so its loss is width x error, and the interval
  with the largest loss is split at its midpoint. (Weighting by the projected width |sin t_b - sin t_a|,
  as foreshortening would suggest, was tried and is worse on the design seeds: it starves the grazing
  ends, where appearance changes fastest, by shadowing, Fresnel and sheen, more than foreshortening saves.)
- A seed that grows with n. The seed is the uniform lattice of s = n^2 / SEED_SCALE points (at least 3,
  at most n / 2), coarse to fine. With few samples, coverage cannot buy much and finding the change is
  everything (n = 10: 3 seed points); with many, a uniform half insures against changes narrower than the
  seed spacing that no estimate can see (n = 60: 30, the old lattice seed). SEED_SCALE = 100 makes the
  crossover at the paper's n = 30 (9 of 30 seed points, the lattice spacing then about 20 degrees, the
  width of a matte highlight).

Decisions are incremental: a told sample changes the estimates of at most four intervals, which sit in a
heap (stale entries skipped), so each decision costs a few thumbnail comparisons and O(log n) heap work;
when the white moves, the estimates are rebuilt (at most once per quarter stop of dynamic range).
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Grid
from btfscan.imaging import DISPLAY_GAMMA, Image, block_mean, luminance
from btfscan.sampling.base import LineSampler
from btfscan.sampling.uniform import uniform_indices

THUMBNAIL = 128  # pixels on the short side of the thumbnail that decisions are made on
SEED_SCALE = 100.0  # seed size s = n^2 / SEED_SCALE (see the module docstring)
WHITE_STEPS = 4  # the display white is rounded up to 1/WHITE_STEPS of a stop
TIE = 1e-12  # an error floor that orders intervals without any measured change, far below any that has one


@dataclass(frozen=True)
class Thumb:
    y: NDArray[np.float32]  # linear luminance, block-averaged
    white: float  # its P99.5


def coarse_to_fine(points: list[int]) -> list[int]:
    """Order sorted points so each next one is the farthest from those before (ties: the smallest).

    The ends first; then, repeatedly, from the gap between chosen points whose best point is farthest from
    both ends of the gap, the point nearest its middle. A heap of gaps makes it O(n log n).
    """
    if len(points) <= 2:
        return list(points)
    order = [points[0], points[-1]]
    heap: list[tuple[int, int, int, int]] = []  # (-distance, point, i, j): best point of the gap (i, j)

    def push(i: int, j: int) -> None:
        if j - i < 2:
            return
        middle = (points[i] + points[j]) / 2
        k = bisect.bisect_left(points, middle, i + 1, j)  # the candidates nearest the middle: k - 1 and k
        best = max(
            (c for c in (k - 1, k) if i < c < j),
            key=lambda c: (min(points[c] - points[i], points[j] - points[c]), -points[c]),
        )
        heapq.heappush(heap, (-min(points[best] - points[i], points[j] - points[best]), points[best], i, j))
        # the pair (distance, -point) is maximal at `best`; ties go to the smaller point

    push(0, len(points) - 1)
    index = {p: i for i, p in enumerate(points)}
    while heap:
        _, p, i, j = heapq.heappop(heap)
        order.append(p)
        push(i, index[p])
        push(index[p], j)
    return order


class AdaptiveSampler(LineSampler[Thumb]):
    """Uniform seed of n^2 / 100 points (3..n/2), coarse to fine; then split the interval with the largest
    width x estimated interpolation error of the displayed luminance."""

    def __init__(self, grid: Grid, n: int) -> None:
        super().__init__(grid, n)
        size = max(min(3, self.n), min(self.n // 2, round(self.n * self.n / SEED_SCALE)))
        self.seed = coarse_to_fine(uniform_indices(self.steps, size))
        self._next_seed = 0
        self._sorted: list[int] = []
        self._brightest = 0.0  # the largest P99.5 told
        self._white = 0.0
        self._shown: dict[int, NDArray[np.float32]] = {}
        self._delta: dict[tuple[int, int], float] = {}
        self._curvature: dict[int, float] = {}  # told sample -> departure / ((m - p)(q - m)) x 2
        self._steplike: dict[int, float] = {}  # told sample -> departure / Delta(p, q)
        self._loss: dict[tuple[int, int], float] = {}  # current intervals that can be split
        self._heap: list[tuple[float, int, int]] = []

    def feature(self, image: Image) -> Thumb:
        y = luminance(image)
        thumb = block_mean(y, max(1, min(y.shape) // THUMBNAIL))
        return Thumb(thumb, float(np.percentile(thumb, 99.5)))

    def tell(self, point: tuple[int, ...], image: Image) -> None:
        super().tell(point, image)
        (m,) = point
        bisect.insort(self._sorted, m)
        self._brightest = max(self._brightest, self.features[m].white)
        white = _rounded_white(self._brightest)
        if white != self._white:  # every display changes: estimate everything again under the new white
            self._white = white
            self._shown.clear()
            self._delta.clear()
            self._rebuild()
            return
        i = bisect.bisect_left(self._sorted, m)
        near = self._sorted[max(i - 1, 0) : i + 2]  # m and its neighbours: their triples changed
        for k in near:
            self._estimate_at(k)
        left = self._sorted[max(i - 2, 0) : i + 3]  # the intervals touching them
        if 0 < i < len(self._sorted) - 1:
            self._loss.pop((self._sorted[i - 1], self._sorted[i + 1]), None)  # the interval m split
        for a, b in itertools.pairwise(left):
            self._update(a, b)

    def next_index(self) -> int | None:
        while self._next_seed < len(self.seed):
            k = self.seed[self._next_seed]
            if k not in self.features:
                return k
            self._next_seed += 1
        while self._heap:
            negative, a, b = self._heap[0]
            if self._loss.get((a, b)) == -negative:
                return a + (b - a) // 2
            heapq.heappop(self._heap)  # stale: the interval was split or its estimate changed
        return None

    def _rebuild(self) -> None:
        self._curvature.clear()
        self._steplike.clear()
        self._loss.clear()
        self._heap.clear()
        for k in self._sorted:
            self._estimate_at(k)
        for a, b in itertools.pairwise(self._sorted):
            self._update(a, b)

    def _estimate_at(self, m: int) -> None:
        """Departure of m from its neighbours' interpolation, as curvature and as step-likeness."""
        i = bisect.bisect_left(self._sorted, m)
        if i == 0 or i == len(self._sorted) - 1:
            self._curvature.pop(m, None)
            self._steplike.pop(m, None)
            return
        p, q = self._sorted[i - 1], self._sorted[i + 1]
        w = (m - p) / (q - p)
        predicted = self._display((1.0 - w) * self.features[p].y + w * self.features[q].y)
        departure = _rms(self._shown_at(m), predicted)
        self._curvature[m] = 2.0 * departure / ((m - p) * (q - m))
        delta = self._difference(p, q)
        self._steplike[m] = departure / delta if delta > 0 else 0.0

    def _update(self, a: int, b: int) -> None:
        """The loss of interval (a, b): width x the worse of its two error estimates."""
        if b - a < 2:
            return
        bends = (b - a) ** 2 / 8.0 * max(self._curvature.get(a, 0.0), self._curvature.get(b, 0.0))
        steps = max(self._steplike.get(a, 0.0), self._steplike.get(b, 0.0)) * self._difference(a, b)
        # where nothing changes at all, the widest interval goes first (as uniform sampling would)
        loss = (b - a) * (max(bends, steps) + TIE)
        self._loss[(a, b)] = loss
        heapq.heappush(self._heap, (-loss, a, b))  # ties: the smallest a first

    def _display(self, y: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.asarray(np.clip(y / self._white, 0.0, 1.0) ** (1.0 / DISPLAY_GAMMA), dtype=np.float32)

    def _shown_at(self, k: int) -> NDArray[np.float32]:
        if k not in self._shown:
            self._shown[k] = self._display(self.features[k].y)
        return self._shown[k]

    def _difference(self, a: int, b: int) -> float:
        if (a, b) not in self._delta:
            self._delta[(a, b)] = _rms(self._shown_at(a), self._shown_at(b))
        return self._delta[(a, b)]


def _rounded_white(white: float) -> float:
    """The display white: `white` rounded up to a quarter stop (1.0 for a black image)."""
    if not white > 0:
        return 1.0
    return float(2.0 ** (math.ceil(WHITE_STEPS * math.log2(white)) / WHITE_STEPS))


def _rms(x: NDArray[np.float32], y: NDArray[np.float32]) -> float:
    return float(np.sqrt(np.mean(np.square(x - y, dtype=np.float32), dtype=np.float64)))
