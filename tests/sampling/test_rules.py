"""The `uniform` and `paper` strategies follow their stated rules exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from btfscan.geometry import Axis, Grid, InPlanePath
from btfscan.sampling import make_sampler, uniform_indices


def flat(value: float) -> np.ndarray:
    """A 4x4 grey image whose luminance is `value` (Rec. 709 weights sum to 1)."""
    return np.full((4, 4, 3), value, dtype=np.float32)


def order(strategy: str, grid: Grid, n: int, f) -> list[int]:  # type: ignore[no-untyped-def]
    sampler = make_sampler(strategy, grid, n)
    out: list[int] = []
    while (p := sampler.ask()) is not None:
        sampler.tell(p, flat(f(p[0])))
        out.append(p[0])
    return out


@pytest.mark.parametrize("n", [2, 3, 10, 30, 60, 159])
def test_uniform_matches_the_formula_on_the_paper_path(n: int) -> None:
    path = InPlanePath()
    ts = [path.t((k,)) for k in order("uniform", path.grid, n, lambda k: 0.0)]
    start, stop, res = path.start, path.stop, path.resolution
    expected = [start + res * math.floor(i * (stop - start) / ((n - 1) * res) + 0.5) for i in range(n)]
    assert ts == expected


def test_uniform_of_30_on_the_paper_path() -> None:
    ks = uniform_indices(158, 30)
    assert ks[:5] == [0, 5, 11, 16, 22]
    assert ks[-1] == 158
    assert len(set(ks)) == 30


def test_uniform_clamps_n_to_the_grid() -> None:
    grid = Grid((Axis(0, 4, 1),))
    assert order("uniform", grid, 50, lambda k: 0.0) == [0, 1, 2, 3, 4]


def test_paper_on_a_hand_worked_edge() -> None:
    """Like the paper's Figure 2: the samples close in on where the value jumps (between 9 and 10).

    0 and 16 first; (0,16) differs -> 8 (value 0); (8,16) differs -> 12 (value 1); (8,12) -> 10;
    (8,10) -> 9; with n = 6 it stops there.
    """
    grid = Grid((Axis(0, 16, 1),))
    assert order("paper", grid, 6, lambda k: 1.0 if k >= 10 else 0.0) == [0, 16, 8, 12, 10, 9]


def test_paper_breaks_ties_towards_the_smallest_start_and_stops_when_nothing_splits() -> None:
    grid = Grid((Axis(0, 8, 1),))
    # on a line every pair of equal width differs equally, so it bisects left to right, coarse to fine
    assert order("paper", grid, 100, lambda k: float(k)) == [0, 8, 4, 2, 6, 1, 3, 5, 7]
    # a flat scene: all differences are 0; still bisects until the resolution limit, then stops
    assert sorted(order("paper", grid, 100, lambda k: 0.5)) == list(range(9))


def test_paper_splits_at_the_lower_grid_midpoint() -> None:
    grid = Grid((Axis(0, 5, 1),))
    assert order("paper", grid, 3, lambda k: float(k)) == [0, 5, 2]
