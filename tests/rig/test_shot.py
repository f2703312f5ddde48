"""The SHOT-304GS driver against its simulator: the wire format, retries, and each fault becoming a clear error."""

from __future__ import annotations

import asyncio
import re
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from btfscan.materials import Material
from btfscan.rig.camera import VirtualCamera
from btfscan.rig.errors import ConnectionLost, DeviceError, LimitHit, OutOfRange, StageTimeout
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.rig import Rig
from btfscan.rig.shot import (
    STATUS_LENGTH,
    ShotStage,
    ShotStatus,
    format_move,
    format_status,
    limit_axes,
    parse_status,
)
from btfscan.rig.sim_shot import ShotSimulator
from btfscan.rig.stage import default_axes


def run(coro: Any) -> Any:
    return asyncio.run(coro)


@pytest.fixture
def device() -> Iterator[ShotSimulator]:
    sim = ShotSimulator(time_scale=0.0)
    yield sim
    sim.close()


@pytest.fixture
def stage(device: ShotSimulator) -> Iterator[ShotStage]:
    s = ShotStage(f"socket://127.0.0.1:{device.serve_tcp()}", timeout=0.2, retries=2)
    yield s
    run(s.close())


def test_status_line_is_49_characters_and_round_trips() -> None:
    status = ShotStatus((-1000, 0, 123456789, 42), True, "K", True)
    line = format_status(status)
    assert len(line) == STATUS_LENGTH
    assert line.startswith("-     1000,+        0,+123456789,+       42,K,K,B")
    assert parse_status(line) == status
    for bad in ("", line[:-1], line.replace("K,K,B", "K,Z,B"), line.replace(",", ";")):
        with pytest.raises(ValueError, match=r"status|ACK2"):
            parse_status(bad)  # the message names the line


def test_the_limit_field_is_a_hex_digit_of_axis_bits_and_every_axis_on_a_limit_is_named() -> None:
    assert limit_axes("K") == ()
    assert limit_axes("1") == ("pan",)
    assert limit_axes("4") == ("roll",)
    assert limit_axes("A") == ("tilt", "light")
    assert limit_axes("F") == limit_axes("W") == ("pan", "tilt", "roll", "light")
    for bad in ("L", "0", "G", "?"):
        with pytest.raises(ValueError, match="ACK2"):
            limit_axes(bad)
    line = format_status(ShotStatus((0, 0, 0, 0), True, "5", False))
    assert parse_status(line).sensor == "5"


def test_a_status_with_two_axes_on_their_limits_names_both(stage: ShotStage, device: ShotSimulator) -> None:
    device.faults.limits = {"pan": (-10, 10), "roll": (-5, 5)}
    run(stage.move_to(Axes(pan=20, roll=30)))
    with pytest.raises(LimitHit, match=r"limit sensor on pan, roll \(ACK2 5\)"):
        run(stage.wait_idle(5))
    assert run(stage.status()).limits == ("pan", "roll")


def test_a_controller_gone_silent_is_reported_by_its_first_fault(stage: ShotStage, device: ShotSimulator) -> None:
    kin = Kinematics()
    rig = Rig("t", stage, VirtualCamera(Material("green-resin", 8), stage, kin), kin)
    device.motion.time_scale = 1.0

    async def go() -> None:
        moving = asyncio.ensure_future(rig.move_to(Axes(pan=60, light=30)))  # about 3 s at real time
        await asyncio.sleep(0.2)
        device.faults.drop = 1000  # silent from here on, to the stop included
        await moving

    with pytest.raises(StageTimeout) as caught:
        run(go())
    message = str(caught.value)
    assert message.startswith("SHOT-304GS: 'Q:' failed after 3 tries: no reply")  # the first cause, first
    assert "the stop after it failed too" in message
    assert "'L:E' failed after 3 tries" in message


def test_move_command_format() -> None:
    assert format_move([1000, -250, 0, 5]) == "A:W+P1000-P250+P0+P5"


def test_a_move_sends_absolute_pulses_then_go(stage: ShotStage, device: ShotSimulator) -> None:
    run(stage.move_to(Axes(pan=2.5, tilt=-0.0, roll=-1.0, light=10.0)))
    assert device.received[-2:] == ["A:W+P1250+P0-P500+P5000", "G:"]


def test_speed_profiles_reach_the_controller(stage: ShotStage, device: ShotSimulator) -> None:
    run(stage.configure_speeds())
    assert [c for c in device.received if c.startswith("D:")] == [
        "D:1S1000F10000R450",
        "D:2S1000F10000R450",
        "D:3S1500F15000R450",
        "D:4S1000F10000R450",
    ]
    assert device.config["pan"].profile.speed == pytest.approx(20.0)


def test_a_dropped_or_garbled_reply_is_retried(stage: ShotStage, device: ShotSimulator) -> None:
    device.faults.drop = 1
    assert run(stage.position()) == Axes()
    device.faults.garble = 2
    assert run(stage.position()) == Axes()
    assert device.received.count("Q:") == 5


def test_persistent_silence_is_a_timeout_naming_the_command(stage: ShotStage, device: ShotSimulator) -> None:
    device.faults.drop = 3
    with pytest.raises(StageTimeout, match=r"'Q:' failed after 3 tries: no reply within 0\.2 s"):
        run(stage.position())


def test_persistent_garbage_is_a_device_error_with_the_last_reply(stage: ShotStage, device: ShotSimulator) -> None:
    device.faults.garble = 3
    with pytest.raises(DeviceError, match=r"'H:W' failed after 3 tries: garbled reply 'K\?'"):
        run(stage.home())


def test_a_refused_command_is_a_device_error(stage: ShotStage, device: ShotSimulator) -> None:
    device.motion.time_scale = 1.0
    run(stage.move_to(Axes(pan=80)))  # busy for seconds: the controller answers NG to the next move
    with pytest.raises(DeviceError, match=r"refused 'A:W\+P0\+P0\+P0\+P0' \(NG\)"):
        run(stage.move_to(Axes()))
    run(stage.stop())  # stop is always taken


def test_a_late_reply_still_counts_within_the_timeout(stage: ShotStage, device: ShotSimulator) -> None:
    device.faults.delay = 0.1
    assert run(stage.position()) == Axes()


def test_a_port_another_program_holds_is_refused_with_the_reason(device: ShotSimulator) -> None:
    port = device.serve_pty()
    first = ShotStage(port, timeout=0.5)
    try:
        assert run(first.position()) == Axes()
        with pytest.raises(ConnectionLost, match=f"SHOT-304GS at {port}: cannot open the port .*exclusively lock"):
            ShotStage(port, timeout=0.5)  # a second server on another database, a terminal left open
        assert run(first.position()) == Axes()  # the first goes on
    finally:
        run(first.close())
    run(ShotStage(port, timeout=0.5).close())  # free again once the first let go


def test_a_closed_connection_is_reported(device: ShotSimulator) -> None:
    with pytest.raises(ConnectionLost, match="cannot open the port"):
        ShotStage("/dev/does-not-exist")
    s = ShotStage(f"socket://127.0.0.1:{device.serve_tcp()}", timeout=0.2, retries=0)
    device.close()
    with pytest.raises(ConnectionLost, match="connection lost during 'Q:'"):
        run(s.position())
    run(s.close())


@pytest.fixture(scope="module")
def shared() -> Iterator[tuple[ShotSimulator, ShotStage]]:
    sim = ShotSimulator(time_scale=0.0)
    stage = ShotStage(f"socket://127.0.0.1:{sim.serve_tcp()}", timeout=2.0)  # a loaded machine answers late
    yield sim, stage
    run(stage.close())
    sim.close()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(axes=st.builds(Axes, st.floats(-200, 200), st.floats(-50, 150), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)))
def test_no_command_ever_leaves_a_soft_limit(shared: tuple[ShotSimulator, ShotStage], axes: Axes) -> None:
    sim, stage = shared
    sim.received.clear()
    try:
        run(stage.move_to(axes))
    except OutOfRange:
        assert sim.received == []
        return
    config = default_axes()
    # one move command; on a loaded machine a late reply may have it sent again (A:W is safe to repeat), the same
    moves = [c for c in sim.received if c.startswith("A:W")]
    assert moves
    assert set(moves) == {moves[0]}
    move = moves[0]
    pulses = [int(s + p) for s, p in re.findall(r"([+-])P(\d+)", move)]
    for value, name in zip(pulses, ("pan", "tilt", "roll", "light"), strict=True):
        c = config[name]
        if c.low is not None and c.high is not None:
            assert c.low <= value / c.pulses_per_degree <= c.high
