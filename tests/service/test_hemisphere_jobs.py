"""Hemisphere jobs: validation against the rig (unreachable pairs named), the worker's batches in travel order,
resuming mid-batch with the same points as a scan never stopped, and the estimate from the motion model."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from btfscan.dataset import load_dataset
from btfscan.hemisphere import HemispherePlan
from btfscan.materials import Material
from btfscan.plans import bind, plan_from_json
from btfscan.rig.kinematics import Axes, AxisLimit, Kinematics
from btfscan.rig.stage import default_axes
from btfscan.rig.travel import path_time, travel_order
from btfscan.sampling.hemisphere import UniformHemisphere
from btfscan.service.eta import RigModel, estimate
from btfscan.service.jobs import JobInvalid, JobRequest, claim, submit, validate
from btfscan.service.run import run_job
from btfscan.service.visits import Visits
from btfscan.store.models import Job, JobState, Sample
from tests.service.test_worker import Crash, make_rig

RINGS = {"theta_step": 30.0, "theta_max": 60.0}  # 1 + 6 + 10 = 17 directions
PLAN = {"kind": "hemisphere", "lights": RINGS, "views": RINGS}
KIN = Kinematics()


def request(**change: Any) -> JobRequest:
    return JobRequest(**{"rig": "sim", "plan": PLAN, "strategy": "adaptive", "n": 40, "material": "m", **change})


def test_a_hemisphere_plan_leaves_out_what_the_rig_cannot_reach_and_says_why(env: Any) -> None:
    sessions, _ = env
    bound = bind(plan_from_json(PLAN), KIN)
    assert isinstance(bound, HemispherePlan)
    assert len(bound.pairs) == 17 * 17 - 17  # light on the view: the arm would block the camera
    assert all("5 deg from the camera" in e.reason for e in bound.excluded)
    narrow = bind(plan_from_json(PLAN), Kinematics(pan=AxisLimit(-20.0, 20.0, 0.002)))
    assert any("pan" in e.reason and "limit" in e.reason for e in narrow.excluded)
    assert len(narrow.pairs) < len(bound.pairs)
    with sessions() as s:
        job = submit(s, request(), KIN)
        assert job.plan == PLAN  # stored as asked; the rig's binding is made again where it is needed


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"n": 273}, r"between 1 and 272 \(the pairs of this plan the rig reaches\)"),
        ({"plan": {**PLAN, "views": "ubo82"}}, "plan.views must be 'ubo81'"),
        ({"plan": {**PLAN, "lights": {"theta_step": 0, "theta_max": 60}}}, "plan.lights.theta_step must be in"),
        ({"plan": {**PLAN, "lights": "ubo81", "views": {"theta_step": 10, "theta_max": 80}}}, "at most 10,000 points"),
        ({"plan": {**PLAN, "sets": 2}}, "unknown key 'sets'"),
    ],
)
def test_impossible_hemisphere_jobs_are_refused_naming_the_field(
    env: Any, change: dict[str, Any], message: str
) -> None:
    sessions, _ = env
    with sessions() as s, pytest.raises(JobInvalid, match=message):
        submit(s, request(**change), KIN)
    with sessions() as s:
        assert s.scalars(select(Job)).all() == []


def test_a_plan_the_rig_hardly_reaches_is_refused() -> None:
    pole = {"theta_step": 30, "theta_max": 0}  # one direction: light and view coincide
    with pytest.raises(JobInvalid, match="reaches only 0 of the plan's 1"):
        validate(request(plan={"kind": "hemisphere", "lights": pole, "views": pole}, n=1), KIN)


def _images(plan: HemispherePlan) -> dict[int, np.ndarray]:
    m = Material("green-resin", 8)
    return {k: m.render(*pair) for k, pair in enumerate(plan.pairs)}


def _run(
    strategy: str,
    plan: HemispherePlan,
    images: dict[int, np.ndarray],
    stored: Sequence[int] = (),
    stop: int | None = None,
) -> tuple[list[int], list[Axes]]:
    """The points a worker visits, and the axes after each, on a rig that reaches every pose exactly (stored: the
    points measured before a crash, told again as a resumed worker does)."""
    poses = {k: KIN.inverse(*plan.pairs[k]) for k in images}
    visits = Visits(strategy, plan, 40, KIN, default_axes(), [((k,), images[k], poses[k]) for k in stored])
    taken: list[int] = []
    while stop is None or len(taken) < stop:
        point = visits.next()
        if point is None:
            break
        taken.append(point[0])
        if visits.ends_batch():  # as the worker does, while the point is measured
            visits.decide_next(point)
        visits.tell(point, images[point[0]], poses[point[0]])
    return taken, [poses[k] for k in taken]


@pytest.mark.parametrize("strategy", ["adaptive", "paper", "uniform"])
def test_resumed_anywhere_a_scan_takes_the_points_of_one_never_stopped(strategy: str) -> None:
    plan = bind(plan_from_json(PLAN), KIN)
    assert isinstance(plan, HemispherePlan)
    images = _images(plan)
    whole, _ = _run(strategy, plan, images)
    assert len(whole) == len(set(whole)) == 40
    for cut in (1, 15, 16, 17, 31, 32, 39):  # inside batches and at their ends (batches of 16)
        first, _ = _run(strategy, plan, images, stop=cut)
        assert first == whole[:cut]
        rest, _ = _run(strategy, plan, images, stored=first)
        assert first + rest == whole  # the same points in the same order


def test_each_batch_is_visited_in_travel_order() -> None:
    plan = bind(plan_from_json(PLAN), KIN)
    assert isinstance(plan, HemispherePlan)
    config = default_axes()
    visited, poses = _run("uniform", plan, _images(plan))
    asked = UniformHemisphere(plan, 40).ask_batch(40)  # uniform needs no images: the same points, its own order
    for b in range(0, 40, 16):
        assert sorted(visited[b : b + 16]) == sorted(k for (k,) in asked[b : b + 16])
    here = Axes()
    for b in range(0, 40, 16):
        chunk = [plan.pairs[k] for k in visited[b : b + 16]]
        ordered, _ = KIN.inverse_many(chunk, here)
        as_asked, _ = KIN.inverse_many([plan.pairs[k] for (k,) in asked[b : b + 16]], here)
        time = path_time(config, ordered, range(len(chunk)), here)
        assert time == pytest.approx(path_time(config, ordered, travel_order(config, ordered, here), here))
        assert time < path_time(config, as_asked, range(len(chunk)), here)
        here = poses[b + len(chunk) - 1]


def test_the_estimate_of_a_hemisphere_job_is_its_batches_motion() -> None:
    plan = bind(plan_from_json(PLAN), KIN)
    model = RigModel(KIN, default_axes(), (0.001,))
    seconds = [estimate(model, plan, n, n, (), 0.5) for n in (16, 64, 200)]
    assert seconds[0] < seconds[1] < seconds[2]
    assert seconds[2] > 200 * 0.5  # motion on top of the capture time
    assert estimate(model, plan, 64, 0, (), 0.5) == 0.0


def test_a_hemisphere_scan_crashes_mid_batch_and_completes_with_every_point_once(env: Any) -> None:
    sessions, archive = env
    with sessions() as s:
        job_id = submit(s, request(n=40), KIN).id
        claim(s, "sim")
    with pytest.raises(Crash):
        asyncio.run(run_job(sessions, make_rig(crash_after=21), archive, job_id))
    with sessions() as s:
        assert len(s.scalars(select(Sample)).all()) == 21
    assert asyncio.run(run_job(sessions, make_rig(), archive, job_id)) is JobState.completed
    plan = bind(plan_from_json(PLAN), KIN)
    with sessions() as s:
        samples = s.scalars(select(Sample).order_by(Sample.order)).all()
        assert [x.order for x in samples] == list(range(40))
        pairs = {(x.theta_l, x.phi_l, x.theta_v, x.phi_v) for x in samples}
        assert len(pairs) == 40
        on_plan = {(light.theta, light.phi, view.theta, view.phi) for light, view in plan.pairs}
        assert pairs <= on_plan
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        dataset = load_dataset(archive.resolve(job.scan.folder))
    assert isinstance(dataset.path, HemispherePlan)
    assert len(dataset.samples) == 40


def test_the_worker_reads_a_jobs_state_not_its_plan_each_sample(env: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    sessions, archive = env
    with sessions() as s:
        job_id = submit(s, request(n=6), KIN).id
        claim(s, "sim")
    refreshed: list[Any] = []
    real = Session.refresh

    def spy(self: Session, instance: object, attribute_names: Any = None, **kw: Any) -> None:
        refreshed.append(attribute_names)
        real(self, instance, attribute_names, **kw)

    monkeypatch.setattr(Session, "refresh", spy)
    assert asyncio.run(run_job(sessions, make_rig(), archive, job_id)) is JobState.completed
    assert refreshed.count(["state"]) == 7  # before each of the 6 samples, and before learning there is no 7th
    assert refreshed.count(None) <= 1  # a whole job (its plan) once at most, not per sample


def test_a_quality_target_is_only_for_a_hemisphere_plan(env: Any) -> None:
    sessions, _ = env
    in_plane = {"kind": "in-plane", "start": -60.0, "stop": 60.0, "resolution": 1.0}
    with sessions() as s, pytest.raises(JobInvalid, match=r"until: 0\.9 is not allowed; only with a hemisphere plan"):
        submit(s, request(plan=in_plane, until=0.9), KIN)
    with sessions() as s, pytest.raises(JobInvalid, match=r"until: 1\.5 is not allowed; a sphere score in \(0, 1\]"):
        submit(s, request(until=1.5), KIN)


def _scan_with_target(env: Any, until: float, n: int) -> tuple[Any, list[int]]:
    sessions, archive = env
    with sessions() as s:
        job_id = submit(s, request(n=n, until=until), KIN).id
        claim(s, "sim")
    assert asyncio.run(run_job(sessions, make_rig(), archive, job_id)) is JobState.completed
    with sessions() as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.scan is not None
        orders = [x.order for x in job.scan.samples]
        return (job.scan.until, list(job.scan.estimates or [])), orders


def test_a_scan_with_a_target_it_reaches_stops_at_the_batch_that_reached_it(env: Any) -> None:
    (until, estimates), orders = _scan_with_target(env, 0.01, 80)
    assert until == 0.01
    # the first estimate is made at the end of the first batch with enough samples (MIN_SAMPLES = 20): the
    # second, from its 31 samples before the last, while the last is measured; then nothing more is measured
    assert [e["samples"] for e in estimates] == [31]
    assert estimates[0]["sphere"] >= 0.01
    assert estimates[0]["method"] in ("interpolation", "prior")
    assert orders == list(range(32))


def test_a_scan_does_not_stop_on_an_estimate_made_before_every_view_of_its_layout_has_a_sample(env: Any) -> None:
    (_, estimates), orders = _scan_with_target(env, 0.01, 200)  # 14 views of 3 seed lights each: 42 samples
    assert [e["samples"] for e in estimates] == [31, 47]
    assert estimates[0]["sphere"] >= 0.01  # reached, but 31 samples show 10 of the 14 views: on it goes
    assert [e["views_measured"] for e in estimates] == [False, True]
    assert orders == list(range(48))


def test_a_scan_whose_target_is_not_reached_takes_n_and_records_each_batchs_estimate(env: Any) -> None:
    (until, estimates), orders = _scan_with_target(env, 1.0, 48)
    assert until == 1.0
    assert [e["samples"] for e in estimates] == [31, 47]
    assert all(0.0 <= e["sphere"] < 1.0 for e in estimates)
    assert orders == list(range(48))


def test_a_scan_whose_estimate_cannot_be_made_goes_on_to_its_ceiling(env: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    import btfscan.service.visits as visits_module
    from btfscan.reconstruction.base import ReconstructionError

    def broken(*_: Any) -> Any:
        raise ReconstructionError("no estimate today")

    monkeypatch.setattr(visits_module, "estimate", broken)
    (_, estimates), orders = _scan_with_target(env, 0.01, 40)
    assert estimates == []  # none made, none recorded
    assert orders == list(range(40))
