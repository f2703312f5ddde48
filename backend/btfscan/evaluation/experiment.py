"""The paper's experiment: replay strategies against a dense scan and score their cylinders.

A `DenseScan` (of `btfscan.dataset`) stands in for the rig: each point a sampler asks is served from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from weakref import WeakKeyDictionary

from btfscan.dataset import DenseScan
from btfscan.evaluation.cylinder import DEFAULT_WIDTH, render_cylinder
from btfscan.evaluation.metrics import flip, ssim
from btfscan.imaging import Image
from btfscan.sampling import make_sampler

_references: WeakKeyDictionary[DenseScan, Image] = WeakKeyDictionary()


def reference(dense: DenseScan, width: int = DEFAULT_WIDTH) -> Image:
    """The dense scan's own cylinder, the one every strategy is scored against (rendered once per width)."""
    known = _references.get(dense)
    if known is None or known.shape[1] != width:
        known = _references[dense] = render_cylinder(dense.path, dense.images, width)
    return known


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
    ref = reference(dense, width)
    return Score(
        strategy,
        n,
        ssim(ref, cylinder),
        flip(ref, cylinder) if with_flip else None,
        tuple(chosen),
    )
