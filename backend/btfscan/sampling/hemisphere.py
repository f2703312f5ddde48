"""Samplers over a hemisphere plan (4-D: light and view), behind the same ask/tell contract as the 1-D ones.

The renderer's interpolation (`reconstruction.interpolate`) blends views first and then, within each view, the
lights sampled with it. That fixes what a good set of n samples looks like: a subset of V views, each with
its own lights, and not n pairs scattered over the 4-D product (a view with one or two lights is constant in
the light). The error of such a set is the views' interpolation error plus the lights', which fall with the
spacing of V views and of n / V lights per view; for light and view sets of the same size they balance at
V = sqrt(n) (in general V = sqrt(n * |views| / |lights|)). All three strategies share that layout and the
choice of views (farthest-point on the view set, from the normal); they differ in the lights:

- `uniform`: each view's lights farthest-point (stratified), views in turn;
- `paper`: the paper's rule on each view's light sphere: first a stratified seed of SEED_LIGHTS, then split
  the neighbouring pair of told lights (each told light's NEIGHBOURS nearest) whose mean luminances differ
  most, at the plan light nearest their midpoint, over all views at once;
- `adaptive`: the 1-D design carried to the light sphere. After the seed, each untold light c of a chosen
  view is scored by the solid angle it stands for (r(c)^2, r = angle to the nearest told light) times the
  interpolation error expected there: the largest display difference among its nearest told lights, times
  how step-like the appearance has proven near them. Step-likeness is measured on each told sample m: its
  departure from the blend of its nearest told lights as they were before m, over their difference; so each
  new sample checks the estimate and corrects it (where blends turn out right, differences stop attracting
  samples). Features are luminance thumbnails (THUMBNAIL px), compared as displayed (white at the largest
  P99.5 told, rounded to a quarter stop; gamma 2.2), as the 1-D adaptive does.

Every sampler's state is the set told (a fresh one told the same samples asks the same point), it never asks
a point twice, and every point it asks is on the plan. Features are thumbnails, not images, so memory grows
with n, not with the image size.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Direction, Grid, Point
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import DISPLAY_GAMMA, Image, block_mean, luminance, mean_luminance

THUMBNAIL = 16  # pixels on the short side of the thumbnails the adaptive choice compares
SEED_LIGHTS = 3  # lights per view before any is placed by its images: the fewest that span a triangle
NEIGHBOURS = 4  # told lights a light's estimate looks at: 2 per dimension of the light sphere, as in 1-D
WHITE_STEPS = 4
TIE = 1e-12


def farthest_first(vectors: NDArray[np.float64]) -> list[int]:
    """Indices of unit vectors in farthest-point order from the one nearest +z (ties: the smallest index)."""
    if len(vectors) == 0:
        return []
    order = [int(np.argmax(vectors[:, 2] > vectors[:, 2].max() - 1e-12))]
    gap = _angle(vectors, vectors[order[0]])
    gap[order[0]] = -1.0
    for _ in range(len(vectors) - 1):
        k = int(np.argmax(gap))
        order.append(k)
        gap = np.minimum(gap, _angle(vectors, vectors[k]))
        gap[order] = -1.0
    return order


def _angle(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(np.arccos(np.clip(a @ b, -1.0, 1.0)))


@dataclass(frozen=True)
class Layout:
    """The views a scan of n samples uses, in order, and how many lights each gets."""

    views: tuple[int, ...]  # indices into the plan's distinct views
    budget: tuple[int, ...]  # lights per chosen view, same order


class HemisphereSampler(ABC):
    """What the three strategies share: the plan's views and lights, the layout, and the told set."""

    def __init__(self, plan: HemispherePlan, n: int) -> None:
        if n < 1:
            raise ValueError(f"n must be at least 1, got {n}")
        self.plan = plan
        self.grid: Grid = plan.grid
        self.n = min(n, len(plan.pairs))
        views: dict[Direction, list[int]] = {}
        for k, (_, view) in enumerate(plan.pairs):
            views.setdefault(view, []).append(k)
        self.view_dirs = list(views)
        self.view_points = [np.array(ks) for ks in views.values()]  # per view: plan positions, plan order
        self.light_vectors = np.array([light.vector() for light, _ in plan.pairs])
        self.layout = self._layout()
        self.told: dict[int, float] = {}  # plan position -> mean luminance
        self.reserved: set[int] = set()  # while a batch is chosen: its points so far, taken as told without news
        self._fps: dict[int, list[int]] = {}  # view -> its plan positions, lights farthest-first

    def _layout(self) -> Layout:
        vv = np.array([v.vector() for v in self.view_dirs])
        lights = len(self.plan.lights.directions)
        wanted = round(math.sqrt(self.n * len(self.view_dirs) / max(lights, 1)))
        count = min(len(self.view_dirs), max(1, wanted))
        order = farthest_first(vv)
        budget = [0] * len(order)
        left = self.n
        while left > 0:  # deal the n samples out over the first `count` views, then any view with room left
            gave = False
            for i, v in enumerate(order):
                if i >= count and gave:
                    break
                if left > 0 and budget[i] < len(self.view_points[v]):
                    budget[i] += 1
                    left -= 1
                    gave = True
            if not gave:
                break
        used = [i for i, b in enumerate(budget) if b > 0]
        return Layout(tuple(order[i] for i in used), tuple(budget[i] for i in used))

    def ask(self) -> Point | None:
        batch = self.ask_batch(1)
        return batch[0] if batch else None

    def ask_batch(self, k: int, pending: Sequence[Point] = ()) -> list[Point]:
        """The next k points (fewer at the end): each chosen as if the ones before it had been told and had
        brought no news. `pending`: points asked but not told yet (being measured), taken as told likewise.
        The caller may visit them in any order (`rig.travel`); the set does not depend on it."""
        out: list[Point] = []
        self.reserved = {q for (q,) in pending}
        if self.reserved & set(self.told):
            raise ValueError(f"pending points {sorted(self.reserved & set(self.told))} were told already")
        try:
            while len(out) < k and len(self.told) + len(self.reserved) < self.n:
                p = self.next_point()
                if p is None:
                    break
                if p in self.told or p in self.reserved or not 0 <= p < len(self.plan.pairs):
                    raise AssertionError(f"{type(self).__name__} chose an invalid point {p}")
                self.reserved.add(p)
                out.append((p,))
        finally:
            self.reserved = set()
        return out

    def tell(self, point: Point, image: Image) -> None:
        self.grid.check(point)
        (k,) = point
        if k in self.told:
            raise ValueError(f"point {point} was already told")
        self.told[k] = mean_luminance(image)

    @abstractmethod
    def next_point(self) -> int | None:
        """The next plan position (not told or reserved), or None if the strategy has nothing left to take."""

    def told_in(self, view: int) -> list[int]:
        return [int(k) for k in self.view_points[view] if int(k) in self.told]

    def reserved_in(self, view: int) -> list[int]:
        return [int(k) for k in self.view_points[view] if int(k) in self.reserved]

    def free_in(self, view: int) -> list[int]:
        return [int(k) for k in self.view_points[view] if int(k) not in self.told and int(k) not in self.reserved]

    def seed_point(self, count: int) -> int | None:
        """The next light of the first views (in layout order) whose farthest-first lights are not told yet."""
        for v, budget in zip(self.layout.views, self.layout.budget, strict=True):
            for k in self._stratified(v)[: min(count, budget)]:
                if k not in self.told and k not in self.reserved:
                    return k
        return None

    def _stratified(self, view: int) -> list[int]:
        if view not in self._fps:
            points = self.view_points[view]
            self._fps[view] = [int(points[i]) for i in farthest_first(self.light_vectors[points])]
        return self._fps[view]

    def room(self) -> dict[int, int]:
        """Chosen view -> lights it may still take."""
        return {
            v: b - len(self.told_in(v)) - len(self.reserved_in(v))
            for v, b in zip(self.layout.views, self.layout.budget, strict=True)
        }


class UniformHemisphere(HemisphereSampler):
    """The chosen views' lights farthest-point, the views in turn."""

    def next_point(self) -> int | None:
        return self.seed_point(len(self.light_vectors))


class PaperHemisphere(HemisphereSampler):
    """The paper's rule on each chosen view's light sphere (module docstring)."""

    def __init__(self, plan: HemispherePlan, n: int) -> None:
        super().__init__(plan, n)
        self._cache: dict[tuple[int, int, int], tuple[float, int, int] | None] = {}  # per view and state

    def next_point(self) -> int | None:
        seed = self.seed_point(SEED_LIGHTS)
        if seed is not None:
            return seed
        splits = [c for v, room in self.room().items() if room > 0 and (c := self.best_in(v)) is not None]
        best = max(splits, key=lambda c: c[:2], default=None)
        if best is not None:
            return best[2]
        return self.seed_point(len(self.light_vectors))  # nothing left to split: fill the budget stratified

    def best_in(self, view: int) -> tuple[float, int, int] | None:
        """(difference, -first told light, split point) of the view's best split, cached until it changes."""
        told = self.told_in(view)
        key = (view, len(told), len(self.reserved_in(view)))  # within one sampler's life, that names the sets
        if key not in self._cache:
            self._cache[key] = self._best_split(told, view)
        return self._cache[key]

    def _best_split(self, told: list[int], view: int) -> tuple[float, int, int] | None:
        free = self.free_in(view)
        if not free or len(told) < 2:
            return None
        tv, fv = self.light_vectors[told], self.light_vectors[free]
        near = np.argsort(-(tv @ tv.T), axis=1, kind="stable")[:, 1 : NEIGHBOURS + 1]
        best: tuple[float, int, int] | None = None
        for i, a in enumerate(told):
            for j in (int(j) for j in near[i]):
                b = told[j]
                candidate = (abs(self.told[a] - self.told[b]), -min(a, b))
                if best is not None and candidate <= best[:2]:
                    continue
                middle = (tv[i] + tv[j]) / np.linalg.norm(tv[i] + tv[j])
                at = int(np.argmax(fv @ middle))
                # no nearer the middle than half the pair's own distance: no split (the 1-D rule's b - a >= 2)
                if float(_angle(fv[at : at + 1], middle)[0]) < 0.5 * float(_angle(tv[i : i + 1], tv[j])[0]):
                    best = (*candidate, free[at])
        return best


class AdaptiveHemisphere(HemisphereSampler):
    """Stratified seed per view, then each light where r^2 x expected error is largest (module docstring)."""

    def __init__(self, plan: HemispherePlan, n: int) -> None:
        super().__init__(plan, n)
        self._thumbs: dict[int, NDArray[np.float32]] = {}
        self._brightest = 0.0
        self._scores: dict[tuple[int, int, int, float], tuple[float, int] | None] = {}  # per view and state

    def tell(self, point: Point, image: Image) -> None:
        super().tell(point, image)
        (k,) = point
        y = luminance(image)
        thumb = block_mean(y, max(1, min(y.shape) // THUMBNAIL))
        self._thumbs[k] = thumb
        self._brightest = max(self._brightest, float(np.percentile(thumb, 99.5)))

    def next_point(self) -> int | None:
        seed = self.seed_point(SEED_LIGHTS)
        if seed is not None:
            return seed
        white = _rounded_white(self._brightest)
        best: tuple[float, int] | None = None
        for v, room in self.room().items():
            if room <= 0:
                continue
            told = self.told_in(v)
            key = (v, len(told), len(self.reserved_in(v)), white)  # within one sampler's life, that names the sets
            if key not in self._scores:
                self._scores[key] = self._best_light(v, told, white)
            c = self._scores[key]
            if c is not None and (best is None or c[0] > best[0] or (c[0] == best[0] and c[1] < best[1])):
                best = c
        return None if best is None else best[1]

    def _best_light(self, view: int, told: list[int], white: float) -> tuple[float, int] | None:
        """(loss, plan position) of the view's untold light with the largest r^2 x expected error."""
        shown = {j: _display(self._thumbs[j], white) for j in told}
        steplike: dict[int, float] = {}
        curvature: dict[int, float] = {}
        for m in told:  # each told light checked against the blend of the others nearest it
            near = self._nearest(m, [j for j in told if j != m])
            if len(near) < 2:
                continue
            miss = _rms(shown[m], _display(self._blend(m, near), white))
            delta = _spread([shown[j] for j in near])
            steplike[m] = miss / delta if delta > 0 else 0.0
            r1, r2 = np.maximum(_angle(self.light_vectors[near[:2]], self.light_vectors[m]), 1e-6)
            curvature[m] = 2.0 * miss / float(r1 * r2)
        best: tuple[float, int] | None = None
        taken = self.light_vectors[told + self.reserved_in(view)]
        for k in self.free_in(view):
            near = self._nearest(k, told)
            r = float(np.min(_angle(taken, self.light_vectors[k])))  # the solid angle it stands for: ~ r^2
            bends = r * r / 2.0 * max((curvature.get(j, 0.0) for j in near), default=0.0)
            steps = max((steplike.get(j, 0.0) for j in near), default=0.0) * _spread([shown[j] for j in near])
            loss = r * r * (max(bends, steps) + TIE)
            if best is None or loss > best[0]:
                best = (loss, k)
        return best

    def _nearest(self, k: int, among: list[int]) -> list[int]:
        vec = self.light_vectors[k]
        return sorted(among, key=lambda j: (-float(self.light_vectors[j] @ vec), j))[:NEIGHBOURS]

    def _blend(self, k: int, near: list[int]) -> NDArray[np.float32]:
        """Inverse-angle weighted blend of the thumbnails of `near` (linear radiance), at plan position k."""
        d = np.maximum(_angle(self.light_vectors[near], self.light_vectors[k]), 1e-6)
        w = (1.0 / d) / (1.0 / d).sum()
        return np.asarray(np.tensordot(w, np.stack([self._thumbs[j] for j in near]), axes=1), dtype=np.float32)


def _display(y: NDArray[np.float32], white: float) -> NDArray[np.float32]:
    return np.asarray(np.clip(y / white, 0.0, 1.0) ** (1.0 / DISPLAY_GAMMA), dtype=np.float32)


def _rms(a: NDArray[np.float32], b: NDArray[np.float32]) -> float:
    return float(np.sqrt(np.mean(np.square(a - b), dtype=np.float64)))


def _spread(shown: list[NDArray[np.float32]]) -> float:
    """The largest display difference between any two of `shown`."""
    return max((_rms(a, b) for i, a in enumerate(shown) for b in shown[i + 1 :]), default=0.0)


def _rounded_white(white: float) -> float:
    if not white > 0:
        return 1.0
    return float(2.0 ** (math.ceil(WHITE_STEPS * math.log2(white)) / WHITE_STEPS))


HEMISPHERE_STRATEGIES: dict[str, Callable[[HemispherePlan, int], HemisphereSampler]] = {
    "adaptive": AdaptiveHemisphere,
    "paper": PaperHemisphere,
    "uniform": UniformHemisphere,
}
