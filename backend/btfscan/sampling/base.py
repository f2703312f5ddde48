"""The ask/tell contract every sampling strategy keeps, and the bookkeeping shared by the 1-D ones.

A sampler's whole state is the set of samples told to it: `ask()` is a pure function of that set, so a
fresh sampler told the stored samples of a crashed scan asks the same next point. No I/O, no clock.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Generic, Protocol, TypeVar

from btfscan.geometry import Grid, Point
from btfscan.imaging import Image

F = TypeVar("F")


class Sampler(Protocol):
    """What the worker depends on; a 4-D sampler implements the same three members."""

    grid: Grid

    def ask(self) -> Point | None:
        """The next grid point to measure, or None when the scan is complete.

        Asking again without telling returns the same point: asking reserves nothing.
        """

    def tell(self, point: Point, image: Image) -> None:
        """Record the image measured at `point` (a grid point not told before)."""


class LineSampler(ABC, Generic[F]):
    """A sampler on a 1-D grid that keeps one cached feature of type F per told image, not the image."""

    def __init__(self, grid: Grid, n: int) -> None:
        if grid.ndim != 1:
            raise ValueError(f"{type(self).__name__} samples a 1-D path; the grid has {grid.ndim} axes")
        if n < 1:
            raise ValueError(f"n must be at least 1, got {n}")
        self.grid = grid
        self.steps = grid.axes[0].steps
        self.n = min(n, self.steps + 1)
        self.features: dict[int, F] = {}

    @property
    def told(self) -> list[int]:
        """Step indices told so far, ascending."""
        return sorted(self.features)

    def tell(self, point: Point, image: Image) -> None:
        self.grid.check(point)
        (k,) = point
        if k in self.features:
            raise ValueError(f"point {point} was already told")
        self.features[k] = self.feature(image)

    def ask(self) -> Point | None:
        if len(self.features) >= self.n:
            return None
        k = self.next_index()
        if k is None:
            return None
        if k in self.features or not 0 <= k <= self.steps:
            raise AssertionError(f"{type(self).__name__} chose an invalid point {k}")
        return (k,)

    @abstractmethod
    def feature(self, image: Image) -> F:
        """What this strategy keeps of an image."""

    @abstractmethod
    def next_index(self) -> int | None:
        """The next step index (not told yet), or None if nothing useful is left."""
