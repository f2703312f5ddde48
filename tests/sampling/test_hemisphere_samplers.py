"""The 4-D samplers keep the ask/tell contract: on the plan, never twice, n of them, resumable, batches."""

from __future__ import annotations

import numpy as np
import pytest

from btfscan.geometry import Point
from btfscan.hemisphere import HemispherePlan
from btfscan.rig.kinematics import Kinematics
from btfscan.sampling import sampler_for
from btfscan.sampling.hemisphere import HEMISPHERE_STRATEGIES, HemisphereSampler, farthest_first

PLAN = HemispherePlan.of("rings:30,60", "rings:30,60").on_rig(Kinematics())  # 19 x 19 minus the 19 coincident
STRATEGIES = sorted(HEMISPHERE_STRATEGIES)


def image(plan: HemispherePlan, k: int) -> np.ndarray:
    """A small image that changes with light and view: a lobe around the mirror direction over a texture."""
    light, view = (d.vector() for d in plan.pairs[k])
    half = (light + view) / np.linalg.norm(light + view)
    lobe = np.exp(-((1.0 - half[2]) / 0.02))
    texture = np.random.default_rng(3).uniform(0.2, 1.0, (8, 8, 1))
    return np.asarray(texture * (0.2 + light[2]) + 4.0 * lobe * texture**4, dtype=np.float32) * np.ones(3, np.float32)


def run(strategy: str, n: int, plan: HemispherePlan = PLAN) -> list[Point]:
    sampler = sampler_for(strategy, plan, n)
    asked: list[Point] = []
    while (point := sampler.ask()) is not None:
        assert plan.grid.contains(point)
        assert point not in asked, f"{strategy} asked {point} twice"
        assert sampler.ask() == point, "asking again without telling must give the same point"
        sampler.tell(point, image(plan, point[0]))
        asked.append(point)
    return asked


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("n", [1, 5, 40, 342])
def test_asks_n_distinct_points_of_the_plan(strategy: str, n: int) -> None:
    asked = run(strategy, n)
    assert len(asked) == min(n, len(PLAN.pairs))
    assert run(strategy, n) == asked  # deterministic


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_a_fresh_sampler_told_the_stored_samples_asks_the_same_point(strategy: str) -> None:
    asked = run(strategy, 60)
    for cut in (0, 7, 25, 59):
        fresh = sampler_for(strategy, PLAN, 60)
        for point in asked[:cut]:
            fresh.tell(point, image(PLAN, point[0]))
        assert fresh.ask() == asked[cut]


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_a_batch_is_what_would_be_asked_with_no_news_and_any_order_of_it_is_fine(strategy: str) -> None:
    sampler = sampler_for(strategy, PLAN, 60)
    told: list[Point] = []
    while batch := sampler.ask_batch(8):  # type: ignore[attr-defined]
        assert len(set(batch)) == len(batch)
        assert not set(batch) & set(told)
        assert sampler.ask() == batch[0]  # asking a batch reserves nothing
        for point in reversed(batch):  # visited in another order than asked
            sampler.tell(point, image(PLAN, point[0]))
            told.append(point)
    assert len(told) == 60
    if strategy == "uniform":  # images bring no news to uniform: batches change nothing
        assert sorted(told) == sorted(run("uniform", 60))


def test_the_layout_balances_views_and_lights_per_view() -> None:
    plan = HemispherePlan.of("ubo81")
    for n, views in ((131, 11), (328, 18), (656, 26)):
        sampler = sampler_for("uniform", plan, n)
        layout = sampler.layout  # type: ignore[attr-defined]
        assert len(layout.views) == views
        assert sum(layout.budget) == n
        assert max(layout.budget) - min(layout.budget) <= 1
    tall = HemispherePlan.of("rings:15,75", "rings:45,45")  # 80 lights, 7 views
    assert len(sampler_for("uniform", tall, 100).layout.views) == 3  # type: ignore[attr-defined]


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_the_layout_is_covered_once_each_of_its_views_has_a_sample(strategy: str) -> None:
    sampler = sampler_for(strategy, PLAN, 120)
    assert isinstance(sampler, HemisphereSampler)
    views = sampler.layout.views
    asked = run(strategy, 120)
    first = [next(i for i, (k,) in enumerate(asked) if sampler.view_of[k] == v) for v in views]  # each view's first
    assert not sampler.covers_layout([k for (k,) in asked[: max(first)]])  # one view has none yet
    assert sampler.covers_layout([k for (k,) in asked[: max(first) + 1]])
    assert sampler.covers_layout([int(sampler.view_points[v][0]) for v in views])  # any pair of each view counts


def test_farthest_first_starts_at_the_normal_and_spreads() -> None:
    vectors = np.array([d.vector() for d in HemispherePlan.of("ubo81").views.directions])
    order = farthest_first(vectors)
    assert order[0] == 0
    assert sorted(order) == list(range(81))
    assert vectors[order[1]][2] == pytest.approx(np.cos(np.radians(75)))  # the farthest from the normal


def test_adaptive_spends_on_the_lobe_and_uniform_does_not() -> None:
    plan = HemispherePlan.of("ubo81", "rings:30,30").on_rig(Kinematics())

    def near_mirror(points: list[Point]) -> int:
        count = 0
        for (k,) in points:
            light, view = (d.vector() for d in plan.pairs[k])
            count += float(((light + view) / np.linalg.norm(light + view))[2]) > 0.97
        return count

    assert near_mirror(run("adaptive", 120, plan)) > near_mirror(run("uniform", 120, plan))


def test_an_unknown_strategy_is_named() -> None:
    with pytest.raises(ValueError, match="unknown strategy 'greedy'; known: adaptive, paper, uniform"):
        sampler_for("greedy", PLAN, 10)
