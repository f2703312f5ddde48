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
- `adaptive`: the paper's splits, each scored by the difference it splits times the learned prior's
  uncertainty at the split point (the standard deviation of its encoded value given every pair taken,
  `PriorDesign`): a split the prior can already predict from the pairs taken elsewhere is worth less than
  one it cannot, and a difference the photographs show is what makes a split worth taking at all. The prior
  thus decides where the rig looks among the places the images say change; alone (an optimal design from the
  prior's basis without the images) it did worse than uniform (docs/results/strategies.md). Where the shipped
  prior does not cover the plan, every weight is 1: the paper's rule.

Every sampler's state is the set told (a fresh one told the same samples asks the same point), it never asks
a point twice, and every point it asks is on the plan. What a sampler keeps of an image is its mean
luminance, so memory grows with n, not with the image size.
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Direction, Grid, Point
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image, mean_luminance
from btfscan.reconstruction.prior import PriorError, shipped

SEED_LIGHTS = 3  # lights per view before any is placed by its images: the fewest that span a triangle
NEIGHBOURS = 4  # told lights a light's estimate looks at: 2 per dimension of the light sphere, as in 1-D
DESIGN_ALPHA = 0.01  # the prior strength the design ranks pairs at: one of the fit's ALPHAS, not tuned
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
        self.view_of = np.empty(len(plan.pairs), dtype=np.intp)  # plan position -> its view
        for v, ks in enumerate(self.view_points):
            self.view_of[ks] = v
        self._told_by_view: dict[int, list[int]] = {}  # view -> its told plan positions, ascending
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
        bisect.insort(self._told_by_view.setdefault(int(self.view_of[k]), []), k)

    @abstractmethod
    def next_point(self) -> int | None:
        """The next plan position (not told or reserved), or None if the strategy has nothing left to take."""

    def told_in(self, view: int) -> list[int]:
        """The view's told plan positions, ascending."""
        return list(self._told_by_view.get(view, ()))

    def reserved_in(self, view: int) -> list[int]:
        return sorted(k for k in self.reserved if self.view_of[k] == view)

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

    def covers_layout(self, measured: Iterable[int]) -> bool:
        """Whether every view of the layout has one of the plan positions `measured`. Before that, most of the
        sphere lies in views no measured pair shows, which a cross-validation over the measured pairs cannot
        see: its estimate is optimistic, and a scan with a quality target does not stop on it."""
        seen = {int(self.view_of[k]) for k in measured}
        return all(v in seen for v in self.layout.views)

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


class AdaptiveHemisphere(PaperHemisphere):
    """The paper's splits, each weighted by how unsure the learned prior is there (module docstring)."""

    def __init__(self, plan: HemispherePlan, n: int) -> None:
        super().__init__(plan, n)
        self.design = PriorDesign.of(plan)
        self._splits: dict[tuple[int, int], list[tuple[float, int]]] = {}  # per view and told set

    def tell(self, point: Point, image: Image) -> None:
        super().tell(point, image)
        if self.design is not None:
            self.design.add(point[0])

    def next_point(self) -> int | None:
        seed = self.seed_point(SEED_LIGHTS)
        if seed is not None:
            return seed
        candidates = [
            (d, k)
            for v, room in self.room().items()
            if room > 0
            for d, k in self.splits_in(v)
            if k not in self.reserved
        ]
        if not candidates:
            return self.seed_point(len(self.light_vectors))  # nothing left to split: fill the budget stratified
        points = [k for _, k in candidates]
        weight = self.design.spread(points, sorted(self.reserved)) if self.design is not None else np.ones(len(points))
        score = np.array([d for d, _ in candidates]) * np.sqrt(np.maximum(weight, 0.0))
        best = np.flatnonzero(score >= score.max() - TIE * max(float(score.max()), 1.0))
        return min(points[i] for i in best)  # ties: the smallest plan position

    def splits_in(self, view: int) -> list[tuple[float, int]]:
        """Every split the paper's rule could make among the view's told lights: (largest difference it splits,
        plan position); a batch's reserved points are left out by the caller (the prior's weight is low next to
        them), so the splits change only when the told set does."""
        told = self.told_in(view)
        key = (view, len(told))  # within one sampler's life, that names the set
        if key not in self._splits:
            self._splits[key] = self._all_splits(told, view)
        return self._splits[key]

    def _all_splits(self, told: list[int], view: int) -> list[tuple[float, int]]:
        free = [int(k) for k in self.view_points[view] if int(k) not in self.told]
        if not free or len(told) < 2:
            return []
        tv, fv = self.light_vectors[told], self.light_vectors[free]
        near = np.argsort(-(tv @ tv.T), axis=1, kind="stable")[:, 1 : NEIGHBOURS + 1]
        best: dict[int, float] = {}
        for i, a in enumerate(told):
            for j in (int(j) for j in near[i]):
                middle = (tv[i] + tv[j]) / np.linalg.norm(tv[i] + tv[j])
                at = int(np.argmax(fv @ middle))
                if float(_angle(fv[at : at + 1], middle)[0]) < 0.5 * float(_angle(tv[i : i + 1], tv[j])[0]):
                    d = abs(self.told[a] - self.told[told[j]])
                    best[free[at]] = max(best.get(free[at], -1.0), d)
        return [(d, k) for k, d in sorted(best.items())]


class PriorDesign:
    """How much a pair's image is still unknown to the learned prior, given the pairs taken: the posterior
    variance b^T (A^T A + alpha R)^-1 b of its encoded value (`reconstruction.prior`), at a fixed DESIGN_ALPHA
    (the fit chooses its own per scan from the images; the design only ranks pairs). A^T A is kept as a sum over
    the pairs told, so a decision costs one (K + 1)-square inverse and a product per candidate."""

    def __init__(self, rows: NDArray[np.float64], penalty: NDArray[np.float64]) -> None:
        self.rows = rows  # (pairs, K + 1): 1 and the basis at each plan pair
        self.penalty = np.diag(DESIGN_ALPHA * penalty + 1e-9)  # 1e-9: defined before any pair is taken
        self.gram = np.zeros_like(self.penalty)

    @staticmethod
    def of(plan: HemispherePlan) -> PriorDesign | None:
        """The design for the shipped prior, or None if it does not cover the plan (then the paper's rule)."""
        try:
            prior = shipped()
            rows = prior.rows_for(plan)
        except PriorError:
            return None
        b = np.concatenate([np.ones((len(rows), 1)), prior.basis[rows].astype(np.float64)], axis=1)
        return PriorDesign(b, np.concatenate([[0.0], 1.0 / np.maximum(prior.variance.astype(np.float64), 1e-12)]))

    def add(self, k: int) -> None:
        self.gram += np.outer(self.rows[k], self.rows[k])

    def spread(self, candidates: list[int], reserved: list[int]) -> NDArray[np.float64]:
        """The posterior variance at each candidate, the reserved pairs taken as told."""
        extra = self.rows[reserved]
        inverse = np.linalg.inv(self.gram + extra.T @ extra + self.penalty)
        b = self.rows[candidates]
        return np.asarray(((b @ inverse) * b).sum(axis=1))


HEMISPHERE_STRATEGIES: dict[str, Callable[[HemispherePlan, int], HemisphereSampler]] = {
    "adaptive": AdaptiveHemisphere,
    "paper": PaperHemisphere,
    "uniform": UniformHemisphere,
}
