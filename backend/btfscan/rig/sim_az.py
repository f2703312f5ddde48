"""Simulated AZ drivers: a pymodbus server (RTU over a pty or TCP) with one device per axis and real motion timing.

Contract: the same registers as `btfscan.rig.az` documents; `start()` serves RTU over TCP (a transparent bridge) or
Modbus TCP (a gateway, `framing="tcp"`) on a port the OS picks and returns it, `serve_pty()` serves RTU on a
serial line (a pty) and returns the driver's device path. Faults: an alarm raised part-way through a move, late
replies, limit sensors (overtravel alarm 0x66), a Modbus exception on the next direct-data write of an axis,
or at random: a share of all exchanges late, answered with an exception, or alarmed mid-move (seeded).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

from pymodbus import FramerType
from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from btfscan.rig.az import (
    ALM_A,
    ALM_RST,
    BUSY,
    DIRECT_DATA,
    FEEDBACK_POSITION,
    IN_POS,
    INPUT_COMMAND,
    MOVE,
    OUTPUT_STATUS,
    READY,
    STOP,
    ZHOME,
    int32,
    words,
)
from btfscan.rig.faults import RandomFaults
from btfscan.rig.kinematics import AXIS_NAMES, Axes
from btfscan.rig.motion import Profile
from btfscan.rig.stage import AxisConfig, AxisMotion, default_axes

REGISTERS = 0x0200


@dataclass
class DriverState:
    """What one driver holds besides its motion: its alarm code and its last input command."""

    alarm: int = 0
    inputs: int = 0


AZ_FAULTS: tuple[str, ...] = ("late", "exception", "alarm")  # the kinds of random fault


@dataclass
class AzFaults:
    alarm: dict[str, tuple[int, float]] = field(default_factory=dict)  # axis -> (code, seconds into the move)
    delay: float = 0.0  # seconds before every reply
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)  # axis -> sensor positions (deg)
    refuse: dict[str, ExcCodes] = field(default_factory=dict)  # axis -> exception for its next move write
    busy: int = 0  # the next requests (of any axis) answered "device busy"
    late_s: float = 1.0  # how late a random late reply is (longer than a driver's timeout)
    chance: RandomFaults = field(default_factory=lambda: RandomFaults(AZ_FAULTS))  # faults at random


class AzSimulator:
    """Four AZ drivers (device ids 1..4: pan, tilt, roll, light) behind a Modbus RTU-over-TCP gateway."""

    def __init__(
        self,
        config: dict[str, AxisConfig] | None = None,
        time_scale: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = dict(config or default_axes())
        self.motion = AxisMotion(self.config, time_scale, clock)
        self.axes = {n: DriverState() for n in AXIS_NAMES}
        self.faults = AzFaults()
        self.writes: list[tuple[str, int, list[int]]] = []
        self.requests = 0  # every request served, reads too
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: ModbusTcpServer | ModbusSerialServer | None = None
        self._bridging = False

    # -- the devices --------------------------------------------------------------------------------------
    @property
    def time_scale(self) -> float:
        return self.motion.time_scale

    @time_scale.setter
    def time_scale(self, value: float) -> None:
        self.motion.time_scale = value

    def _here(self, name: str) -> tuple[float, bool]:
        """(position in degrees, moving) of an axis now, with any scheduled alarm applied."""
        m = self.motion
        if name in self.faults.alarm and self.axes[name].alarm == 0 and m.distance(name) != 0:
            code, after = self.faults.alarm[name]
            if m.elapsed(name) >= after:
                del self.faults.alarm[name]
                m.place(name, m.start[name] + self.config[name].profile.travelled(m.distance(name), after))
                self.axes[name].alarm = code
                return m.position(name), False
        return m.position(name), m.moving(name)

    def _go(self, name: str, degrees: float) -> None:
        here, _ = self._here(name)
        if name in self.faults.limits:
            low, high = self.faults.limits[name]
            if not low <= degrees <= high:
                degrees = min(max(degrees, low), high)
                self.faults.alarm[name] = (0x66, self.config[name].profile.duration(degrees - here))
        self.motion.go(Axes(**{name: degrees}), (name,))

    async def _action(
        self,
        name: str,
        func_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        self.requests += 1
        chance = self.faults.chance.pick()
        if self.faults.delay or chance == "late":
            await asyncio.sleep(self.faults.delay + (self.faults.late_s if chance == "late" else 0.0))
        if chance == "exception" or self.faults.busy:
            self.faults.busy = max(0, self.faults.busy - 1)
            return ExcCodes.DEVICE_BUSY
        if values is None:
            self._refresh(name, registers, start_address)
            return None
        regs = [int(v) for v in values]
        self.writes.append((name, address, regs))
        if address == DIRECT_DATA and count == 16:
            if name in self.faults.refuse:
                return self.faults.refuse.pop(name)
            fields = [int32(regs[i], regs[i + 1]) for i in range(0, 16, 2)]
            _, op_type, position, speed, accel, decel, current, trigger = fields
            a = self.axes[name]
            if op_type != 1 or speed <= 0 or accel <= 0 or decel <= 0 or not 0 <= current <= 1000:
                return ExcCodes.ILLEGAL_VALUE
            if a.alarm:
                return ExcCodes.DEVICE_FAILURE  # an alarmed driver takes no operation until reset
            if trigger == 1:
                ppd = self.config[name].pulses_per_degree
                self.config[name] = replace(self.config[name], profile=Profile(speed / ppd, accel / ppd))
                self._go(name, position / ppd)
                if chance == "alarm":  # an overload part-way through this move
                    travel = self.config[name].profile.duration(self.motion.distance(name))
                    self.faults.alarm.setdefault(name, (0x30, travel * self.faults.chance.rng.uniform(0.1, 0.9)))
            return None
        if address == INPUT_COMMAND and count == 2:
            command = int32(regs[0], regs[1])
            a = self.axes[name]
            rising = command & ~a.inputs
            a.inputs = command
            if rising & (1 << STOP):
                self._here(name)  # an alarm due before the stop still happens
                self.motion.halt((name,))
            if rising & (1 << ALM_RST):
                a.alarm = 0
            if rising & (1 << ZHOME) and not a.alarm:
                self._go(name, 0.0)
            return None
        return None

    def _refresh(self, name: str, registers: list[int], base: int) -> None:
        here, moving = self._here(name)
        a = self.axes[name]
        ppd = self.config[name].pulses_per_degree
        out = 1 << READY if not a.alarm and not moving else 0
        if moving:
            out |= (1 << BUSY) | (1 << MOVE)
        elif abs(here - self.motion.target[name]) * ppd < 1:
            out |= 1 << IN_POS
        if a.alarm:
            out |= 1 << ALM_A
        steps = round(here * ppd)
        for address, value in ((OUTPUT_STATUS, out), (OUTPUT_STATUS + 2, a.alarm), (FEEDBACK_POSITION, steps)):
            registers[address - base : address - base + 2] = words([value])

    def devices(self) -> list[SimDevice]:
        return [
            SimDevice(
                i,
                simdata=[SimData(0, count=REGISTERS, values=0, datatype=DataType.REGISTERS)],
                action=partial(self._action, name),
            )
            for i, name in enumerate(AXIS_NAMES, 1)
        ]

    # -- the transport ------------------------------------------------------------------------------------
    def start(self, host: str = "127.0.0.1", port: int = 0, framing: str = "rtu") -> int:
        """Serve in a background thread; returns the TCP port. `framing` "rtu": RTU frames over TCP, as a
        transparent RS-485 bridge passes them; "tcp": Modbus TCP (MBAP header), as a Modbus TCP gateway speaks."""
        if framing not in ("rtu", "tcp"):
            raise ValueError(f"framing must be rtu or tcp, got {framing!r}")
        framer = FramerType.RTU if framing == "rtu" else FramerType.SOCKET
        ready = threading.Event()
        found: list[int] = []

        async def serve() -> None:
            self._loop = asyncio.get_running_loop()
            self._server = ModbusTcpServer(self.devices(), framer=framer, address=(host, port))
            task = asyncio.create_task(self._server.serve_forever())
            while self._server.transport is None:
                await asyncio.sleep(0.01)
            listener: Any = self._server.transport
            found.append(int(listener.sockets[0].getsockname()[1]))
            ready.set()
            await task
            await asyncio.sleep(0.05)  # let the closed connections' callbacks run before the loop ends

        threading.Thread(target=lambda: asyncio.run(serve()), daemon=True).start()
        if not ready.wait(5):
            raise RuntimeError("the AZ simulator did not start")
        return found[0]

    def serve_pty(self, baudrate: int = 115200, parity: str = "N") -> str:
        """Serve Modbus RTU on a serial line: two pseudo-terminals joined back to back, the devices on one end;
        returns the other end's path for the driver (a pty rejects even parity here: test with N)."""
        device_end, driver_end = self._bridged_ptys()
        ready = threading.Event()

        async def serve() -> None:
            self._loop = asyncio.get_running_loop()
            self._server = ModbusSerialServer(
                self.devices(), framer=FramerType.RTU, port=device_end, baudrate=baudrate, parity=parity
            )
            ready.set()
            await self._server.serve_forever()
            await asyncio.sleep(0.05)  # let the closed connections' callbacks run before the loop ends

        threading.Thread(target=lambda: asyncio.run(serve()), daemon=True).start()
        if not ready.wait(5):
            raise RuntimeError("the AZ simulator did not start")
        time.sleep(0.3)  # the serial server opens its port after serve_forever starts
        return driver_end

    def _bridged_ptys(self) -> tuple[str, str]:
        ends = [os.openpty(), os.openpty()]
        for _, slave in ends:
            tty.setraw(slave)
        (m1, s1), (m2, s2) = ends
        self._fds = [m1, s1, m2, s2]
        self._bridging = True

        def bridge() -> None:
            while self._bridging:
                try:
                    readable, _, _ = select.select([m1, m2], [], [], 0.1)
                    for fd in readable:
                        os.write(m2 if fd == m1 else m1, os.read(fd, 4096))
                except OSError:
                    return

        threading.Thread(target=bridge, daemon=True).start()
        return os.ttyname(s1), os.ttyname(s2)

    def close(self) -> None:
        self._bridging = False
        self._close_server()
        for fd in getattr(self, "_fds", []):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _close_server(self) -> None:
        if self._loop and self._server:
            shutdown = self._server.shutdown()  # type: ignore[no-untyped-call]
            asyncio.run_coroutine_threadsafe(shutdown, self._loop).result(5)
