"""Dense scans of simulated materials along a path, written as dataset folders."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from btfscan.dataset import Dataset, write_dataset
from btfscan.geometry import InPlanePath
from btfscan.materials import Material


def simulate_scan(
    material: str,
    out: Path,
    size: int = 512,
    seed: int = 0,
    path: InPlanePath | None = None,
    progress: Callable[[Iterable[float]], Iterable[float]] = iter,
) -> Dataset:
    """Render `material` at every grid point of `path` and write the dataset folder `out`."""
    path = path or InPlanePath()
    m = Material(material, size, seed)
    axis = path.axis
    ts = [axis.value(k) for k in range(axis.steps + 1)]
    frames = ((*path.directions(t), m.render(*path.directions(t))) for t in progress(ts))
    return write_dataset(out, material, frames, path, {"simulated": {"size": size, "seed": seed}})
