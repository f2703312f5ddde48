"""Sigma Koki SHOT-304GS 4-axis controller: its ASCII protocol and a `Stage` driver over any pyserial URL.

Contract: commands and replies end in CRLF; set commands answer OK or NG; `Q:` answers four 10-character
position fields (sign, then right-aligned pulses) and ACK1 (X error / K accepted), ACK2 (K normal, else the
axes on a limit sensor as one hex digit 1-F, bit 0 = axis 1, or W for all), ACK3 (B busy / R ready): 49
characters. The port is a URL (`/dev/ttyUSB0`, a
pty, `socket://host:port`), 8 data bits, no parity by default, 1 stop bit, RTS/CTS.
"""

from __future__ import annotations

import asyncio
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import serial

from btfscan.rig.errors import ConnectionLost, DeviceError, LimitHit, StageTimeout
from btfscan.rig.kinematics import AXIS_NAMES, Axes
from btfscan.rig.stage import (
    AxisConfig,
    StageStatus,
    check_soft_limits,
    default_axes,
    from_pulses,
    stop_after,
    to_pulses,
)

CRLF = b"\r\n"
STATUS_LENGTH = 49


def limit_axes(ack2: str) -> tuple[str, ...]:
    """The axes a SHOT-304GS status names on a limit sensor: ACK2 is K (none), one hex digit 1-F whose bits
    0..3 are axes 1..4 (as Sigma Koki's own library for the 4-axis controller decodes it), or W (all)."""
    if ack2 == "K":
        return ()
    if ack2 == "W":
        return AXIS_NAMES
    if len(ack2) != 1 or ack2 not in "123456789ABCDEF":
        raise ValueError(f"unknown ACK2 limit code {ack2!r} (K, 1-F or W)")
    bits = int(ack2, 16)
    return tuple(name for i, name in enumerate(AXIS_NAMES) if bits & (1 << i))


def limit_code(axes: Sequence[int]) -> str:
    """ACK2 for the axes (0-based) on a limit sensor."""
    bits = sum(1 << i for i in set(axes))
    return "K" if bits == 0 else f"{bits:X}"


_STATUS = re.compile(r"^([ +-][ 0-9]{9}),([ +-][ 0-9]{9}),([ +-][ 0-9]{9}),([ +-][ 0-9]{9}),([XK]),(\w),([BR])$")


@dataclass(frozen=True)
class ShotStatus:
    pulses: tuple[int, int, int, int]
    accepted: bool  # ACK1
    sensor: str  # ACK2: K normal, else the axes on a limit (see `limit_axes`)
    busy: bool  # ACK3


def signed_field(value: int) -> str:
    return f"{'-' if value < 0 else '+'}{abs(value):>9d}"


def format_status(status: ShotStatus) -> str:
    fields = [signed_field(p) for p in status.pulses]
    acks = ["K" if status.accepted else "X", status.sensor, "B" if status.busy else "R"]
    return ",".join(fields + acks)


def parse_status(line: str) -> ShotStatus:
    m = _STATUS.match(line)
    if len(line) != STATUS_LENGTH or m is None:
        raise ValueError(f"not a {STATUS_LENGTH}-character Q: status: {line!r}")
    pulses = tuple(int(f.replace(" ", "") or "0") for f in m.groups()[:4])
    ack1, ack2, ack3 = m.groups()[4:]
    try:
        limit_axes(ack2)
    except ValueError as e:
        raise ValueError(f"{e} in {line!r}") from None
    return ShotStatus((pulses[0], pulses[1], pulses[2], pulses[3]), ack1 == "K", ack2, ack3 == "B")


def format_move(pulses: Sequence[int]) -> str:
    """`A:W+P<p1>+P<p2>+P<p3>+P<p4>`: an absolute move of all four axes, started by `G:`."""
    return "A:W" + "".join(f"{'-' if p < 0 else '+'}P{abs(p)}" for p in pulses)


def format_speed(axis: int, config: AxisConfig) -> str:
    """`D:<axis>S<start pps>F<max pps>R<accel ms>` from an axis' motion profile."""
    top = max(1, round(config.profile.speed * config.pulses_per_degree))
    start = max(1, top // 10)
    ramp_ms = max(1, round(1000.0 * (config.profile.speed * 0.9) / config.profile.accel))
    return f"D:{axis}S{start}F{top}R{ramp_ms}"


class ShotStage:
    """A SHOT-304GS over a pyserial URL; blocking I/O runs in a worker thread, one command at a time."""

    def __init__(
        self,
        url: str,
        config: dict[str, AxisConfig] | None = None,
        *,
        baudrate: int = 9600,
        parity: str = serial.PARITY_NONE,
        rtscts: bool = True,
        timeout: float = 1.0,
        retries: int = 2,
        poll: float = 0.02,
    ) -> None:
        self.config = config or default_axes()
        self.url, self.timeout, self.retries, self.poll = url, timeout, retries, poll
        self._lock = threading.Lock()
        try:
            # a serial port held by another program (another server on a second database, a terminal) is
            # refused, not shared: two writers would garble each other's commands to one stage
            exclusive = {"exclusive": True} if "://" not in url else {}
            self._port: Any = serial.serial_for_url(
                url,
                baudrate=baudrate,
                bytesize=8,
                parity=parity,
                stopbits=1,
                rtscts=rtscts,
                timeout=timeout,
                **exclusive,
            )
        except (serial.SerialException, OSError, ValueError) as e:
            raise ConnectionLost(f"SHOT-304GS at {url}: cannot open the port ({e})") from e

    async def configure_speeds(self) -> None:
        """Send each axis' speed profile (D:) so the controller's timing matches the configuration."""
        for i, name in enumerate(AXIS_NAMES, 1):
            await self._call(format_speed(i, self.config[name]), expect_ok=True)

    # -- the Stage protocol ------------------------------------------------------------------------------
    async def home(self) -> None:
        await self._call("H:W", expect_ok=True)

    async def move_to(self, axes: Axes) -> None:
        check_soft_limits(self.config, axes)  # before any byte is sent
        pulses = to_pulses(self.config, axes)
        try:
            await self._call(format_move([pulses[n] for n in AXIS_NAMES]), expect_ok=True)
            await self._call("G:", expect_ok=True, retry=False)
        except Exception as e:  # a garbled reply to G: may hide a move the controller already started
            await stop_after(self, e)
            raise

    async def position(self) -> Axes:
        return self._axes((await self._status()).pulses)

    async def wait_idle(self, timeout: float) -> Axes:
        deadline = time.monotonic() + timeout
        while True:
            s = await self._status()
            if not s.busy:
                if s.sensor != "K":
                    names = ", ".join(limit_axes(s.sensor))
                    raise LimitHit(
                        f"SHOT-304GS: limit sensor on {names} (ACK2 {s.sensor}) after 'G:'; "
                        f"stopped at {self._axes(s.pulses)}"
                    )
                return self._axes(s.pulses)
            if time.monotonic() > deadline:
                error = StageTimeout(
                    f"SHOT-304GS: the move started by 'G:' did not finish within {timeout:g} s; "
                    f"stopped at {self._axes(s.pulses)}"
                )
                await stop_after(self, error)
                raise error
            await asyncio.sleep(self.poll)

    async def stop(self) -> None:
        await self._call("L:E", expect_ok=True)

    async def status(self) -> StageStatus:
        s = await self._status()
        return StageStatus(busy=s.busy, position=self._axes(s.pulses), limits=limit_axes(s.sensor))

    async def close(self) -> None:
        await asyncio.to_thread(self._close)

    def _close(self) -> None:
        sock = getattr(self._port, "_socket", None)
        self._port.close()
        if sock is not None:  # pyserial 3.5's socket:// skips close() when shutdown() fails on a dead peer
            sock.close()

    # -- the wire -----------------------------------------------------------------------------------------
    def _axes(self, pulses: tuple[int, int, int, int]) -> Axes:
        return from_pulses(self.config, dict(zip(AXIS_NAMES, pulses, strict=True)))

    async def _status(self) -> ShotStatus:
        reply = await self._call("Q:", parse=parse_status)
        assert isinstance(reply, ShotStatus)
        return reply

    async def _call(self, command: str, *, expect_ok: bool = False, retry: bool = True, parse: Any = None) -> object:
        return await asyncio.to_thread(self._exchange, command, expect_ok, retry, parse)

    def _exchange(self, command: str, expect_ok: bool, retry: bool, parse: Any) -> object:
        """Send a command and read its reply; timeouts and garbled replies are retried a bounded number of
        times (commands that are safe to repeat only), then raised naming the command and the last reply."""
        attempts = 1 + (self.retries if retry else 0)
        last = "no reply"
        with self._lock:
            for _ in range(attempts):
                try:
                    self._port.reset_input_buffer()
                    self._port.write(command.encode("ascii") + CRLF)
                    raw = self._port.read_until(CRLF)
                except (serial.SerialException, OSError) as e:
                    raise ConnectionLost(f"SHOT-304GS at {self.url}: connection lost during {command!r} ({e})") from e
                if not raw.endswith(CRLF):
                    last = f"no reply within {self.timeout:g} s" + (f" (partial {raw!r})" if raw else "")
                    time.sleep(self.timeout)  # a reply that is only late must not pass for the next one's
                    continue
                line = raw[:-2].decode("ascii", errors="replace")
                if expect_ok:
                    if line == "OK":
                        return line
                    if line == "NG":
                        raise DeviceError(f"SHOT-304GS refused {command!r} (NG)")
                    last = f"garbled reply {line!r}"
                    continue
                try:
                    return parse(line) if parse else line
                except ValueError as e:
                    last = f"garbled reply: {e}"
        kind = StageTimeout if last.startswith("no reply") else DeviceError
        raise kind(f"SHOT-304GS: {command!r} failed after {attempts} tries: {last}")
