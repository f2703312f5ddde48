"""The contract every stage keeps, run against the simulated stage, the SHOT-304GS driver talking to its
simulator over a real pty and over TCP, and the AZ driver over RTU on a pty, RTU through a TCP bridge and
Modbus TCP through a gateway."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from pymodbus.constants import ExcCodes

from btfscan.rig.az import AzStage
from btfscan.rig.errors import DeviceError, LimitHit, OutOfRange, StageTimeout
from btfscan.rig.kinematics import Axes
from btfscan.rig.shot import ShotStage
from btfscan.rig.sim_az import AzSimulator
from btfscan.rig.sim_shot import ShotSimulator
from btfscan.rig.stage import SimulatedStage

SCALE = 0.1  # a 10-degree pan move takes about 0.1 s


LOOP: list[asyncio.AbstractEventLoop] = []


def run(coro: Any) -> Any:
    """Run on the test's one event loop (a driver's client belongs to the loop it was opened in)."""
    return LOOP[-1].run_until_complete(coro)


@pytest.fixture(autouse=True)
def loop() -> Iterator[None]:
    LOOP.append(asyncio.new_event_loop())
    yield
    LOOP.pop().close()


@dataclass
class Rig:
    stage: Any
    device: Any

    def trip(self, axis: str, low: float, high: float) -> None:
        if self.device is None:
            self.stage.hardware_limits[axis] = (low, high)
        else:
            self.device.faults.limits[axis] = (low, high)

    def fail_next_start(self) -> None:
        """The next move fails after the controller has started it: SHOT garbles its reply to G: (which it
        obeyed), an AZ tilt driver refuses its write after pan is already running."""
        if isinstance(self.device, ShotSimulator):
            self.device.faults.only, self.device.faults.garble = "G:", 1
        elif isinstance(self.device, AzSimulator):
            self.device.faults.refuse["tilt"] = ExcCodes.DEVICE_FAILURE
        else:
            pytest.skip("the simulated stage has no wire: nothing can fail once its move has started")

    def sent(self) -> int:
        if isinstance(self.device, AzSimulator):
            return len(self.device.writes)
        return len(self.device.received) if self.device else 0


@pytest.fixture(params=["simulated", "shot-pty", "shot-tcp", "az-pty", "az-tcp", "az-modbus-tcp"])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    if request.param == "simulated":
        yield Rig(SimulatedStage(time_scale=SCALE), None)
        return
    if request.param.startswith("az"):
        az = AzSimulator(time_scale=SCALE)
        if request.param == "az-pty":
            url = az.serve_pty()
        elif request.param == "az-tcp":
            url = f"socket://127.0.0.1:{az.start()}"
        else:
            url = f"modbus-tcp://127.0.0.1:{az.start(framing='tcp')}"
        stage = AzStage(url, timeout=0.5, parity="N")
        run(stage.connect())
        yield Rig(stage, az)
        run(stage.close())
        az.close()
        return
    device = ShotSimulator(time_scale=SCALE)
    url = device.serve_pty() if request.param == "shot-pty" else f"socket://127.0.0.1:{device.serve_tcp()}"
    stage = ShotStage(url, timeout=0.5)
    yield Rig(stage, device)
    run(stage.close())
    device.close()


def test_home_and_position(rig: Rig) -> None:
    async def go() -> Axes:
        await rig.stage.move_to(Axes(pan=3, light=20))
        await rig.stage.wait_idle(5)
        await rig.stage.home()
        return await rig.stage.wait_idle(5)

    assert run(go()) == Axes()


def test_a_move_reaches_its_target_and_is_busy_on_the_way(rig: Rig) -> None:
    target = Axes(pan=-30.5, tilt=12.25, roll=400.0, light=-170.0)

    async def go() -> tuple[bool, Axes, bool]:
        await rig.stage.move_to(target)
        busy = (await rig.stage.status()).busy
        reached = await rig.stage.wait_idle(10)
        return busy, reached, (await rig.stage.status()).busy

    busy, reached, busy_after = run(go())
    assert busy
    assert reached == target
    assert not busy_after


def test_stop_halts_a_move_on_the_way(rig: Rig) -> None:
    async def go() -> Axes:
        await rig.stage.move_to(Axes(pan=80))
        await asyncio.sleep(0.15)
        await rig.stage.stop()
        assert not (await rig.stage.status()).busy
        return await rig.stage.position()

    here = run(go())
    assert 0 < here.pan < 80


def test_soft_limits_refuse_before_anything_is_sent(rig: Rig) -> None:
    sent = rig.sent()
    with pytest.raises(OutOfRange, match=r"pan: 95 deg is outside the soft limits -90\.\.90 deg \(by 5 deg\)"):
        run(rig.stage.move_to(Axes(pan=95)))
    with pytest.raises(OutOfRange, match="tilt"):
        run(rig.stage.move_to(Axes(tilt=-1)))
    assert rig.sent() == sent


def test_a_move_that_overruns_its_timeout_is_stopped(rig: Rig) -> None:
    async def go() -> bool:
        await rig.stage.move_to(Axes(pan=-90))
        with pytest.raises(StageTimeout, match=r"did not finish within 0\.05 s"):
            await rig.stage.wait_idle(0.05)
        return bool((await rig.stage.status()).busy)

    assert run(go()) is False


def test_a_limit_sensor_stops_the_axis_and_says_which(rig: Rig) -> None:
    rig.trip("tilt", 0, 45)

    async def go() -> None:
        await rig.stage.move_to(Axes(tilt=60))
        await rig.stage.wait_idle(10)

    with pytest.raises(LimitHit, match="limit sensor on tilt"):
        run(go())
    assert run(rig.stage.position()).tilt == pytest.approx(45)


def test_stop_gets_through_while_someone_waits_on_the_move(rig: Rig) -> None:
    async def go() -> Axes:
        await rig.stage.move_to(Axes(pan=-85, light=-170))
        waiter = asyncio.ensure_future(rig.stage.wait_idle(30))  # polls the controller meanwhile
        await asyncio.sleep(0.1)
        await rig.stage.stop()
        return await asyncio.wait_for(waiter, 5)

    reached = run(go())
    # the stop got between the waiter's polls and reached the controller long before the move could end
    assert -85 < reached.pan < -5


def test_a_fault_while_a_move_starts_leaves_the_stage_stopped(rig: Rig) -> None:
    rig.fail_next_start()

    async def go() -> tuple[bool, Axes]:
        with pytest.raises(DeviceError):
            await rig.stage.move_to(Axes(pan=80, tilt=30))
        await asyncio.sleep(0.2)  # long enough for pan to get far, had it not been stopped
        return (await rig.stage.status()).busy, await rig.stage.position()

    busy, here = run(go())
    assert not busy
    assert 0 <= here.pan < 40
