"""Travel-aware order: the motion model vectorised, and orders that visit every point with less travel."""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

from btfscan.hemisphere import HemispherePlan
from btfscan.rig.kinematics import AXIS_NAMES, Axes, Kinematics
from btfscan.rig.stage import default_axes, move_time
from btfscan.rig.travel import _Times, move_times, path_time, poses_of, travel_order

CONFIG = default_axes()


@cache
def reachable() -> HemispherePlan:
    return HemispherePlan.of("ubo81").on_rig(Kinematics())


def test_the_vectorised_model_is_the_stages() -> None:
    rng = np.random.default_rng(0)
    starts = rng.uniform([-90, 0, -170, -170], [90, 90, 170, 170], (50, 4))
    ends = starts + rng.uniform(-10, 10, (50, 4)) * rng.choice([0.01, 1.0, 10.0], (50, 1))
    ends[:, :2] = np.clip(ends[:, :2], [-90, 0], [90, 90])
    got = move_times(CONFIG, starts, ends)
    for s, e, t in zip(starts, ends, got, strict=True):
        expected = move_time(CONFIG, Axes(*s), Axes(*e))
        assert t == pytest.approx(expected)
    # an endless axis goes the short way round: 350 deg of roll is a 10 deg move
    assert move_times(CONFIG, np.zeros(4), np.array([[0.0, 0.0, 350.0, 0.0]]))[0] == pytest.approx(
        CONFIG["roll"].profile.duration(10.0)
    )


def test_points_on_a_line_are_visited_in_order() -> None:
    pans = np.array([40.0, 10.0, 70.0, 20.0, 60.0, 30.0, 50.0])
    poses = np.zeros((len(pans), 4))
    poses[:, 0] = pans
    order = travel_order(CONFIG, poses)
    assert [pans[k] for k in order] == sorted(pans)


@pytest.mark.parametrize("seed", range(5))
def test_the_order_is_a_permutation_and_no_slower_than_brute_force_allows(seed: int) -> None:
    rng = np.random.default_rng(seed)
    plan = reachable()
    poses = poses_of(Kinematics(), [plan.pairs[k] for k in rng.choice(len(plan.pairs), 6, replace=False)])
    order = travel_order(CONFIG, poses)
    assert sorted(order) == list(range(6))
    best = min(path_time(CONFIG, poses, p) for p in itertools.permutations(range(6)))
    assert path_time(CONFIG, poses, order) <= 1.25 * best + 1e-9
    assert path_time(CONFIG, poses, order) <= path_time(CONFIG, poses, range(6)) + 1e-9


def test_a_large_batch_travels_far_less_than_in_the_order_asked() -> None:
    rng = np.random.default_rng(1)
    plan = reachable()
    poses = poses_of(Kinematics(), [plan.pairs[k] for k in rng.choice(len(plan.pairs), 120, replace=False)])
    order = travel_order(CONFIG, poses)
    assert sorted(order) == list(range(120))
    assert path_time(CONFIG, poses, order) < 0.6 * path_time(CONFIG, poses, range(120))
    start = Axes(pan=30.0)
    assert travel_order(CONFIG, poses[:1], start) == [0]
    assert travel_order(CONFIG, poses[:0]) == []
    assert len(AXIS_NAMES) == poses.shape[1]


def test_the_order_is_the_same_with_the_table_or_without(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(11)
    poses = np.c_[rng.uniform(-90, 90, 60), rng.uniform(0, 90, 60), rng.uniform(-360, 360, 60), rng.uniform(5, 175, 60)]
    config = default_axes()
    tabled = travel_order(config, poses, Axes(pan=20.0))
    monkeypatch.setattr(_Times, "TABLE_MAX", 0)  # as for a whole dense scan: times computed on demand
    assert travel_order(config, poses, Axes(pan=20.0)) == tabled
    assert sorted(tabled) == list(range(60))
