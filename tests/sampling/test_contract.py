"""The ask/tell contract, for every strategy: on the grid, never twice, at most n, resumable, deterministic."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from btfscan.geometry import Axis, Grid, Point
from btfscan.sampling import STRATEGIES, make_sampler


def scene(k: int, seed: int) -> np.ndarray:
    """A small image whose content varies with the grid index in a seed-dependent, non-trivial way."""
    rng = np.random.default_rng(seed)
    freq, phase = rng.uniform(0.05, 0.6), rng.uniform(0, 6)
    pattern = rng.uniform(0.0, 1.0, (8, 8, 3)).astype(np.float32)
    glint = np.zeros((8, 8, 3), np.float32)
    glint[k % 8, (3 * k) % 8] = 5.0 * (k % 3 == 0)
    return (pattern * (1.2 + np.sin(freq * k + phase)) + glint).astype(np.float32)


def run(strategy: str, grid: Grid, n: int, seed: int) -> list[Point]:
    sampler = make_sampler(strategy, grid, n)
    asked: list[Point] = []
    while (point := sampler.ask()) is not None:
        assert grid.contains(point), point
        assert point not in asked, f"{strategy} asked {point} twice"
        assert sampler.ask() == point, "asking again without telling must give the same point"
        sampler.tell(point, scene(point[0], seed))
        asked.append(point)
        assert len(asked) <= n
    return asked


grids = st.builds(
    lambda start, steps, res: Grid((Axis(round(start * res, 6), round((start + steps) * res, 6), res),)),
    st.integers(-100, 20),
    st.integers(1, 80),
    st.sampled_from([1.0, 0.5, 2.0, 0.1]),
)


@pytest.mark.parametrize("strategy", sorted(STRATEGIES))
@settings(max_examples=40, deadline=None)
@given(grid=grids, n=st.integers(1, 90), seed=st.integers(0, 1000))
def test_asks_distinct_grid_points_and_stops_at_n_or_when_exhausted(
    strategy: str, grid: Grid, n: int, seed: int
) -> None:
    asked = run(strategy, grid, n, seed)
    assert len(asked) == min(n, grid.size) or strategy == "paper"
    assert len(asked) <= min(n, grid.size)
    if strategy == "paper":  # stops early only when no interval can be halved any more
        told = sorted(k for (k,) in asked)
        assert len(asked) == min(n, grid.size) or all(b - a < 2 for a, b in itertools.pairwise(told))


@pytest.mark.parametrize("strategy", sorted(STRATEGIES))
@settings(max_examples=40, deadline=None)
@given(grid=grids, n=st.integers(2, 60), seed=st.integers(0, 1000), cut=st.integers(0, 60), data=st.data())
def test_a_fresh_sampler_told_the_same_samples_in_any_order_asks_the_same_next_point(
    strategy: str, grid: Grid, n: int, seed: int, cut: int, data: st.DataObject
) -> None:
    asked = run(strategy, grid, n, seed)
    done = asked[: min(cut, len(asked))]
    original = make_sampler(strategy, grid, n)
    for p in done:
        original.tell(p, scene(p[0], seed))
    resumed = make_sampler(strategy, grid, n)
    for p in data.draw(st.permutations(done)):
        resumed.tell(p, scene(p[0], seed))
    expected = asked[len(done)] if len(done) < len(asked) else None
    assert original.ask() == expected
    assert resumed.ask() == expected


@pytest.mark.parametrize("strategy", sorted(STRATEGIES))
def test_same_inputs_same_plan(strategy: str) -> None:
    grid = Grid((Axis(-79, 79, 1),))
    assert run(strategy, grid, 30, 7) == run(strategy, grid, 30, 7)


@pytest.mark.parametrize("strategy", sorted(STRATEGIES))
def test_telling_a_point_twice_or_off_the_grid_is_an_error(strategy: str) -> None:
    grid = Grid((Axis(0, 10, 1),))
    sampler = make_sampler(strategy, grid, 5)
    image = scene(0, 0)
    sampler.tell((3,), image)
    with pytest.raises(ValueError, match="already told"):
        sampler.tell((3,), image)
    with pytest.raises(ValueError, match="not on the grid"):
        sampler.tell((11,), image)


def test_unknown_strategy_and_bad_n_are_refused() -> None:
    grid = Grid((Axis(0, 10, 1),))
    with pytest.raises(ValueError, match="unknown strategy 'best'; known: adaptive, paper, uniform"):
        make_sampler("best", grid, 5)
    with pytest.raises(ValueError, match="n must be at least 1"):
        make_sampler("uniform", grid, 0)
    with pytest.raises(ValueError, match="1-D path"):
        make_sampler("adaptive", Grid((Axis(0, 10, 1), Axis(0, 10, 1))), 5)
