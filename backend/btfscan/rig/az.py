"""Oriental Motor AZ series drivers over Modbus (pymodbus): one device id per axis, as a `Stage`. RTU framing
on a serial line or through a transparent RS-485 bridge (`socket://host:port`), Modbus TCP framing (MBAP
header) through a Modbus TCP gateway (`modbus-tcp://host:port`, port 502 by default).

Contract: a move is one FC16 write of 16 registers at 0x0058 (direct data operation: data no., type 1 =
absolute, position in steps, speed Hz, acceleration and deceleration Hz/s, current per mille, trigger 1),
every value 32-bit signed, upper word first. Driver output status at 0x007E-0x007F, present alarm at
0x0080-0x0081, feedback position at 0x0120-0x0121, driver input command at 0x007C-0x007D.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any
from urllib.parse import urlparse

import serial
from pymodbus import FramerType
from pymodbus.client import AsyncModbusSerialClient, AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException

from btfscan.rig.errors import Alarm, ConnectionLost, DeviceError, LimitHit, StageTimeout
from btfscan.rig.kinematics import AXIS_NAMES, Axes
from btfscan.rig.stage import AxisConfig, StageStatus, check_soft_limits, default_axes, stop_after, to_pulses

DIRECT_DATA = 0x0058
INPUT_COMMAND = 0x007C
OUTPUT_STATUS = 0x007E
PRESENT_ALARM = 0x0080
FEEDBACK_POSITION = 0x0120

# driver output status bits
READY, ALM_A, BUSY, MOVE, IN_POS = 5, 7, 8, 13, 14
# driver input command bits (the AZ defaults of NET-IN0..7)
ZHOME, STOP, ALM_RST = 4, 5, 7

ALARMS = {
    0x10: "excessive position deviation",
    0x20: "overcurrent",
    0x21: "main circuit overheat",
    0x22: "overvoltage",
    0x25: "undervoltage",
    0x30: "overload",
    0x31: "overspeed",
    0x41: "EEPROM error",
    0x42: "sensor error at power on",
    0x4A: "homing incomplete",
    0x60: "+-LS both sides active",
    0x61: "reverse LS connection",
    0x62: "homing operation error",
    0x66: "hardware overtravel",
    0x67: "software overtravel",
    0x6A: "homing operation offset error",
    0x70: "abnormal operation data",
    0x81: "network bus error",
    0x84: "RS-485 communication error",
    0x85: "RS-485 communication timeout",
}
OVERTRAVEL = (0x66, 0x67)
STOP_TRIES = 3  # a stop is worth repeating: each axis is tried this often before the stop is called failed
# URL schemes of network transports: RTU frames through a transparent bridge, or Modbus TCP through a gateway
FRAMINGS = {"socket": FramerType.RTU, "modbus-tcp": FramerType.SOCKET}
MODBUS_EXCEPTIONS = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "device failure",
    5: "acknowledge",
    6: "device busy",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}
RETRY_CODES = (5, 6)  # acknowledge, device busy: the driver did nothing and asks to be asked again
GATEWAY_NO_REPLY = 11  # a gateway's word that the driver behind it is silent: a timeout, as on a serial line


def words(values: Sequence[int]) -> list[int]:
    """32-bit signed values as pairs of 16-bit registers, upper word first."""
    out: list[int] = []
    for v in values:
        u = v & 0xFFFFFFFF
        out += [u >> 16, u & 0xFFFF]
    return out


def int32(upper: int, lower: int) -> int:
    u = (upper << 16) | lower
    return u - (1 << 32) if u & 0x80000000 else u


def alarm_text(code: int) -> str:
    return f"alarm 0x{code:02X} ({ALARMS.get(code, 'undocumented code')})"


def direct_move(steps: int, config: AxisConfig) -> list[int]:
    """The 16 registers of an absolute direct data operation to `steps`."""
    speed = max(1, round(config.profile.speed * config.pulses_per_degree))
    accel = max(1, round(config.profile.accel * config.pulses_per_degree))
    return words([0, 1, steps, speed, accel, accel, 1000, 1])


class AzStage:
    """Four AZ drivers on one RS-485 line (a serial port path), behind a transparent bridge (socket://host:port)
    or behind a Modbus TCP gateway (modbus-tcp://host:port)."""

    def __init__(
        self,
        url: str,
        config: dict[str, AxisConfig] | None = None,
        device_ids: dict[str, int] | None = None,
        *,
        baudrate: int = 115200,
        parity: str = "E",
        timeout: float = 0.5,
        retries: int = 2,
        poll: float = 0.02,
    ) -> None:
        self.config = config or default_axes()
        self.ids = device_ids or {name: i for i, name in enumerate(AXIS_NAMES, 1)}
        self.url, self.poll, self.busy_retries = url, poll, retries
        self._open = partial(self._make_client, url, baudrate, parity, timeout, retries)
        self._client: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None

    @staticmethod
    def _make_client(url: str, baudrate: int, parity: str, timeout: float, retries: int) -> Any:
        parsed = urlparse(url)
        if parsed.scheme in FRAMINGS:
            return AsyncModbusTcpClient(
                parsed.hostname or "127.0.0.1",
                port=parsed.port or 502,
                framer=FRAMINGS[parsed.scheme],
                timeout=timeout,
                retries=retries,
                reconnect_delay=0,
            )
        return AsyncModbusSerialClient(
            url,
            framer=FramerType.RTU,
            baudrate=baudrate,
            parity=parity,
            timeout=timeout,
            retries=retries,
            reconnect_delay=0,
        )

    async def connect(self) -> Any:
        """The Modbus client of the running event loop, connected (pymodbus binds a client to one loop)."""
        loop = asyncio.get_running_loop()
        if self._client is None or self._loop is not loop:
            if self._client is not None and self._loop is not None and not self._loop.is_closed():
                self._client.close()
            self._client, self._loop = self._open(), loop
        if not self._client.connected and not await self._client.connect():
            raise ConnectionLost(f"AZ drivers at {self.url}: {self._why_not()}")
        return self._client

    def _why_not(self) -> str:
        """Why the client could not connect, in words: pymodbus only logs it. A serial port is opened as pymodbus
        does (exclusively) to hear the reason: held by another program, missing, not permitted."""
        if urlparse(self.url).scheme in FRAMINGS:
            return "cannot connect"
        try:
            serial.serial_for_url(self.url, exclusive=True).close()
        except (serial.SerialException, OSError, ValueError) as e:
            return f"cannot open the port ({e})"
        return "cannot connect"

    # -- the Stage protocol ------------------------------------------------------------------------------
    async def home(self) -> None:
        for name in AXIS_NAMES:
            await self._pulse(name, ZHOME)

    async def move_to(self, axes: Axes) -> None:
        check_soft_limits(self.config, axes)  # before any frame is sent
        steps = to_pulses(self.config, axes)
        try:
            for name in AXIS_NAMES:
                await self._write(name, DIRECT_DATA, direct_move(steps[name], self.config[name]))
        except Exception as e:  # the axes written before the fault are already running
            await stop_after(self, e)
            raise

    async def position(self) -> Axes:
        values = {}
        for name in AXIS_NAMES:
            regs = await self._read(name, FEEDBACK_POSITION, 2)
            values[name] = int32(regs[0], regs[1]) / self.config[name].pulses_per_degree
        return Axes(**values)

    async def _states(self) -> tuple[bool, dict[str, int]]:
        """(any axis busy, alarm code per alarmed axis)."""
        busy, alarms = False, {}
        for name in AXIS_NAMES:
            regs = await self._read(name, OUTPUT_STATUS, 4)
            out, code = int32(regs[0], regs[1]), int32(regs[2], regs[3])
            busy |= bool(out & (1 << BUSY) or out & (1 << MOVE))
            if out & (1 << ALM_A) or code:
                alarms[name] = code
        return busy, alarms

    async def status(self) -> StageStatus:
        busy, alarms = await self._states()
        limits = tuple(n for n, c in alarms.items() if c in OVERTRAVEL)
        text = "; ".join(f"{n}: {alarm_text(c)}" for n, c in alarms.items())
        return StageStatus(busy=busy, position=await self.position(), limits=limits, alarm=text or None)

    async def wait_idle(self, timeout: float) -> Axes:
        deadline = time.monotonic() + timeout
        while True:
            busy, alarms = await self._states()
            error: Exception | None = None
            if alarms:
                limits = [n for n, c in alarms.items() if c in OVERTRAVEL]
                text = "; ".join(f"{n}: {alarm_text(c)}" for n, c in alarms.items())
                move = f"during the move started by write 0x{DIRECT_DATA:04X}"
                if limits:
                    error = LimitHit(f"AZ: limit sensor on {', '.join(limits)} ({text}) {move}; all axes stopped")
                else:
                    error = Alarm(f"AZ {text} {move}; all axes stopped")
            elif not busy:
                return await self.position()
            elif time.monotonic() > deadline:
                error = StageTimeout(
                    f"AZ: the move started by write 0x{DIRECT_DATA:04X} did not finish within {timeout:g} s; "
                    "all axes stopped"
                )
            if error is not None:
                await stop_after(self, error)
                raise error
            await asyncio.sleep(self.poll)

    async def stop(self) -> None:
        """Stop every axis; an axis that does not answer does not keep the others from their stop (the first
        fault is raised once all were tried)."""
        first: Exception | None = None
        for name in AXIS_NAMES:
            for attempt in range(STOP_TRIES):
                try:
                    await self._pulse(name, STOP)
                    break
                except Exception as e:
                    if attempt == STOP_TRIES - 1:
                        first = first or e
        if first is not None:
            raise first

    async def reset_alarms(self) -> None:
        for name in AXIS_NAMES:
            await self._pulse(name, ALM_RST)

    async def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
            await asyncio.sleep(0.01)  # the transport closes its socket in a callback of this loop

    # -- the wire -----------------------------------------------------------------------------------------
    async def _pulse(self, name: str, bit: int) -> None:
        """Raise one driver input bit and drop it again (the drivers act on the rising edge)."""
        await self._write(name, INPUT_COMMAND, words([1 << bit]))
        await self._write(name, INPUT_COMMAND, words([0]))

    async def _write(self, name: str, address: int, registers: list[int]) -> None:
        def request(client: Any) -> Any:
            return client.write_registers(address, registers, device_id=self.ids[name])

        await self._call(name, "write", address, request)

    async def _read(self, name: str, address: int, count: int) -> list[int]:
        def request(client: Any) -> Any:
            return client.read_holding_registers(address, count=count, device_id=self.ids[name])

        tries = self.busy_retries + 1
        for _ in range(tries):  # a reply of the wrong size is another request's, late
            reply = await self._call(name, "read", address, request)
            regs: list[int] = reply.registers
            if len(regs) == count:
                return regs
            await asyncio.sleep(self.poll)
        raise DeviceError(
            f"AZ {name} (id {self.ids[name]}): read 0x{address:04X} returned {len(regs)} registers, not {count}, "
            f"{tries} times"
        )

    async def _call(self, name: str, what: str, address: int, request: Callable[[Any], Any]) -> Any:
        """One request, repeated while the driver answers "busy" (exceptions 5 and 6 mean it did nothing and
        asks to be asked again; every request here is safe to repeat). Timeouts are repeated by pymodbus."""
        where = f"AZ {name} (id {self.ids[name]}): {what} 0x{address:04X}"
        for attempt in range(self.busy_retries + 1):
            client = await self.connect()
            try:
                reply = await request(client)
            except ModbusException as e:
                text = str(e)
                if "connect" in text.lower():
                    raise ConnectionLost(f"{where}: connection lost ({text})") from e
                raise StageTimeout(f"{where}: no valid reply ({text})") from e
            if not reply.isError():
                return reply
            code = getattr(reply, "exception_code", 0)
            text = f"{where}: Modbus exception {code} ({MODBUS_EXCEPTIONS.get(code, 'unknown')})"
            if code == GATEWAY_NO_REPLY:
                raise StageTimeout(text)
            if code not in RETRY_CODES or attempt == self.busy_retries:
                raise DeviceError(text + (f" after {attempt + 1} tries" if code in RETRY_CODES else ""))
            await asyncio.sleep(self.poll)
        raise AssertionError("unreachable")
