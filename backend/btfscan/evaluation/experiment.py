"""The paper's experiment: replay strategies against a dense scan and score their cylinders.

A `DenseScan` stands in for the rig: each point a sampler asks is served from the dense dataset.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from btfscan.dataset import Dataset, DatasetError
from btfscan.evaluation.cylinder import DEFAULT_WIDTH, render_cylinder
from btfscan.evaluation.metrics import flip, ssim
from btfscan.geometry import InPlanePath, Point
from btfscan.imaging import Image, mean_luminance
from btfscan.sampling import make_sampler


@dataclass
class DenseScan:
    """All images of a dense in-plane scan, keyed by signed view angle t."""

    material: str
    path: InPlanePath
    images: dict[float, Image]
    _reference: Image | None = field(default=None, init=False, repr=False)

    @staticmethod
    def from_dataset(dataset: Dataset, progress: Callable[[Iterable[int]], Iterable[int]] = iter) -> DenseScan:
        path = dataset.in_plane_path()
        images: dict[float, Image] = {}
        for i in progress(range(len(dataset.samples))):
            s = dataset.samples[i]
            try:
                t = path.t_of(s.light, s.view)
                path.point(t)
            except ValueError as e:
                raise DatasetError(f"{dataset.root}: sample {i} ({s.image}): {e}") from e
            images[t] = dataset.image(i)
        shapes = {im.shape for im in images.values()}
        if len(shapes) != 1:
            raise DatasetError(f"{dataset.root}: images differ in size: {sorted(shapes)}")
        return DenseScan(dataset.material, path, images)

    def image_at(self, point: Point) -> Image:
        t = self.path.t(point)
        if t not in self.images:
            nearest = min(self.images, key=lambda s: abs(s - t))
            raise DatasetError(f"the dense scan has no image at t={t:g}; the nearest is t={nearest:g}")
        return self.images[t]

    def mean_luminance(self) -> dict[float, float]:
        return {t: mean_luminance(im) for t, im in sorted(self.images.items())}

    def reference(self, width: int = DEFAULT_WIDTH) -> Image:
        if self._reference is None or self._reference.shape[1] != width:
            self._reference = render_cylinder(self.path, self.images, width)
        return self._reference


def plan(dense: DenseScan, strategy: str, n: int) -> list[float]:
    """Signed angles a strategy chooses, in acquisition order, served from the dense scan."""
    sampler = make_sampler(strategy, dense.path.grid, n)
    order: list[float] = []
    while (point := sampler.ask()) is not None:
        sampler.tell(point, dense.image_at(point))
        order.append(dense.path.t(point))
    return order


@dataclass(frozen=True)
class Score:
    strategy: str
    n: int
    ssim: float
    flip: float | None
    samples: tuple[float, ...]


def score(dense: DenseScan, strategy: str, n: int, with_flip: bool = True, width: int = DEFAULT_WIDTH) -> Score:
    chosen = plan(dense, strategy, n)
    cylinder = render_cylinder(dense.path, {t: dense.images[t] for t in chosen}, width)
    reference = dense.reference(width)
    return Score(
        strategy,
        n,
        ssim(reference, cylinder),
        flip(reference, cylinder) if with_flip else None,
        tuple(chosen),
    )
