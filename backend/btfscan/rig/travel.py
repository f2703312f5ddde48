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


def poses_of(kinematics: Kinematics, pairs: Sequence[tuple[Direction, Direction]]) -> Poses:
    """The stage pose of each (light, view) pair (raises `Unreachable` for one the rig cannot reach)."""
    return np.array([[getattr(kinematics.inverse(light, view), n) for n in AXIS_NAMES] for light, view in pairs])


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
    (segment reversals that shorten the open path) until a pass finds none or `max_passes` are done."""
    k = len(poses)
    if k <= 1:
        return list(range(k))
    here = _pose(start)
    left = np.ones(k, dtype=bool)
    order = []
    for _ in range(k):
        t = move_times(config, here, poses)
        t[~left] = np.inf
        j = int(np.argmin(t))
        order.append(j)
        left[j] = False
        here = poses[j]
    nodes = np.concatenate([_pose(start)[None], poses[order]])
    for _ in range(max_passes):  # nodes[0] is the start and stays first; the path's far end is open
        improved = False
        step = move_times(config, nodes[:-1], nodes[1:])  # step[m]: nodes[m] -> nodes[m + 1]
        for i in range(k - 1):
            js = np.arange(
                i + 2, k + 1
            )  # reverse nodes[i + 1 .. j]: edges (i, i+1), (j, j+1) become (i, j), (i+1, j+1)
            gain = step[i] - move_times(config, nodes[i], nodes[js])
            inner = js < k
            gain[inner] += step[js[inner]] - move_times(config, nodes[i + 1], nodes[js[inner] + 1])
            best = int(np.argmax(gain))
            if gain[best] > 1e-9:
                j = int(js[best])
                nodes[i + 1 : j + 1] = nodes[i + 1 : j + 1][::-1].copy()
                order[i:j] = order[i:j][::-1]
                step = move_times(config, nodes[:-1], nodes[1:])
                improved = True
        if not improved:
            break
    return order
