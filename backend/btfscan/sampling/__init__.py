"""Sampling strategies behind one ask/tell interface, selectable by name.

`make_sampler(name, grid, n)` builds one; see `base.Sampler` for the contract.
"""

from __future__ import annotations

from collections.abc import Callable

from btfscan.geometry import Grid
from btfscan.sampling.adaptive import AdaptiveSampler
from btfscan.sampling.base import LineSampler, Sampler
from btfscan.sampling.paper import PaperSampler
from btfscan.sampling.uniform import UniformSampler, uniform_indices

__all__ = ["DEFAULT", "STRATEGIES", "LineSampler", "Sampler", "make_sampler", "uniform_indices"]

STRATEGIES: dict[str, Callable[[Grid, int], Sampler]] = {
    "adaptive": AdaptiveSampler,
    "paper": PaperSampler,
    "uniform": UniformSampler,
}
DEFAULT = "adaptive"


def make_sampler(name: str, grid: Grid, n: int) -> Sampler:
    """A fresh sampler of strategy `name` that will take at most n samples on `grid`."""
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; known: {', '.join(sorted(STRATEGIES))}")
    return STRATEGIES[name](grid, n)
