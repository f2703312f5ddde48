"""What a job measures next, and in which order: one point at a time from a 1-D sampler, or batches of a 4-D
one visited in the order that travels least (`rig.travel`).

Contract: `Visits` is built from the stored samples alone (a sampler's whole state is what it was told), so a
job resumed after a crash takes the same points in the same order as one never stopped.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from btfscan.geometry import Point
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image
from btfscan.plans import Plan
from btfscan.reconstruction.base import ReconstructionError
from btfscan.reconstruction.quality import MIN_SAMPLES, Estimate, estimate, thumbnail
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.rig import Rig
from btfscan.rig.stage import AxisConfig
from btfscan.rig.travel import BATCH, travel_order
from btfscan.sampling import sampler_for
from btfscan.sampling.hemisphere import HemisphereSampler
from btfscan.store.archive import Archive
from btfscan.store.models import Sample

log = logging.getLogger(__name__)


class Visits:
    """The points to measure next. A 1-D sampler is asked one at a time. A 4-D one (a hemisphere plan) is asked
    BATCH at a time and each batch is visited in the order that travels least (`rig.travel`) from where the
    stage was when the batch began (the previous sample's axes; the rest pose for the first): the order changes
    how long the stage moves, never which points are taken. Batch b + 1 is decided while the last point of
    batch b is measured (`decide_next`), off the critical path of the next move: from the samples before that
    point, with that point taken as told without news.

    Built from the stored samples (a sampler's whole state is what it was told) by the same rules, so a job
    resumed after a crash takes the same points in the same order as one never stopped: the batch in flight is
    asked again of a sampler told only what its decision knew, ordered again from where it began, and its
    stored points are not visited again."""

    def __init__(
        self,
        strategy: str,
        path: Plan,
        n: int,
        kinematics: Kinematics,
        config: dict[str, AxisConfig],
        stored: Sequence[tuple[Point, Image, Axes]] = (),
        batch: int = BATCH,
        until: float | None = None,
    ) -> None:
        self.path, self.sampler = path, sampler_for(strategy, path, n)
        self.until = until
        self.thumbs: dict[int, Image] = {}  # with a quality target: plan position -> its thumbnail, in told order
        self.kinematics, self.config = kinematics, config
        self.batched = self.sampler if isinstance(self.sampler, HemisphereSampler) and batch > 1 else None
        self.batch = batch
        self.pending: list[Point] = []  # the rest of the batch in flight, in visiting order
        self.upcoming: list[Point] | None = None  # the next batch, once decided
        self.here = Axes()  # the axes of the last sample told
        if self.batched is None:
            for point, image, axes in stored:
                self.tell(point, image, axes)
            return
        current = len(stored) // batch  # the batch in flight (or about to start)
        cut = max(current * batch - 1, 0)  # what its decision knew: the samples before its predecessor's last
        for point, image, axes in stored[:cut]:
            self.tell(point, image, axes)
        if stored:
            self.upcoming = self.batched.ask_batch(batch, [p for p, _, _ in stored[cut : cut + 1]] if current else [])
        for point, image, axes in stored[cut:]:
            self.tell(point, image, axes)
        taken = {p for p, _, _ in stored[current * batch :]}
        if taken and self.upcoming is not None:  # stopped inside the batch: the rest of it, in its order
            began = stored[current * batch - 1][2] if current else Axes()
            self.pending = [p for p in self._ordered(self.upcoming, began) if p not in taken]
            self.upcoming = None

    def next(self) -> Point | None:
        """The next point to measure."""
        if self.batched is None:
            return self.sampler.ask()
        if not self.pending:
            batch = self.upcoming if self.upcoming is not None else self.batched.ask_batch(self.batch)
            self.pending, self.upcoming = self._ordered(batch, self.here), None
            if not self.pending:
                return None
        return self.pending.pop(0)

    def _ordered(self, batch: list[Point], began: Axes) -> list[Point]:
        poses, errors = self.kinematics.inverse_many([self.path.directions(self.path.t(p)) for p in batch], began)
        if any(errors):  # a bound plan has only reachable pairs; if not, the move will say why
            return list(batch)
        return [batch[k] for k in travel_order(self.config, poses, began)]

    def can_defer(self) -> bool:
        """Whether the next point is chosen already, so the samples taken may be told later (camera mode)."""
        return self.batched is not None and bool(self.pending)

    def ends_batch(self) -> bool:
        """Whether the point just given was its batch's last (so the next batch may be decided now)."""
        return self.batched is not None and not self.pending

    def decide_next(self, in_flight: Point) -> None:
        """The next batch, while `in_flight` (the batch's last point) is measured: the sampler is idle then."""
        if self.batched is not None:
            self.upcoming = self.batched.ask_batch(self.batch, [in_flight])

    def tell(self, point: Point, image: Image, axes: Axes) -> None:
        self.sampler.tell(point, image)
        self.here = axes
        if self.until is not None and self.batched is not None:
            self.thumbs[point[0]] = thumbnail(image)

    def estimate(self) -> Estimate | None:
        """With a quality target: the scan's estimate of its sphere score from the samples told so far (None
        while they are too few, `reconstruction.quality`), and whether every view of the layout has a sample
        (`HemisphereSampler.covers_layout`: before that the scan does not stop on it)."""
        if self.until is None or len(self.thumbs) < MIN_SAMPLES:
            return None
        assert isinstance(self.path, HemispherePlan)
        assert self.batched is not None
        measured = list(self.thumbs)
        try:
            found = estimate(self.path, measured, np.stack(list(self.thumbs.values())))
            return replace(found, views_measured=self.batched.covers_layout(measured))
        except (ReconstructionError, np.linalg.LinAlgError) as e:  # no estimate: the scan goes on to its ceiling
            log.warning("no quality estimate from %d samples: %s", len(self.thumbs), e)
            return None


def resumed(
    strategy: str,
    path: Plan,
    n: int,
    rig: Rig,
    archive: Archive,
    folder: str,
    stored: list[tuple[Point, Sample]],
    until: float | None = None,
) -> Visits:
    """What to visit next, from the stored samples (their images read back from the archive)."""
    told = [(p, archive.read_image(folder, s.image), Axes(**s.axes)) for p, s in stored]
    return Visits(strategy, path, n, rig.kinematics, rig.stage.config, told, until=until)
