"""Uniform sampling: n evenly spaced grid points, left to right."""

from __future__ import annotations

from btfscan.geometry import Grid
from btfscan.imaging import Image
from btfscan.sampling.base import LineSampler


def uniform_indices(steps: int, n: int) -> list[int]:
    """k_i = floor(i * steps / (n - 1) + 1/2), i = 0..n-1, in exact integer arithmetic.

    Parameters
    ----------
    steps
        Grid steps between start and stop (the grid has steps + 1 points).
    n
        Number of points; at most steps + 1, so no two coincide.
    """
    if not 1 <= n <= steps + 1:
        raise ValueError(f"n must be in 1..{steps + 1}, got {n}")
    if n == 1:
        return [0]
    return [(2 * i * steps + (n - 1)) // (2 * (n - 1)) for i in range(n)]


class UniformSampler(LineSampler[None]):
    """t_i = start + res * floor(i * (stop - start) / ((n - 1) * res) + 0.5), in that order."""

    def __init__(self, grid: Grid, n: int) -> None:
        super().__init__(grid, n)
        self.sequence = uniform_indices(self.steps, self.n)

    def feature(self, image: Image) -> None:
        return None

    def next_index(self) -> int | None:
        return next((k for k in self.sequence if k not in self.features), None)
