"""A simulated SHOT-304GS: the controller's protocol over a real pty or TCP socket, with real motion timing.

Contract: `ShotSimulator.handle(line)` is the device (one command in, one reply out, or None to stay
silent); `serve_pty()` / `serve_tcp()` put it on a transport and return the address a driver opens.
Faults can be injected: drop or garble the next replies (of every command, or of one), answer late, trip a
limit sensor, or at random: a share of all exchanges dropped, garbled or late (seeded, for soak tests).
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from btfscan.rig.faults import RandomFaults
from btfscan.rig.kinematics import AXIS_NAMES, Axes
from btfscan.rig.motion import Profile
from btfscan.rig.shot import CRLF, ShotStatus, format_status, limit_code
from btfscan.rig.stage import AxisConfig, AxisMotion, default_axes, to_pulses

_MOVE_ALL = re.compile(r"^A:W([+-])P(\d+)([+-])P(\d+)([+-])P(\d+)([+-])P(\d+)$")
_MOVE_ONE = re.compile(r"^A:([1-4])([+-])P(\d+)$")
_SPEED = re.compile(r"^D:([1-4])S(\d+)F(\d+)R(\d+)$")


SHOT_FAULTS: tuple[str, ...] = ("drop", "garble", "late")  # the kinds of random fault


@dataclass
class Faults:
    """What the simulator does wrong on purpose (each counter is used up reply by reply)."""

    drop: int = 0  # replies not sent at all
    garble: int = 0  # replies sent mangled
    only: str = ""  # drop and garble only the replies to commands that start with this ("G:"), if set
    delay: float = 0.0  # seconds before every reply
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)  # limit sensor positions (deg)
    late_s: float = 1.5  # how late a random late reply is (longer than a driver's timeout)
    chance: RandomFaults = field(default_factory=lambda: RandomFaults(SHOT_FAULTS))  # faults at random


class ShotSimulator:
    """The device: parses SHOT-304GS commands and moves four axes with the trapezoidal motion model."""

    def __init__(
        self,
        config: dict[str, AxisConfig] | None = None,
        time_scale: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = dict(config or default_axes())
        self.motion = AxisMotion(self.config, time_scale, clock)
        self.pending = Axes()
        self.faults = Faults()
        self.tripped: tuple[int, ...] = ()
        self.received: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()

    # -- the device ---------------------------------------------------------------------------------------
    def handle(self, line: str) -> str | None:
        with self._lock:
            self.received.append(line)
            reply = self._reply(line)
            f = self.faults
            chance = f.chance.pick()
            if f.delay or chance == "late":
                time.sleep(f.delay + (f.late_s if chance == "late" else 0.0))
            targeted = line.startswith(f.only)
            if chance == "drop" or (f.drop and targeted):
                f.drop -= chance != "drop"
                return None
            if chance == "garble" or (f.garble and targeted):
                f.garble -= chance != "garble"
                return reply[::-1][:-1] + "?"
            return reply

    def _reply(self, line: str) -> str:
        if line == "Q:":
            return self._status()
        if line == "!:":
            return "B" if self.motion.busy() else "R"
        if line in ("L:E", "L:W"):  # L:W decelerates on a real controller; here both halt at once
            self.motion.halt()
            return "OK"
        if self.motion.busy():
            return "NG"  # the controller takes no new motion command while it moves
        if line == "G:":
            self._go(self.pending)
            return "OK"
        if line == "H:W":
            self._go(Axes())
            return "OK"
        if m := _MOVE_ALL.match(line):
            g = m.groups()
            pulses = [int(g[i + 1]) * (-1 if g[i] == "-" else 1) for i in range(0, 8, 2)]
            self.pending = self._degrees(pulses)
            return "OK"
        if m := _MOVE_ONE.match(line):
            axis, sign, value = int(m[1]) - 1, m[2], int(m[3])
            values = self.pending.as_dict()
            values[AXIS_NAMES[axis]] = (-value if sign == "-" else value) / self.config[
                AXIS_NAMES[axis]
            ].pulses_per_degree
            self.pending = Axes(**values)
            return "OK"
        if m := _SPEED.match(line):
            axis, start, top, ramp_ms = int(m[1]) - 1, int(m[2]), int(m[3]), int(m[4])
            if not 0 < start <= top or ramp_ms <= 0:
                return "NG"
            name = AXIS_NAMES[axis]
            ppd = self.config[name].pulses_per_degree
            profile = Profile(top / ppd, (top - start) / ppd / (ramp_ms / 1000.0))
            self.config[name] = replace(self.config[name], profile=profile)
            self.motion.config = self.config
            return "OK"
        return "NG"

    def _degrees(self, pulses: list[int]) -> Axes:
        return Axes(**{n: p / self.config[n].pulses_per_degree for n, p in zip(AXIS_NAMES, pulses, strict=True)})

    def _go(self, target: Axes) -> None:
        values, tripped = target.as_dict(), []
        for i, name in enumerate(AXIS_NAMES):
            if name in self.faults.limits:
                low, high = self.faults.limits[name]
                if not low <= values[name] <= high:
                    values[name] = min(max(values[name], low), high)
                    tripped.append(i)
        self.tripped = tuple(tripped)
        self.motion.go(Axes(**values))

    def _status(self) -> str:
        busy = self.motion.busy()
        here = to_pulses(self.config, self.motion.now())
        sensor = limit_code(self.tripped) if not busy else "K"
        pulses = tuple(here[n] for n in AXIS_NAMES)
        return format_status(ShotStatus((pulses[0], pulses[1], pulses[2], pulses[3]), True, sensor, busy))

    # -- transports ---------------------------------------------------------------------------------------
    def _serve_stream(self, read: Callable[[], bytes], write: Callable[[bytes], object]) -> None:
        buffer = b""
        while not self._stop.is_set():
            try:
                chunk = read()
            except OSError:
                return
            if not chunk:
                if self._stop.is_set():
                    return
                continue
            buffer += chunk
            while CRLF in buffer:
                raw, buffer = buffer.split(CRLF, 1)
                reply = self.handle(raw.decode("ascii", errors="replace"))
                if reply is not None:
                    try:
                        write(reply.encode("ascii") + CRLF)
                    except OSError:
                        return

    def serve_pty(self) -> str:
        """Serve on a new pseudo-terminal; returns the device path a driver opens (e.g. /dev/pts/3)."""
        master, slave = os.openpty()
        tty.setraw(slave)
        self._fds = (master, slave)

        def read() -> bytes:
            import select

            ready, _, _ = select.select([master], [], [], 0.1)
            return os.read(master, 4096) if ready else b""

        threading.Thread(target=self._serve_stream, args=(read, lambda b: os.write(master, b)), daemon=True).start()
        return os.ttyname(slave)

    def serve_tcp(self, host: str = "127.0.0.1", port: int = 0) -> int:
        """Serve on a TCP port (0: the OS picks one); returns the port for `socket://host:port`."""
        server = socket.create_server((host, port))
        server.settimeout(0.1)
        self._server = server
        self._conns: list[socket.socket] = []

        def accept() -> None:
            while not self._stop.is_set():
                try:
                    conn, _ = server.accept()
                except TimeoutError:
                    continue
                except OSError:
                    return
                if self._stop.is_set():  # accepted while closing: nobody will serve it
                    conn.close()
                    return
                conn.settimeout(0.1)
                self._conns.append(conn)

                def read(c: socket.socket = conn) -> bytes:
                    try:
                        data = c.recv(4096)
                    except TimeoutError:
                        return b""
                    if not data:
                        raise OSError("peer closed")
                    return data

                threading.Thread(target=self._serve_stream, args=(read, conn.sendall), daemon=True).start()

        threading.Thread(target=accept, daemon=True).start()
        return int(server.getsockname()[1])

    def close(self) -> None:
        self._stop.set()
        if hasattr(self, "_server"):
            self._server.close()
            time.sleep(0.15)  # let the accept loop see the stop flag (it polls every 0.1 s)
            for conn in self._conns:
                conn.close()
        for fd in getattr(self, "_fds", ()):
            with contextlib.suppress(OSError):
                os.close(fd)
