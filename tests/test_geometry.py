from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from btfscan.geometry import Axis, Direction, DirectionList, Grid, InPlanePath, PlanFieldError
from btfscan.plans import plan_from_json


def test_direction_vector_follows_the_sample_frame() -> None:
    np.testing.assert_allclose(Direction(0, 0).vector(), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(Direction(90, 0).vector(), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(Direction(90, 90).vector(), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(Direction(30, 180).vector(), [-0.5, 0, math.sqrt(3) / 2], atol=1e-12)


@pytest.mark.parametrize(("theta", "phi"), [(-1, 0), (91, 0), (10, 360), (10, -0.5), (float("nan"), 0)])
def test_direction_rejects_out_of_range_angles(theta: float, phi: float) -> None:
    with pytest.raises(ValueError, match=r"theta|phi|finite"):
        Direction(theta, phi)


@given(st.floats(-90, 90))
def test_signed_angles_round_trip(t: float) -> None:
    d = Direction.from_signed(t)
    assert d.phi == (0.0 if t >= 0 else 180.0)
    assert d.signed() == t


def test_signed_angle_rejects_off_plane_directions() -> None:
    with pytest.raises(ValueError, match="not in the plane"):
        Direction(30, 90).signed()


def test_paper_path_has_159_points_and_the_light_ten_degrees_behind() -> None:
    path = InPlanePath()
    assert path.axis.steps == 158
    assert path.grid.size == 159
    light, view = path.directions(-79)
    assert (view.theta, view.phi) == (79, 180)
    assert (light.theta, light.phi) == (89, 180)
    light, view = path.directions(5)
    assert (light.theta, light.phi, view.theta, view.phi) == (5, 180, 5, 0)  # the mirror direction
    assert path.t_of(light, view) == 5


def test_grid_positions_are_exact_for_decimal_resolutions() -> None:
    axis = Axis(-1.0, 1.0, 0.1)
    assert axis.steps == 20
    assert [axis.value(k) for k in (0, 3, 10, 20)] == [-1.0, -0.7, 0.0, 1.0]
    assert axis.index(0.3) == 13
    with pytest.raises(ValueError, match=r"not on the 0\.1-degree grid"):
        axis.index(0.35)
    with pytest.raises(ValueError, match="outside the range"):
        axis.index(1.1)


def test_axis_and_path_reject_inconsistent_ranges() -> None:
    with pytest.raises(ValueError, match="whole number"):
        Axis(0, 10, 3)
    with pytest.raises(ValueError, match="greater than start"):
        Axis(5, 5, 1)
    with pytest.raises(ValueError, match="positive"):
        Axis(0, 5, 0)
    with pytest.raises(PlanFieldError, match="light below the horizon at the path's start") as refused:
        InPlanePath(-85, 85, 1, -10)
    assert refused.value.field == "light_offset"
    with pytest.raises(PlanFieldError, match="view below the horizon") as refused:
        InPlanePath(-30, 95, 1, -10)
    assert refused.value.field == "stop"


def test_grid_contains_only_integer_points_in_range() -> None:
    grid = Grid((Axis(0, 10, 1), Axis(0, 4, 2)))
    assert grid.contains((10, 2))
    assert not grid.contains((11, 0))
    assert not grid.contains((1,))
    with pytest.raises(ValueError, match="not on the grid"):
        grid.check((0, 3))


def test_path_json_round_trip_and_errors() -> None:
    path = InPlanePath(-40, 40, 0.5, -5)
    assert InPlanePath.from_json(path.to_json()) == path
    with pytest.raises(ValueError, match="kind"):
        InPlanePath.from_json({"kind": "full"})
    with pytest.raises(ValueError, match=r"path.start must be a number"):
        InPlanePath.from_json({"kind": "in-plane", "start": "a"})


def test_a_list_of_directions_is_a_path_in_the_order_given() -> None:
    pairs = (
        (Direction(30, 0), Direction(10, 0)),
        (Direction(45, 90), Direction(20, 270)),
        (Direction(60, 10), Direction(0, 0)),
    )
    plan = DirectionList(pairs)
    assert plan.grid.size == 3
    assert [plan.directions(plan.t((k,))) for k in range(3)] == list(pairs)
    assert plan.t_of(Direction(45, 90), Direction(20, 270)) == 1.0
    assert plan_from_json(plan.to_json()) == plan
    assert plan_from_json(InPlanePath().to_json()) == InPlanePath()
    with pytest.raises(ValueError, match="not in the plan's list"):
        plan.t_of(Direction(45, 91), Direction(20, 270))
    with pytest.raises(ValueError, match="at least 2"):
        DirectionList(pairs[:1])
    with pytest.raises(ValueError, match=r"same .* pair twice"):
        DirectionList((pairs[0], pairs[0]))
    bad = {"kind": "directions", "directions": [{"light": {"theta": 95, "phi": 0}, "view": {"theta": 0, "phi": 0}}] * 2}
    with pytest.raises(ValueError, match=r"plan.directions\[0\]: theta must be in \[0, 90\]"):
        plan_from_json(bad)
    with pytest.raises(ValueError, match="plan kind 'sphere' is not supported"):
        plan_from_json({"kind": "sphere"})
