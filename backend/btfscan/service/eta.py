"""How long a job will take: the motion model over the plan before a job starts, measured time once it runs.

Contract: `estimate` gives the seconds left for `remaining` samples. With at least two samples of the job
stored it uses their measured intervals (median of the last ten: move + capture + store on this rig); before
that, the motion model's travel between the plan's points at the rig's speed plus the rig's measured
capture time per sample (or the exposures plus a fixed readout allowance when the rig has not measured yet).
`Pace` keeps a running job's clock: each sample's time, the estimate after it, and its time besides the move.
"""

from __future__ import annotations

import itertools
import statistics
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from btfscan.geometry import DirectionList
from btfscan.hemisphere import HemispherePlan
from btfscan.plans import Plan
from btfscan.rig.config import RigSpec
from btfscan.rig.kinematics import AXIS_NAMES, Axes, Kinematics, Unreachable
from btfscan.rig.rig import Rig
from btfscan.rig.stage import AxisConfig, move_time
from btfscan.rig.travel import BATCH, path_time, travel_order
from btfscan.sampling.hemisphere import UniformHemisphere
from btfscan.store.models import aware, utcnow

READOUT_S = 0.3  # per sample when nothing is measured yet: readout of the exposures, merge, EXR write


@dataclass(frozen=True, eq=False)
class RigModel:
    """What an estimate needs to know of a rig: its geometry, its axes' motion, exposures and time scale.
    Compared by identity, so the travel over a plan is computed once per model (see `travel_s`)."""

    kinematics: Kinematics
    axes: dict[str, AxisConfig]
    exposures: tuple[float, ...]
    time_scale: float = 1.0

    @staticmethod
    def of_spec(spec: RigSpec) -> RigModel:
        scale = float(spec.stage.get("time_scale", 1.0)) if spec.stage["kind"] == "simulated" else 1.0
        return RigModel(spec.kinematics, spec.axes, spec.exposures, scale)

    @staticmethod
    def of_rig(rig: Rig) -> RigModel:
        return RigModel(rig.kinematics, rig.stage.config, rig.exposures, float(getattr(rig.stage, "time_scale", 1.0)))


TRAVEL_KEPT = 4096  # travel times kept: a float each, keyed by the plan's hash (no plan is held: 3.4 MB at 10k)
_travel: OrderedDict[tuple[RigModel, str, int, int, int], float] = OrderedDict()
_travel_lock = threading.Lock()


def travel_s(model: RigModel, path: Plan, n: int) -> float:
    """Seconds of motion (at the rig's time scale) for n samples spread evenly over the path, in order (an
    inverse kinematics per sample: 60 ms at n = 159, so kept: a queue is listed again on every event). What is
    kept is the number, under the plan's kind, size and hash, never the plan: a cache of plans held 512 of
    them, 1.7 GB of 10k-pair lists after that many estimates."""
    key = (model, type(path).__name__, path_size(path), hash(path), n)
    with _travel_lock:
        if key in _travel:
            _travel.move_to_end(key)
            return _travel[key]
    made = _travel_s(model, path, n)
    with _travel_lock:
        _travel[key] = made
        while len(_travel) > TRAVEL_KEPT:
            _travel.popitem(last=False)
    return made


def path_size(path: Plan) -> int:
    """The points of a plan (a hemisphere's or a list's pairs, a path's steps)."""
    if isinstance(path, HemispherePlan | DirectionList):
        return len(path.pairs)
    return path.axis.steps + 1


def _travel_s(model: RigModel, path: Plan, n: int) -> float:
    if n < 2:
        return 0.0
    if isinstance(path, HemispherePlan):
        return _hemisphere_travel_s(model, path, n)
    ts = [path.start + (path.stop - path.start) * i / (n - 1) for i in range(n)]
    current = Axes()
    try:
        poses = []
        for t in ts:
            current = model.kinematics.inverse(*path.directions(t), current)
            poses.append(current)
    except Unreachable:
        return 0.0  # validation refuses such plans; an estimate is not the place to fail
    total = sum(move_time(model.axes, a, b) for a, b in itertools.pairwise(poses))
    return total * model.time_scale


def _hemisphere_travel_s(model: RigModel, plan: HemispherePlan, n: int) -> float:
    """Motion for n samples of a hemisphere plan as the worker visits them: BATCH at a time, each batch in travel
    order from where the last one ended. Which pairs a strategy takes is known only as it runs; the uniform
    strategy's n (it needs no images) stand in for them."""
    chosen = [k for (k,) in UniformHemisphere(plan, n).ask_batch(n)]
    poses, errors = model.kinematics.inverse_many([plan.pairs[k] for k in chosen])
    if any(errors):
        return 0.0  # a bound plan has only reachable pairs
    here, total = Axes(), 0.0
    for first in range(0, len(chosen), BATCH):
        batch = poses[first : first + BATCH]
        order = travel_order(model.axes, batch, here)
        total += path_time(model.axes, batch, order, here)
        here = Axes(**dict(zip(AXIS_NAMES, (float(x) for x in batch[order[-1]]), strict=True)))
    return total * model.time_scale


def estimate(
    model: RigModel,
    path: Plan,
    n: int,
    remaining: int,
    captured: Sequence[datetime] = (),
    capture_s: float | None = None,
) -> float:
    if remaining <= 0:
        return 0.0
    recent = sorted(aware(t) for t in captured)[-11:]
    if len(recent) >= 2:
        intervals = [(b - a).total_seconds() for a, b in itertools.pairwise(recent)]
        return remaining * statistics.median(intervals)
    per_capture = capture_s if capture_s is not None else sum(model.exposures) + READOUT_S
    return remaining * (travel_s(model, path, n) / max(n - 1, 1) + per_capture)


class Pace:
    """A running job's clock, from the samples it has stored (`captured`) and the rig's measured time per sample
    besides the move (`capture_s`, kept on its row for the next job's estimate)."""

    def __init__(
        self, model: RigModel, path: Plan, n: int, captured: Sequence[datetime], capture_s: float | None
    ) -> None:
        self.model, self.path, self.n, self.capture_s = model, path, n, capture_s
        self.stamps = list(captured)
        self.last: tuple[float, float] | None = None  # (start, move seconds) of the previous sample

    def measured(self, order: int, started: float, move_s: float) -> tuple[datetime, float, float | None]:
        """Sample `order` was measured (its move started at `started` on the perf_counter clock and took
        `move_s`): when, the seconds left after it, and the time the previous sample took besides its move."""
        captured = utcnow()
        self.stamps.append(captured)
        eta = estimate(self.model, self.path, self.n, self.n - order - 1, self.stamps, self.capture_s)
        spent = None if self.last is None else started - self.last[0] - self.last[1]
        self.last = (started, move_s)
        return captured, eta, spent
