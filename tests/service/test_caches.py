"""What the server keeps per request is bounded by bytes, whatever plans visitors ask about: the travel times
of estimates (numbers, never the plans) and the parsed plans of listed jobs (by their weight)."""

from __future__ import annotations

import gc
import tracemalloc

from btfscan.api.deps import JobPlan, JobPlans
from btfscan.geometry import Direction, DirectionList
from btfscan.rig.kinematics import Kinematics
from btfscan.rig.stage import default_axes
from btfscan.service import eta
from btfscan.service.eta import RigModel, path_size, travel_s
from btfscan.store.models import Job

PAIRS = 10_000


def a_list(seed: int, size: int = PAIRS) -> DirectionList:
    """`size` reachable pairs, a different list for each seed."""
    pairs = [
        (Direction(20 + (k + seed) % 50, (k * 7) % 360), Direction(10 + (k // 50) % 40, (k * 13 + seed) % 360))
        for k in range(size)
    ]
    return DirectionList(tuple(pairs))


def traced(make: object) -> tuple[object, int]:
    """What calling `make` leaves allocated, in bytes, with its result."""
    assert callable(make)
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        made = make()
        gc.collect()
        return made, tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()


def test_estimates_of_many_large_plans_keep_numbers_not_plans() -> None:
    model = RigModel(Kinematics(), default_axes(), (0.001,))
    eta._travel.clear()

    def estimates() -> None:
        for seed in range(20):
            plan = a_list(seed)
            assert path_size(plan) == PAIRS
            first = travel_s(model, plan, 3)
            assert first > 0.0
            assert travel_s(model, plan, 3) == first  # asked again: kept

    _, kept = traced(estimates)
    assert kept < 1_000_000, f"{kept:,} bytes kept after 20 estimates of 10,000-pair plans"  # a plan: 3.4 MB
    assert len(eta._travel) == 20


def test_a_plans_weight_is_about_what_it_holds() -> None:
    raw = a_list(1).to_json()
    made, held = traced(lambda: JobPlan.of(raw, None))
    assert isinstance(made, JobPlan)
    assert isinstance(made.plan, DirectionList)
    assert 0.5 < made.weight / held < 2.0, (made.weight, held)


def test_the_parsed_plans_of_listed_jobs_are_bounded_by_their_weight() -> None:
    raw = a_list(0, 1000).to_json()
    weight = JobPlan.of(raw, None).weight
    plans = JobPlans(kept=1024, max_bytes=10 * weight + weight // 2)
    for job_id in range(1, 40):
        plans.get(Job(id=job_id, rig="sim", plan=raw), None)
        assert plans.bytes <= plans.max_bytes
    assert list(plans.plans) == list(range(30, 40))  # the ten most recent
    assert plans.bytes == sum(p.weight for p in plans.plans.values())
    plans.get(Job(id=30, rig="sim", plan=raw), None)  # used again: kept longest
    plans.get(Job(id=40, rig="sim", plan=raw), None)
    assert list(plans.plans) == [*range(32, 40), 30, 40]
