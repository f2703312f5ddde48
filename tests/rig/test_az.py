"""The AZ driver against its Modbus simulator: the register layout, alarms, exceptions and late replies."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from btfscan.rig.az import DIRECT_DATA, AzStage, alarm_text, int32, words
from btfscan.rig.errors import Alarm, ConnectionLost, DeviceError, OutOfRange, StageTimeout
from btfscan.rig.kinematics import Axes
from btfscan.rig.sim_az import AzSimulator
from btfscan.rig.stage import default_axes


@pytest.fixture
def loop() -> Iterator[asyncio.AbstractEventLoop]:
    lp = asyncio.new_event_loop()
    yield lp
    lp.close()


@pytest.fixture
def device() -> Iterator[AzSimulator]:
    sim = AzSimulator(time_scale=0.0)
    sim.port = sim.start()  # type: ignore[attr-defined]
    yield sim
    sim.close()


@pytest.fixture
def stage(device: AzSimulator, loop: asyncio.AbstractEventLoop) -> Iterator[AzStage]:
    s = AzStage(f"socket://127.0.0.1:{device.port}", timeout=0.3, retries=0)  # type: ignore[attr-defined]
    yield s
    loop.run_until_complete(s.close())


def test_words_are_32_bit_signed_upper_first() -> None:
    assert words([1, -1, 0x12345678]) == [0, 1, 0xFFFF, 0xFFFF, 0x1234, 0x5678]
    assert int32(0xFFFF, 0xFFFE) == -2
    assert alarm_text(0x30) == "alarm 0x30 (overload)"
    assert alarm_text(0x99) == "alarm 0x99 (undocumented code)"


def test_a_move_is_one_direct_data_write_per_axis(stage: AzStage, device: AzSimulator, loop: Any) -> None:
    loop.run_until_complete(stage.move_to(Axes(pan=-2.0, tilt=1.5, roll=0, light=12)))
    moves = [(name, regs) for name, address, regs in device.writes if address == DIRECT_DATA]
    assert [name for name, _ in moves] == ["pan", "tilt", "roll", "light"]
    fields = [int32(moves[0][1][i], moves[0][1][i + 1]) for i in range(0, 16, 2)]
    assert fields == [0, 1, -1000, 10000, 20000, 20000, 1000, 1]  # no., absolute, steps, Hz, Hz/s, Hz/s, 100 %, go
    assert loop.run_until_complete(stage.wait_idle(5)) == Axes(pan=-2.0, tilt=1.5, roll=0, light=12)


def test_an_alarm_mid_move_stops_everything_and_names_axis_and_code(
    stage: AzStage, device: AzSimulator, loop: Any
) -> None:
    device.time_scale = 0.05
    device.faults.alarm["roll"] = (0x30, 0.5)

    async def go() -> None:
        await stage.move_to(Axes(roll=90))
        await stage.wait_idle(5)

    with pytest.raises(Alarm, match=r"roll: alarm 0x30 \(overload\) during the move started by write 0x0058; all axes"):
        loop.run_until_complete(go())
    assert (loop.run_until_complete(stage.status())).alarm == "roll: alarm 0x30 (overload)"
    # an alarmed driver refuses operations until its alarm is reset
    with pytest.raises(DeviceError, match=r"roll \(id 3\): write 0x0058: Modbus exception 4 \(device failure\)"):
        loop.run_until_complete(stage.move_to(Axes()))
    loop.run_until_complete(stage.reset_alarms())
    assert loop.run_until_complete(stage.status()).alarm is None
    loop.run_until_complete(stage.move_to(Axes()))


def test_a_reply_later_than_the_timeout_is_a_timeout(stage: AzStage, device: AzSimulator, loop: Any) -> None:
    device.faults.delay = 1.0
    with pytest.raises(StageTimeout, match=r"AZ pan \(id 1\): read 0x0120: no valid reply"):
        loop.run_until_complete(stage.position())


def test_nobody_listening_is_a_lost_connection(loop: Any) -> None:
    sim = AzSimulator()
    port = sim.start()
    sim.close()
    s = AzStage(f"socket://127.0.0.1:{port}", timeout=0.2, retries=0)
    with pytest.raises(ConnectionLost, match="cannot connect"):
        loop.run_until_complete(s.position())
    loop.run_until_complete(s.close())


@pytest.fixture(scope="module")
def shared_az() -> Iterator[tuple[AzSimulator, AzStage, asyncio.AbstractEventLoop]]:
    lp = asyncio.new_event_loop()
    sim = AzSimulator(time_scale=0.0)
    stage = AzStage(f"socket://127.0.0.1:{sim.start()}", timeout=0.5, retries=0)
    yield sim, stage, lp
    lp.run_until_complete(stage.close())
    lp.close()
    sim.close()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(axes=st.builds(Axes, st.floats(-200, 200), st.floats(-50, 150), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)))
def test_no_frame_ever_leaves_a_soft_limit(
    shared_az: tuple[AzSimulator, AzStage, asyncio.AbstractEventLoop], axes: Axes
) -> None:
    sim, stage, lp = shared_az
    sim.writes.clear()
    try:
        lp.run_until_complete(stage.move_to(axes))
    except OutOfRange:
        assert sim.writes == []
        return
    config = default_axes()
    for name, address, regs in sim.writes:
        if address == DIRECT_DATA:
            c = config[name]
            degrees = int32(regs[4], regs[5]) / c.pulses_per_degree
            if c.low is not None and c.high is not None:
                assert c.low <= degrees <= c.high


def test_a_busy_driver_is_asked_again_and_named_when_it_stays_busy(loop: Any) -> None:
    sim = AzSimulator(time_scale=0.0)
    stage = AzStage(f"modbus-tcp://127.0.0.1:{sim.start(framing='tcp')}", timeout=0.3, retries=2)
    try:
        sim.faults.busy = 2
        assert loop.run_until_complete(stage.position()) == Axes()  # two busy answers, then the reply
        sim.faults.busy = 3
        with pytest.raises(
            DeviceError, match=r"AZ pan \(id 1\): read 0x0120: Modbus exception 6 \(device busy\) after 3"
        ):
            loop.run_until_complete(stage.position())
    finally:
        loop.run_until_complete(stage.close())
        sim.close()


def test_a_port_another_program_holds_is_refused_with_the_reason(loop: Any) -> None:
    """RTU on a serial line: pymodbus opens it exclusively; a second opener is told why it cannot have it."""
    sim = AzSimulator(time_scale=0.0)
    port = sim.serve_pty()
    first, second = (AzStage(port, timeout=0.5, retries=0, parity="N") for _ in range(2))  # a pty: no even parity
    try:
        assert loop.run_until_complete(first.position()) == Axes()
        with pytest.raises(ConnectionLost, match=f"AZ drivers at {port}: cannot open the port .*exclusively lock"):
            loop.run_until_complete(second.position())
        assert loop.run_until_complete(first.position()) == Axes()  # the first goes on
    finally:
        loop.run_until_complete(first.close())
        loop.run_until_complete(second.close())
        sim.close()
