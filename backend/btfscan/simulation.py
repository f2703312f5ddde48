"""Dense scans of simulated materials along a path or over a hemisphere plan: rendered in memory, or written
as dataset folders."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from btfscan.dataset import Dataset, write_dataset
from btfscan.geometry import Direction, InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image
from btfscan.materials import Material
from btfscan.materials.family import family_seed, recipe

Progress = Callable[[Iterable[float]], Iterable[float]]


def render_scan(
    material: str,
    size: int = 512,
    seed: int = 0,
    path: InPlanePath | HemispherePlan | None = None,
    progress: Progress = iter,
) -> Iterator[tuple[float, Direction, Direction, Image]]:
    """(t, light, view, image) at every grid point of `path` (the paper's by default), in order of t; on a
    hemisphere plan t is the pair's position in the plan."""
    path = path or InPlanePath()
    m = Material(material, size, seed)
    for t in progress([path.axis.value(k) for k in range(path.axis.steps + 1)]):
        light, view = path.directions(t)
        yield t, light, view, m.render(light, view)


def simulate_scan(
    material: str,
    out: Path,
    size: int = 512,
    seed: int = 0,
    path: InPlanePath | HemispherePlan | None = None,
    progress: Progress = iter,
) -> Dataset:
    """Render `material` at every grid point of `path` and write the dataset folder `out`; a hemisphere plan
    is rendered whole (a virtual measurement has no stage limits; a rig drops what it cannot reach)."""
    path = path or InPlanePath()
    frames = ((light, view, image) for _, light, view, image in render_scan(material, size, seed, path, progress))
    simulated: dict[str, object] = {"size": size, "seed": seed}
    drawn = family_seed(material)
    if drawn is not None:  # the family's parameters, so a dataset says what it is without the code
        simulated["recipe"] = recipe(drawn)
    return write_dataset(out, material, frames, path, {"simulated": simulated})
