"""Angles, directions and sampling grids: the one place where btfscan's geometric conventions live.

Directions are given in the sample's frame in degrees: theta from the normal in [0, 90], phi azimuth in
[0, 360) with phi = 0 along the sample's +x axis. Grid positions are integers (start + k * resolution).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

Point = tuple[int, ...]
"""A grid point: one integer step index per grid axis."""


@dataclass(frozen=True)
class Direction:
    """A direction in the sample's frame, degrees."""

    theta: float
    phi: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.theta) and math.isfinite(self.phi)):
            raise ValueError(f"direction angles must be finite, got theta={self.theta}, phi={self.phi}")
        if not 0.0 <= self.theta <= 90.0:
            raise ValueError(f"theta must be in [0, 90] degrees, got {self.theta}")
        if not 0.0 <= self.phi < 360.0:
            raise ValueError(f"phi must be in [0, 360) degrees, got {self.phi}")

    def vector(self) -> NDArray[np.float64]:
        """Unit vector (x, y, z), z along the sample normal."""
        t, p = math.radians(self.theta), math.radians(self.phi)
        return np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])

    @staticmethod
    def from_signed(t: float) -> Direction:
        """In-plane signed angle: t >= 0 is (t, phi=0), t < 0 is (-t, phi=180)."""
        return Direction(t, 0.0) if t >= 0 else Direction(-t, 180.0)

    def signed(self) -> float:
        """Inverse of `from_signed`; only for directions in the plane phi in {0, 180} (or at the normal)."""
        if self.theta == 0.0 or self.phi == 0.0:
            return self.theta
        if self.phi == 180.0:
            return -self.theta
        raise ValueError(f"direction (theta={self.theta}, phi={self.phi}) is not in the plane phi = 0/180")


def exact(value: float) -> Fraction:
    """The decimal a user typed (0.1 stays 1/10), so grid arithmetic is exact."""
    return Fraction(repr(float(value)))


@dataclass(frozen=True)
class Axis:
    """One grid axis: positions start + k * resolution for k = 0..steps."""

    start: float
    stop: float
    resolution: float

    def __post_init__(self) -> None:
        for name in ("start", "stop", "resolution"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"axis {name} must be finite, got {getattr(self, name)}")
        if self.resolution <= 0:
            raise ValueError(f"resolution must be positive, got {self.resolution}")
        if self.stop <= self.start:
            raise ValueError(f"stop ({self.stop}) must be greater than start ({self.start})")
        span = (exact(self.stop) - exact(self.start)) / exact(self.resolution)
        if span.denominator != 1:
            raise ValueError(f"range {self.start}..{self.stop} is not a whole number of {self.resolution}-degree steps")

    @property
    def steps(self) -> int:
        """Number of resolution steps between start and stop (points = steps + 1)."""
        return int((exact(self.stop) - exact(self.start)) / exact(self.resolution))

    def value(self, k: int) -> float:
        """The angle at step index k, rounded to the decimal it stands for."""
        if not 0 <= k <= self.steps:
            raise ValueError(f"step index {k} outside 0..{self.steps}")
        return float(exact(self.start) + k * exact(self.resolution))

    def index(self, value: float) -> int:
        """The step index of an angle on the grid; error if it is off the grid or out of range."""
        k = (exact(value) - exact(self.start)) / exact(self.resolution)
        if k.denominator != 1:
            nearest = self.value(min(max(round(k), 0), self.steps))
            raise ValueError(f"angle {value} is not on the {self.resolution}-degree grid (nearest {nearest})")
        if not 0 <= k <= self.steps:
            raise ValueError(f"angle {value} outside the range {self.start}..{self.stop}")
        return int(k)


@dataclass(frozen=True)
class Grid:
    """A rectangular lattice of sample positions; samplers see only this."""

    axes: tuple[Axis, ...]

    @property
    def ndim(self) -> int:
        return len(self.axes)

    @property
    def size(self) -> int:
        return math.prod(a.steps + 1 for a in self.axes)

    def contains(self, point: Point) -> bool:
        return len(point) == self.ndim and all(
            isinstance(k, int) and 0 <= k <= a.steps for k, a in zip(point, self.axes, strict=True)
        )

    def check(self, point: Point) -> None:
        if not self.contains(point):
            raise ValueError(f"point {point} is not on the grid {self}")


class PlanFieldError(ValueError):
    """A plan refused for one of its fields (`field`: "light_offset", "start"...), so a form shows it there."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class InPlanePath:
    """The paper's scan: view at signed t, light at t + light_offset, both in the plane phi = 0/180."""

    start: float = -79.0
    stop: float = 79.0
    resolution: float = 1.0
    light_offset: float = -10.0

    def __post_init__(self) -> None:
        axis = self.axis  # validates range and resolution
        for k in (0, axis.steps):
            t = axis.value(k)
            if abs(t) > 90:
                raise PlanFieldError("start" if k == 0 else "stop", f"t = {t:g} puts the view below the horizon")
            if abs(t + self.light_offset) > 90:
                raise PlanFieldError(
                    "light_offset",
                    f"{self.light_offset:+g} puts the light below the horizon at the path's "
                    f"{'start' if k == 0 else 'end'} (t = {t:g}: light at {t + self.light_offset:g})",
                )

    @property
    def axis(self) -> Axis:
        return Axis(self.start, self.stop, self.resolution)

    @property
    def grid(self) -> Grid:
        return Grid((self.axis,))

    def t(self, point: Point) -> float:
        """Signed view angle of a grid point."""
        (k,) = point
        return self.axis.value(k)

    def point(self, t: float) -> Point:
        return (self.axis.index(t),)

    def directions(self, t: float) -> tuple[Direction, Direction]:
        """(light, view) at signed view angle t."""
        return Direction.from_signed(round(t + self.light_offset, 9)), Direction.from_signed(t)

    def t_of(self, light: Direction, view: Direction) -> float:
        """Signed view angle for a (light, view) pair on this path; error if the pair is not on it."""
        t = view.signed()
        tl = light.signed()
        if abs(tl - (t + self.light_offset)) > 1e-6:
            raise ValueError(f"light at {tl:+g} is not view {t:+g} {self.light_offset:+g}: not on the in-plane path")
        return t

    def to_json(self) -> dict[str, object]:
        return {
            "kind": "in-plane",
            "light_offset": self.light_offset,
            "start": self.start,
            "stop": self.stop,
            "resolution": self.resolution,
        }

    @staticmethod
    def from_json(obj: object) -> InPlanePath:
        if not isinstance(obj, dict):
            raise ValueError(f"path must be an object, got {type(obj).__name__}")
        if obj.get("kind") != "in-plane":
            raise ValueError(f"path kind {obj.get('kind')!r} is not supported (only 'in-plane')")
        values: dict[str, float] = {}
        for key in ("start", "stop", "resolution", "light_offset"):
            v = obj.get(key, getattr(InPlanePath, key))
            if not isinstance(v, int | float) or isinstance(v, bool):
                raise ValueError(f"path.{key} must be a number, got {v!r}")
            values[key] = float(v)
        return InPlanePath(**values)


class PairSequence:
    """A plan that is a sequence of (light, view) pairs, seen by the samplers as positions 0..m-1 of one axis
    (t is the position). Subclasses provide `pairs`."""

    if TYPE_CHECKING:

        @property
        def pairs(self) -> tuple[tuple[Direction, Direction], ...]: ...

    @property
    def start(self) -> float:
        return 0.0

    @property
    def stop(self) -> float:
        return float(len(self.pairs) - 1)

    @cached_property
    def axis(self) -> Axis:  # made once: a sampler and the worker ask for it per point
        return Axis(0.0, self.stop, 1.0)

    @cached_property
    def grid(self) -> Grid:
        return Grid((self.axis,))

    def t(self, point: Point) -> float:
        (k,) = point
        return float(k)

    def point(self, t: float) -> Point:
        return (self.axis.index(t),)

    def directions(self, t: float) -> tuple[Direction, Direction]:
        return self.pairs[min(max(round(t), 0), len(self.pairs) - 1)]


@dataclass(frozen=True)
class DirectionList(PairSequence):
    """A plan of explicit (light, view) pairs, visited as a path in the order given: the samplers see the
    positions 0..m-1 of the list as a one-axis grid, so `uniform` spreads n over the list and `adaptive`
    places them where neighbouring pairs look most different. t is the position in the list."""

    pairs: tuple[tuple[Direction, Direction], ...]

    def __post_init__(self) -> None:
        if len(self.pairs) < 2:
            raise ValueError(f"a list of directions needs at least 2 (light, view) pairs, got {len(self.pairs)}")
        if len(set(self.pairs)) != len(self.pairs):
            raise ValueError("the list of directions holds the same (light, view) pair twice")

    def t_of(self, light: Direction, view: Direction) -> float:
        wanted = _angles(light, view)
        for k, (pl, pv) in enumerate(self.pairs):
            if max(abs(a - b) for a, b in zip(_angles(pl, pv), wanted, strict=True)) < 1e-6:
                return float(k)
        raise ValueError(f"light {light} and view {view} are not in the plan's list of directions")

    def to_json(self) -> dict[str, object]:
        return {
            "kind": "directions",
            "directions": [
                {"light": {"theta": lt.theta, "phi": lt.phi}, "view": {"theta": v.theta, "phi": v.phi}}
                for lt, v in self.pairs
            ],
        }

    @staticmethod
    def from_json(obj: dict[str, object]) -> DirectionList:
        items = obj.get("directions")
        if not isinstance(items, list):
            raise ValueError("plan.directions must be a list of {light: {theta, phi}, view: {theta, phi}}")
        pairs = []
        for i, item in enumerate(items):
            try:
                light, view = (Direction(float(item[w]["theta"]), float(item[w]["phi"])) for w in ("light", "view"))
            except (TypeError, KeyError, ValueError) as e:
                raise ValueError(f"plan.directions[{i}]: {e}") from None
            pairs.append((light, view))
        return DirectionList(tuple(pairs))


def _angles(light: Direction, view: Direction) -> tuple[float, float, float, float]:
    return light.theta, light.phi, view.theta, view.phi
