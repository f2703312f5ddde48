"""The instrument protocol every stage keeps, its axis configuration, and the simulated stage (no wire).

Contract: positions are degrees (`Axes`); soft limits are checked before any command reaches a controller;
`move_to` starts a move and returns, `wait_idle` waits for it and raises the fault that ended it, if any.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from btfscan.rig.errors import LimitHit, OutOfRange, RigError, StageTimeout
from btfscan.rig.kinematics import AXIS_NAMES, Axes
from btfscan.rig.motion import Profile


@dataclass(frozen=True)
class AxisConfig:
    """One stage axis: soft limits (None for an endless axis), pulses per degree and motion profile."""

    low: float | None
    high: float | None
    pulses_per_degree: float
    profile: Profile = field(default_factory=Profile)

    def __post_init__(self) -> None:
        if (self.low is None) != (self.high is None):
            raise ValueError("an axis has both soft limits or neither (endless)")
        if self.low is not None and self.high is not None and self.low >= self.high:
            raise ValueError(f"soft limits {self.low}..{self.high} are empty")
        if self.pulses_per_degree <= 0:
            raise ValueError(f"pulses per degree must be positive, got {self.pulses_per_degree}")


def default_axes() -> dict[str, AxisConfig]:
    """The paper's stage: pan -90..90, tilt 0..90 (1000 pulses/deg), roll and light endless (500 pulses/deg)."""
    return {
        "pan": AxisConfig(-90.0, 90.0, 500.0, Profile(20.0, 40.0)),
        "tilt": AxisConfig(0.0, 90.0, 1000.0, Profile(10.0, 20.0)),
        "roll": AxisConfig(None, None, 500.0, Profile(30.0, 60.0)),
        "light": AxisConfig(None, None, 500.0, Profile(20.0, 40.0)),
    }


def move_time(config: dict[str, AxisConfig], start: Axes, target: Axes) -> float:
    """Seconds the motion model expects for a move, at real time: the slowest axis decides."""
    return max(config[n].profile.duration(getattr(target, n) - getattr(start, n)) for n in AXIS_NAMES)


async def stop_after(stage: Stage, error: BaseException) -> None:
    """Stop `stage` because of `error` (a fault from the first byte of a move on), keeping `error` the cause:
    a stop that fails too (a controller gone silent) is added to `error` as a note, never raised instead.
    Once per fault: the driver stops for it and `Rig.move_to` does not stop again for the same error."""
    if getattr(error, "stage_stopped", False):
        return
    error.stage_stopped = True  # type: ignore[attr-defined]
    try:
        await stage.stop()
    except Exception as e:
        note = f"the stop after it failed too: {type(e).__name__}: {e}"
        if isinstance(error, RigError) and len(error.args) == 1:
            error.args = (f"{error.args[0]} ({note})",)  # the message the job and the events carry
        else:
            error.add_note(note)


def check_soft_limits(config: dict[str, AxisConfig], axes: Axes) -> None:
    for name in AXIS_NAMES:
        c, value = config[name], getattr(axes, name)
        if c.low is not None and c.high is not None and not c.low <= value <= c.high:
            raise OutOfRange(name, value, c.low, c.high)


def to_pulses(config: dict[str, AxisConfig], axes: Axes) -> dict[str, int]:
    return {n: round(getattr(axes, n) * config[n].pulses_per_degree) for n in AXIS_NAMES}


def from_pulses(config: dict[str, AxisConfig], pulses: dict[str, int]) -> Axes:
    return Axes(**{n: pulses[n] / config[n].pulses_per_degree for n in AXIS_NAMES})


@dataclass(frozen=True)
class StageStatus:
    busy: bool
    position: Axes  # where the axes are (read with the status: one round trip on a SHOT controller)
    limits: tuple[str, ...] = ()  # axes whose limit sensor is active
    alarm: str | None = None


class Stage(Protocol):
    """What the worker and the rig commands may depend on."""

    config: dict[str, AxisConfig]

    async def home(self) -> None: ...
    async def move_to(self, axes: Axes) -> None: ...
    async def position(self) -> Axes: ...
    async def wait_idle(self, timeout: float) -> Axes: ...
    async def stop(self) -> None: ...
    async def status(self) -> StageStatus: ...
    async def close(self) -> None: ...


class AxisMotion:
    """Where each axis is over time as it runs from its start to its target (a model shared by simulators).

    Axes start moving together (a SHOT `G:`) or one by one (an AZ driver each); positions are degrees.
    """

    def __init__(self, config: dict[str, AxisConfig], time_scale: float, clock: Callable[[], float]) -> None:
        if time_scale < 0:
            raise ValueError(f"time_scale must be >= 0, got {time_scale}")
        self.config, self.time_scale, self.clock = config, time_scale, clock
        self.start = dict.fromkeys(AXIS_NAMES, 0.0)
        self.target = dict.fromkeys(AXIS_NAMES, 0.0)
        self.began = dict.fromkeys(AXIS_NAMES, clock())

    def elapsed(self, name: str) -> float:
        """Seconds of (scaled) motion since the axis started its move."""
        if self.time_scale == 0:
            return float("inf")
        return (self.clock() - self.began[name]) / self.time_scale

    def distance(self, name: str) -> float:
        return self.target[name] - self.start[name]

    def position(self, name: str) -> float:
        return self.start[name] + self.config[name].profile.travelled(self.distance(name), self.elapsed(name))

    def moving(self, name: str) -> bool:
        return self.elapsed(name) < self.config[name].profile.duration(self.distance(name))

    def now(self) -> Axes:
        return Axes(**{n: self.position(n) for n in AXIS_NAMES})

    def busy(self) -> bool:
        return any(self.moving(n) for n in AXIS_NAMES)

    def go(self, target: Axes, names: tuple[str, ...] = AXIS_NAMES) -> None:
        """Start the named axes towards `target` from where they are now."""
        now = self.clock()
        for n in names:
            self.start[n], self.target[n], self.began[n] = self.position(n), getattr(target, n), now

    def place(self, name: str, value: float) -> None:
        """The axis stands at `value` (a stop, or an alarm that froze it)."""
        self.start[name] = self.target[name] = value

    def halt(self, names: tuple[str, ...] = AXIS_NAMES) -> None:
        for n in names:
            self.place(n, self.position(n))


class SimulatedStage:
    """A stage with no wire: real trapezoidal timing scaled by `time_scale` (1 real time, 0 instant)."""

    def __init__(
        self,
        config: dict[str, AxisConfig] | None = None,
        time_scale: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        hardware_limits: dict[str, tuple[float, float]] | None = None,
    ) -> None:
        self.config = config or default_axes()
        self.motion = AxisMotion(self.config, time_scale, clock)
        # where the limit sensors sit (beyond the soft limits); a move past one stops there
        self.hardware_limits = hardware_limits or {}
        self._tripped: tuple[str, ...] = ()

    async def home(self) -> None:
        self._tripped = ()
        self.motion.go(Axes())

    async def move_to(self, axes: Axes) -> None:
        check_soft_limits(self.config, axes)
        self._tripped = ()
        self.motion.go(self._clip(axes))

    def _clip(self, axes: Axes) -> Axes:
        values, tripped = axes.as_dict(), []
        for name, (low, high) in self.hardware_limits.items():
            if not low <= values[name] <= high:
                values[name] = min(max(values[name], low), high)
                tripped.append(name)
        self._tripped = tuple(tripped)
        return Axes(**values)

    async def position(self) -> Axes:
        return self.motion.now()

    async def wait_idle(self, timeout: float) -> Axes:
        deadline = time.monotonic() + timeout
        while self.motion.busy():
            if time.monotonic() > deadline:
                await self.stop()
                raise StageTimeout(f"the move did not finish within {timeout:g} s; the stage is stopped")
            await asyncio.sleep(min(0.01, max(self.motion.time_scale, 0.001)))
        if self._tripped:
            raise LimitHit(f"limit sensor on {', '.join(self._tripped)}: the stage stopped at {self.motion.now()}")
        return self.motion.now()

    async def stop(self) -> None:
        self.motion.halt()

    async def status(self) -> StageStatus:
        busy = self.motion.busy()
        return StageStatus(busy=busy, position=self.motion.now(), limits=self._tripped if not busy else ())

    async def close(self) -> None:
        await self.stop()
