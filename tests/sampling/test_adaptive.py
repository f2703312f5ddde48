"""The adaptive strategy's parts: its seed, its coarse-to-fine order, and where it spends samples."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from btfscan.geometry import Axis, Grid
from btfscan.sampling import make_sampler
from btfscan.sampling.adaptive import AdaptiveSampler, coarse_to_fine

GRID = Grid((Axis(-79, 79, 1),))


def reference_order(points: list[int]) -> list[int]:
    """The definition, quadratic: each next point the farthest from those before (ties: the smallest)."""
    if len(points) <= 2:
        return list(points)
    order, rest = [points[0], points[-1]], points[1:-1]
    while rest:
        gaps = [min(abs(c - p) for c in order) for p in rest]
        order.append(rest.pop(gaps.index(max(gaps))))
    return order


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-500, 500), min_size=0, max_size=60, unique=True))
def test_coarse_to_fine_keeps_its_definition(points: list[int]) -> None:
    points.sort()
    assert coarse_to_fine(points) == reference_order(points)


def test_the_seed_grows_with_n() -> None:
    sizes = {n: len(AdaptiveSampler(GRID, n).seed) for n in (1, 2, 3, 10, 20, 30, 60, 159)}
    assert sizes == {1: 1, 2: 2, 3: 3, 10: 3, 20: 4, 30: 9, 60: 30, 159: 79}


def plan(images: dict[int, np.ndarray], strategy: str, n: int) -> list[int]:
    sampler = make_sampler(strategy, GRID, n)
    taken = []
    while (point := sampler.ask()) is not None:
        sampler.tell(point, images[point[0]])
        taken.append(point[0])
    return sorted(taken)


def scene(brightness: np.ndarray, texture_seed: int = 0) -> dict[int, np.ndarray]:
    texture = np.random.default_rng(texture_seed).uniform(0.5, 1.5, (16, 16, 1)).astype(np.float32)
    return {k: np.repeat(texture * np.float32(b), 3, axis=2) for k, b in enumerate(brightness)}


def test_where_nothing_changes_the_samples_spread_evenly() -> None:
    taken = plan(scene(np.full(159, 0.2)), "adaptive", 30)
    assert len(taken) == 30
    assert max(np.diff(taken)) <= 2 * 158 / 29  # never more than twice the uniform spacing


def test_a_narrow_highlight_draws_the_samples_the_uniform_plan_spreads() -> None:
    t = np.arange(-79, 80)
    highlight = 0.02 + np.exp(-0.5 * ((t - 23) / 2.5) ** 2)  # a 6-degree-wide peak off the middle
    images = scene(highlight)
    near = {s: sum(abs(k - 79 - 23) <= 6 for k in plan(images, s, 20)) for s in ("adaptive", "uniform")}
    assert near["adaptive"] >= 3 * near["uniform"], near


def test_a_travelling_glint_is_sampled_though_the_mean_stays_put() -> None:
    """A bright spot crossing the picture between t = -40 and -20, mean luminance constant: the paper's
    rule cannot see it; the adaptive strategy spends samples there."""
    images = {}
    for k in range(159):
        t = k - 79
        im = np.full((16, 16, 3), 0.1, np.float32)
        if -40 <= t <= -20:
            x = int((t + 40) / 20 * 15)
            im[:, :, :] = 0.1 - 1.0 / 256  # the spot's light taken from the rest: the mean does not move
            im[8, x, :] += 1.0
        images[k] = im
    inside = {s: sum(-40 <= k - 79 <= -20 for k in plan(images, s, 20)) for s in ("adaptive", "paper")}
    assert inside["adaptive"] >= inside["paper"] + 3, inside


def test_a_black_scan_still_spreads_its_samples() -> None:
    """Nothing to see (a closed shutter, a black sample): no division by a zero white, and even coverage."""
    taken = plan({k: np.zeros((16, 16, 3), np.float32) for k in range(159)}, "adaptive", 20)
    assert len(taken) == 20
    assert max(np.diff(taken)) <= 2 * 158 / 19
