"""Sampling strategies behind one ask/tell interface, selectable by name.

`make_sampler(name, grid, n)` builds one for a 1-D path or list; `sampler_for(name, plan, n)` also takes a
hemisphere plan (the 4-D strategies of `sampling.hemisphere`, same names); see `base.Sampler` for the contract.
"""

from __future__ import annotations

from collections.abc import Callable

from btfscan.geometry import Grid
from btfscan.hemisphere import HemispherePlan
from btfscan.sampling.adaptive import AdaptiveSampler
from btfscan.sampling.base import LineSampler, Sampler
from btfscan.sampling.hemisphere import HEMISPHERE_STRATEGIES
from btfscan.sampling.paper import PaperSampler
from btfscan.sampling.uniform import UniformSampler, uniform_indices

__all__ = ["DEFAULT", "STRATEGIES", "LineSampler", "Sampler", "make_sampler", "sampler_for", "uniform_indices"]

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


def sampler_for(name: str, plan: object, n: int) -> Sampler:
    """A fresh sampler of strategy `name` for `plan`: the 4-D one on a hemisphere plan, else the 1-D one."""
    if isinstance(plan, HemispherePlan):
        if name not in HEMISPHERE_STRATEGIES:
            raise ValueError(f"unknown strategy {name!r}; known: {', '.join(sorted(HEMISPHERE_STRATEGIES))}")
        return HEMISPHERE_STRATEGIES[name](plan, n)
    grid = getattr(plan, "grid", None)
    if not isinstance(grid, Grid):
        raise TypeError(f"not a plan: {plan!r}")
    return make_sampler(name, grid, n)
