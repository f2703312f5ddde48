"""Direction sets and hemisphere plans: the sets the docs name (explanation/hemisphere.md), the product, what a
rig cannot reach."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from btfscan.cli import main
from btfscan.dataset import DatasetError, load_dataset
from btfscan.geometry import Direction
from btfscan.hemisphere import DirectionSet, HemispherePlan
from btfscan.rig.kinematics import AxisLimit, Kinematics, Unreachable


def rings(s: DirectionSet) -> dict[float, list[float]]:
    out: dict[float, list[float]] = {}
    for d in s.directions:
        out.setdefault(d.theta, []).append(d.phi)
    return out


def test_ubo81_is_the_bonn_set() -> None:
    s = DirectionSet.from_spec("ubo81")
    assert len(s.directions) == 81
    by_ring = rings(s)
    assert {t: len(p) for t, p in by_ring.items()} == {0.0: 1, 15.0: 6, 30.0: 12, 45.0: 18, 60.0: 20, 75.0: 24}
    for phis in by_ring.values():
        assert phis[0] == 0.0
        assert np.allclose(np.diff([*phis, 360.0]), 360.0 / len(phis))


def test_rings_space_neighbours_along_a_ring_like_the_rings() -> None:
    s = DirectionSet.from_spec("rings:15,75")
    assert [len(p) for p in rings(s).values()] == [1, 6, 12, 17, 21, 23]
    assert s == DirectionSet.from_spec({"theta_step": 15, "theta_max": 75})
    fine = DirectionSet.from_spec({"theta_step": 5, "theta_max": 90})
    for theta, phis in rings(fine).items():
        if theta > 0:
            along = 360.0 / len(phis) * math.sin(math.radians(theta))  # arc between neighbours, degrees
            assert 5.0 / 1.2 < along < 5.0 * 1.2


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("ubo82", "must be 'ubo81', 'rings:STEP,MAX'"),
        ("rings:15", "is not rings:THETA_STEP,THETA_MAX"),
        ({"theta_step": 0, "theta_max": 75}, "theta_step must be in (0, 90]"),
        ({"theta_step": 15, "theta_max": 95}, "theta_max must be in [0, 90]"),
        ({"theta_step": "15", "theta_max": 75}, "theta_step must be a number"),
        ({"theta_step": 15, "theta_max": 75, "phi": 3}, "unknown key 'phi'"),
        ({"theta_step": 0.1, "theta_max": 90}, "at most 10000 are allowed"),
        ({"theta_step": 5e-324, "theta_max": 89}, "more than 10000 directions"),
        ({"list": []}, "list must be a list of 1 to 10000"),
        ({"list": [[10, 0], [10, 0]]}, "the same direction twice"),
        ({"list": [[10, 0], [95, 0]]}, "list[1]: theta must be in [0, 90]"),
        ({"list": [[10, True]]}, "list[0] must be [theta, phi]"),
        ({"list": [[10, 0]], "theta_step": 3}, "unknown key 'theta_step'"),
    ],
)
def test_a_bad_direction_set_is_named(spec: object, message: str) -> None:
    with pytest.raises(ValueError, match=r"plan\.lights") as e:
        DirectionSet.from_spec(spec, "plan.lights")
    assert message in str(e.value)


def test_a_listed_set_is_its_directions_in_order() -> None:
    listed = DirectionSet.from_spec({"list": [[0, 0], [40, 90.5], [40, 270]]})
    assert listed.directions == (Direction(0, 0), Direction(40, 90.5), Direction(40, 270))
    assert DirectionSet.from_spec(listed.to_json()) == listed
    assert hash(DirectionSet.from_spec(listed.to_json())) == hash(listed)


def test_a_plan_is_every_pair_views_outer() -> None:
    plan = HemispherePlan.of("ubo81")
    assert plan.size == len(plan.pairs) == 6561
    assert plan.pairs[0] == (Direction(0, 0), Direction(0, 0))
    assert plan.pairs[1] == (Direction(15, 0), Direction(0, 0))  # the next light, same view
    assert plan.pairs[81] == (Direction(0, 0), Direction(15, 0))
    for k in (0, 1, 80, 81, 6560):
        assert plan.t_of(*plan.pairs[k]) == k
        assert plan.directions(plan.t((k,))) == plan.pairs[k]
    assert plan.grid.size == 6561
    with pytest.raises(ValueError, match="not a pair of the hemisphere plan"):
        plan.t_of(Direction(10, 0), Direction(0, 0))
    mixed = HemispherePlan.of("rings:45,45", "ubo81")
    assert len(mixed.lights.directions) == 7
    assert mixed.size == 7 * 81


def test_a_plan_round_trips_through_json() -> None:
    plan = HemispherePlan.of("ubo81", "rings:30,60")
    obj = json.loads(json.dumps(plan.to_json()))
    assert obj == {"kind": "hemisphere", "lights": "ubo81", "views": {"theta_step": 30.0, "theta_max": 60.0}}
    assert HemispherePlan.from_json(obj).pairs == plan.pairs
    with pytest.raises(ValueError, match=r"plan\.views must be"):
        HemispherePlan.from_json({"kind": "hemisphere", "lights": "ubo81"})
    with pytest.raises(ValueError, match="unknown key 'light'"):
        HemispherePlan.from_json({"kind": "hemisphere", "light": "ubo81", "views": "ubo81"})


def test_on_a_rig_the_unreachable_pairs_are_dropped_with_their_reason() -> None:
    plan = HemispherePlan.of("ubo81")
    paper = plan.on_rig(Kinematics())  # light arm at least 5 deg from the camera: light = view is out
    assert len(paper.excluded) == 81
    assert all(e.light == e.view and "5 deg from the camera" in e.reason for e in paper.excluded)
    assert len(paper.pairs) == 6480
    assert all(light != view for light, view in paper.pairs)

    narrow = Kinematics(pan=AxisLimit(-30.0, 30.0, 0.002))
    limited = plan.on_rig(narrow)
    reasons = {(e.light, e.view): e.reason for e in limited.excluded}
    assert reasons[(Direction(0, 0), Direction(45, 0))] == "pan 45.000 deg is beyond its limit 30 by 15.000 deg"
    assert len(limited.pairs) + len(limited.excluded) == plan.size
    for light, view in limited.pairs[::97]:  # what is kept, the rig reaches
        narrow.inverse(light, view)
    for e in limited.excluded[::97]:
        with pytest.raises(Unreachable):
            narrow.inverse(e.light, e.view)
    blind = Kinematics(pan=AxisLimit(-1.0, 1.0, 0.002), tilt=AxisLimit(0.0, 1.0, 0.001))  # views near the normal
    normal_light = HemispherePlan.of("rings:15,0", "rings:15,75")  # one light, at the normal
    with pytest.raises(ValueError, match="reaches only 0 of the plan's 80"):
        normal_light.on_rig(blind)


def test_simulate_writes_a_dense_hemisphere_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "dense"
    assert main(["simulate", "random:1003", str(out), "--plan", "rings:45,45", "--size", "16"]) == 0
    assert "wrote 49 images of random:1003" in capsys.readouterr().out
    ds = load_dataset(out)
    assert isinstance(ds.path, HemispherePlan)
    assert [(s.light, s.view) for s in ds.samples] == list(ds.path.pairs)
    assert ds.extra["simulated"]["recipe"]["kind"]
    first, other = ds.image(0), ds.image(8)
    assert first.shape == (16, 16, 3)
    assert not np.array_equal(first, other)
    with pytest.raises(DatasetError, match="a hemisphere scan"):
        ds.in_plane_path()
    assert main(["cylinder", str(out), str(tmp_path / "c.png")]) == 2
    assert "a hemisphere scan (49 samples); this needs an in-plane one" in capsys.readouterr().err
    assert main(["plan", str(out), "--strategy", "adaptive", "-n", "12", "--json"]) == 0
    planned = json.loads(capsys.readouterr().out)["samples"]
    assert len(planned) == 12
    assert len({tuple(p.values()) for p in planned}) == 12
    assert main(["simulate", "green-resin", str(tmp_path / "x"), "--lights", "ubo81", "--views", "rings:7"]) == 2
    assert "views: 'rings:7' is not rings:THETA_STEP,THETA_MAX" in capsys.readouterr().err
