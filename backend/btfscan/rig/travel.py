"""The order to visit a set of (light, view) pairs in, so the stage travels least: nearest neighbour, then 2-opt.

A far move costs seconds on a real rig, and a hemisphere scan jumps between far-apart directions. Given the
points a sampler has chosen (a batch), the order only decides how long the stage moves, never which points
are measured. Times come from the motion model (`stage.move_time`: trapezoidal per axis, the slowest axis
decides), with endless axes moving the short way round. Each pair's pose is the kinematics' solution
nearest the rest pose; the rig itself may pick the other solution when it is nearer, so the model is an
upper bound of what the order saves, not an exact prediction.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Direction
from btfscan.rig.kinematics import AXIS_NAMES, Axes, Kinematics
from btfscan.rig.stage import AxisConfig

Poses = NDArray[np.float64]  # (k, 4): pan, tilt, roll, light
BATCH = 16  # points a hemisphere scan asks its sampler for at a time, each batch visited in travel order


def poses_of(kinematics: Kinematics, pairs: Sequence[tuple[Direction, Direction]]) -> Poses:
    """The stage pose of each (light, view) pair (raises `Unreachable` for one the rig cannot reach)."""
    poses, errors = kinematics.inverse_many(pairs)
    for e in errors:
        if e is not None:
            raise e
    return poses


def move_times(config: dict[str, AxisConfig], start: NDArray[np.float64], targets: Poses) -> NDArray[np.float64]:
    """Seconds from pose `start` (or from each of several, elementwise) to each of `targets`: the motion model,
    vectorised."""
    targets = np.atleast_2d(targets)
    start = np.broadcast_to(start, targets.shape)
    out = np.zeros(len(targets))
    for i, name in enumerate(AXIS_NAMES):
        c = config[name]
        d = np.abs(targets[:, i] - start[:, i])
        if c.low is None:  # endless: the short way round
            d = np.minimum(d % 360.0, 360.0 - d % 360.0)
        v, a = c.profile.speed, c.profile.accel
        t = np.where(d >= v * v / a, d / v + v / a, 2.0 * np.sqrt(d / a))
        out = np.maximum(out, t)
    return out


def _pose(axes: Axes | None) -> NDArray[np.float64]:
    """A pose as the row `poses_of` gives (the rest pose for None)."""
    return np.array([getattr(axes or Axes(), n) for n in AXIS_NAMES])


def path_time(config: dict[str, AxisConfig], poses: Poses, order: Sequence[int], start: Axes | None = None) -> float:
    """Seconds of motion visiting `poses` in `order`, from `start` (the rest pose by default)."""
    here = _pose(start)
    total = 0.0
    for k in order:
        total += float(move_times(config, here, poses[k : k + 1])[0])
        here = poses[k]
    return total


def travel_order(
    config: dict[str, AxisConfig], poses: Poses, start: Axes | None = None, max_passes: int = 8
) -> list[int]:
    """An order of `poses` (indices) from `start` with little travel: nearest neighbour, improved by 2-opt
    (segment reversals that shorten the open path) until a pass finds none or `max_passes` are done. The move
    times between every two of them are computed once, as one table."""
    k = len(poses)
    if k <= 1:
        return list(range(k))
    nodes = np.concatenate([_pose(start)[None], poses])  # node 0 is the start, node m + 1 is pose m
    table = _Times(config, nodes)
    path = [0]
    left = np.ones(len(nodes), dtype=bool)
    left[0] = False
    everyone = np.arange(len(nodes))
    for _ in range(k):
        t = np.where(left, table[path[-1], everyone], np.inf)
        j = int(np.argmin(t))
        path.append(j)
        left[j] = False
    p = np.array(path)
    for _ in range(max_passes):  # p[0] is the start and stays first; the path's far end is open
        improved = False
        for i in range(k - 1):
            js = np.arange(i + 2, k + 1)  # reverse p[i + 1 .. j]: edges (i, i+1), (j, j+1) become (i, j), (i+1, j+1)
            gain = table[p[i], p[i + 1]] - table[p[i], p[js]]
            inner = js < k
            gain[inner] += table[p[js[inner]], p[js[inner] + 1]] - table[p[i + 1], p[js[inner] + 1]]
            best = int(np.argmax(gain))
            if gain[best] > 1e-9:
                j = int(js[best])
                p[i + 1 : j + 1] = p[i + 1 : j + 1][::-1].copy()
                improved = True
        if not improved:
            break
    return [int(m) - 1 for m in p[1:]]


class _Times:
    """Move times between nodes, `times[a, b]` for indices (or index arrays) a and b: a table made at once for a
    batch, computed on demand for thousands of poses (a whole dense scan's table would take gigabytes)."""

    TABLE_MAX = 1024

    def __init__(self, config: dict[str, AxisConfig], nodes: Poses) -> None:
        self.config, self.nodes = config, nodes
        m = len(nodes)
        self.table = (
            move_times(config, np.repeat(nodes, m, axis=0), np.tile(nodes, (m, 1))).reshape(m, m)
            if m <= self.TABLE_MAX
            else None
        )

    def __getitem__(self, ab: tuple[object, object]) -> NDArray[np.float64]:
        a, b = ab
        if self.table is not None:
            return np.asarray(self.table[a, b])  # type: ignore[index]
        a_idx, b_idx = np.broadcast_arrays(np.asarray(a), np.asarray(b))
        times = move_times(self.config, self.nodes[a_idx.ravel()], self.nodes[b_idx.ravel()])
        return times.reshape(a_idx.shape)
