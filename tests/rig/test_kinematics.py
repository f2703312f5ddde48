"""Kinematics: forward(inverse(d)) == d, solutions inside limits with least travel, clear unreachable errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from btfscan.geometry import Direction, InPlanePath
from btfscan.rig.kinematics import Axes, AxisLimit, Kinematics, Unreachable

K = Kinematics()
directions = st.builds(Direction, st.floats(0, 89.9), st.floats(0, 359.99))


def angle_between(a: Direction, b: Direction) -> float:
    return math.degrees(math.acos(float(np.clip(a.vector() @ b.vector(), -1, 1))))


def gap(light: Direction, view: Direction) -> float:
    return angle_between(light, view)


@settings(max_examples=300, deadline=None)
@given(
    light=directions,
    view=directions,
    start=st.builds(Axes, st.floats(-90, 90), st.floats(0, 90), st.floats(-720, 720), st.floats(-720, 720)),
)
def test_forward_of_inverse_is_the_request_within_resolution(light: Direction, view: Direction, start: Axes) -> None:
    assume(gap(light, view) >= K.min_light_to_camera + 0.01)
    axes = K.inverse(light, view, start)
    K.check(axes)
    got_light, got_view = K.forward(axes)
    assert angle_between(got_light, light) < 0.01
    assert angle_between(got_view, view) < 0.01
    for name in ("pan", "tilt", "roll", "light"):  # on the axis' step grid
        step = K.limit(name).resolution
        value = getattr(axes, name)
        assert abs(value / step - round(value / step)) < 1e-6
    assert abs(axes.roll - start.roll) <= 180 + 1e-6  # endless axes take the short way round
    assert abs(axes.light - start.light) <= 180 + 1e-6


@settings(max_examples=200, deadline=None)
@given(axes=st.builds(Axes, st.floats(-89, 89), st.floats(0, 89), st.floats(-180, 180), st.floats(-175, 175)))
def test_inverse_of_forward_is_an_equivalent_position(axes: Axes) -> None:
    assume(abs(axes.light) >= 5.01)
    try:
        light, view = K.forward(axes)
    except Unreachable:  # the light behind the sample
        return
    assume(gap(light, view) >= 5.01 and view.theta < 89.9 and light.theta < 89.9)
    again = K.inverse(light, view, axes)
    got = K.forward(again)
    assert angle_between(got[0], light) < 0.01
    assert angle_between(got[1], view) < 0.01


@pytest.mark.parametrize("t", [-79, -40, -5, 0, 5, 33, 79])
def test_the_in_plane_path_is_pan_t_with_a_fixed_light(t: float) -> None:
    path = InPlanePath()
    axes = K.inverse(*path.directions(t))
    assert axes == Axes(pan=t, tilt=0.0, roll=0.0, light=10.0)
    light, view = K.forward(axes)
    assert path.t_of(light, view) == pytest.approx(t, abs=1e-6)


def test_least_travel_chooses_among_equivalent_solutions() -> None:
    light, view = InPlanePath().directions(20)
    # from a stage that sits at light -10 and roll 180, the mirrored solution is nearer
    axes = K.inverse(light, view, Axes(pan=-15, tilt=0, roll=180, light=-10))
    assert axes.light == pytest.approx(-10)
    assert axes.pan == pytest.approx(-20)
    assert abs(axes.roll) == pytest.approx(180)
    # endless axes unwrap towards the current position
    assert K.inverse(light, view, Axes(light=370, roll=720)).light == pytest.approx(370)


def test_light_too_close_to_the_camera_says_by_how_much() -> None:
    with pytest.raises(Unreachable, match=r"must stay 5 deg from the camera \(short by 2\.000 deg\)") as e:
        K.inverse(Direction(13, 0), Direction(10, 0))
    assert e.value.axis == "light"
    with pytest.raises(Unreachable, match=r"light arm would be 3\.000 deg from the camera"):
        K.check(Axes(light=-3))


def test_limits_of_the_stage_are_named() -> None:
    narrow = Kinematics(tilt=AxisLimit(0, 30, 0.001))
    assert K.inverse(Direction(60, 90), Direction(60, 0)).tilt == pytest.approx(50.768)
    with pytest.raises(Unreachable, match=r"tilt 50\.768 deg is beyond its limit 30 by 20\.768 deg"):
        narrow.inverse(Direction(60, 90), Direction(60, 0))
    with pytest.raises(Unreachable, match=r"pan 95\.000 deg is beyond its limit 90"):
        K.check(Axes(pan=95, light=20))
    with pytest.raises(Unreachable, match="below the sample's horizon"):
        K.forward(Axes(light=170))


KINEMATICS = (
    Kinematics(),
    Kinematics(pan=AxisLimit(-30.0, 30.0, 0.002)),
    Kinematics(roll=AxisLimit(-100.0, 100.0, 0.002), light=AxisLimit(-170.0, 170.0, 0.002), min_light_to_camera=12.0),
)


@pytest.mark.parametrize("kinematics", KINEMATICS, ids=["paper", "pan 30", "roll and light limited"])
def test_inverse_many_is_inverse_pair_by_pair(kinematics: Kinematics) -> None:
    rng = np.random.default_rng(7)
    pairs = [(Direction(0.0, 0.0), Direction(0.0, 0.0)), (Direction(0.0, 0.0), Direction(90.0, 0.0))]
    pairs += [
        (Direction(float(a), float(b)), Direction(float(c), float(d)))
        for a, b, c, d in zip(
            rng.uniform(0, 90, 400),
            rng.uniform(0, 360, 400),
            rng.uniform(0, 90, 400),
            rng.uniform(0, 360, 400),
            strict=True,
        )
    ]
    pairs += [(Direction(45.0, 180.0), Direction(45.0, 0.0)), (Direction(0.0, 0.0), Direction(3.0, 0.0))]
    for current in (None, Axes(pan=10.0, roll=80.0, light=-150.0)):
        poses, errors = kinematics.inverse_many(pairs, current)
        for (light, view), pose, error in zip(pairs, poses, errors, strict=True):
            try:
                want = kinematics.inverse(light, view, current)
            except Unreachable as e:
                expected: Unreachable | None = e
            else:
                expected = None
                np.testing.assert_allclose(pose, [want.pan, want.tilt, want.roll, want.light], atol=1e-9)
            assert (str(error), getattr(error, "axis", None)) == (str(expected), getattr(expected, "axis", None))
            assert np.isnan(pose).all() == (expected is not None)
    assert any(e is not None for e in errors)
    assert any(e is None for e in errors)


def test_inverse_many_of_nothing_is_empty() -> None:
    poses, errors = Kinematics().inverse_many([])
    assert poses.shape == (0, 4)
    assert errors == []
