"""Hemisphere plans: sets of directions over the hemisphere, and every (light, view) pair of two of them.

Direction sets (a JSON spec is the string or the object):

- `"ubo81"`: the Bonn UBO2003 set, theta 0, 15, 30, 45, 60, 75 deg with 1, 6, 12, 18, 20 and 24 azimuths
  equally spaced from phi = 0 (81 directions).
- `{"theta_step": S, "theta_max": M}` (on the command line `rings:S,M`): rings at theta = 0, S, 2S, ... <= M;
  the ring at theta has round(360 sin(theta) / S) azimuths (at least 1) equally spaced from phi = 0, so
  neighbours along a ring are about S apart, as neighbouring rings are. `rings:15,75` has 1, 6, 12, 17, 21,
  23 = 80 directions, close to ubo81.
- `{"list": [[theta, phi], ...]}`: the directions given, in that order (an imported Bonn zip with another set).

A hemisphere plan `{"kind": "hemisphere", "lights": SET, "views": SET}` is the product of the two sets,
views outer and lights inner (a fixed camera turns the sample for a new view, the light arm alone for a new
light). Bound to a rig (`on_rig`), it drops the pairs the rig cannot reach and keeps each with the reason the
rig's `Reach` gives (the light arm too close to the camera, a stage limit): a plan knows nothing of stages.
Samplers see the plan's pairs as positions 0..m-1 of a one-axis grid, as for an explicit list; 4-D samplers
read the directions.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Direction, PairSequence

UBO81_RINGS = ((0.0, 1), (15.0, 6), (30.0, 12), (45.0, 18), (60.0, 20), (75.0, 24))
MAX_DIRECTIONS = 10_000  # a direction set larger than this is a typo, not a scan (ubo81 has 81)


def _ring(theta: float, count: int) -> list[Direction]:
    return [Direction(theta, round(360.0 * k / count, 9)) for k in range(count)]


@dataclass(frozen=True)
class DirectionSet:
    """Named directions over the hemisphere; `spec` is what the JSON plan says."""

    spec: str | dict[str, Any]
    directions: tuple[Direction, ...] = field(compare=False)

    @staticmethod
    def from_spec(spec: object, where: str = "directions") -> DirectionSet:
        """`"ubo81"`, `"rings:S,M"` or `{"theta_step": S, "theta_max": M}`; ValueError naming `where`."""
        if spec == "ubo81":
            return DirectionSet("ubo81", tuple(d for theta, count in UBO81_RINGS for d in _ring(theta, count)))
        if isinstance(spec, str) and spec.startswith("rings:"):
            parts = spec.removeprefix("rings:").split(",")
            try:
                step, top = (float(p) for p in parts)
            except ValueError:
                raise ValueError(f"{where}: {spec!r} is not rings:THETA_STEP,THETA_MAX (e.g. rings:15,75)") from None
            return DirectionSet.from_spec({"theta_step": step, "theta_max": top}, where)
        if isinstance(spec, dict) and "list" in spec:
            return DirectionSet._listed(spec, where)
        if isinstance(spec, dict):
            unknown = sorted(set(spec) - {"theta_step", "theta_max"})
            if unknown:
                raise ValueError(f"{where}: unknown key {unknown[0]!r} (a ring set has theta_step and theta_max)")
            values = {}
            for key in ("theta_step", "theta_max"):
                v = spec.get(key)
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ValueError(f"{where}.{key} must be a number of degrees, got {v!r}")
                values[key] = float(v)
            step, top = values["theta_step"], values["theta_max"]
            if not 0.0 < step <= 90.0:
                raise ValueError(f"{where}.theta_step must be in (0, 90] degrees, got {step:g}")
            if not 0.0 <= top <= 90.0:
                raise ValueError(f"{where}.theta_max must be in [0, 90] degrees, got {top:g}")
            if top / step > MAX_DIRECTIONS:  # before counting them: a tiny step would be rings without end
                raise ValueError(
                    f"{where}: rings of {step:g} deg up to {top:g} deg are more than {MAX_DIRECTIONS} directions"
                )
            thetas = [round(k * step, 9) for k in range(int(top / step + 1e-9) + 1)]
            counts = [max(1, round(360.0 * math.sin(math.radians(t)) / step)) for t in thetas]
            if sum(counts) > MAX_DIRECTIONS:
                raise ValueError(
                    f"{where}: rings of {step:g} deg up to {top:g} deg are {sum(counts)} directions; "
                    f"at most {MAX_DIRECTIONS} are allowed"
                )
            directions = tuple(d for t, c in zip(thetas, counts, strict=True) for d in _ring(t, c))
            return DirectionSet({"theta_step": step, "theta_max": top}, directions)
        raise ValueError(
            f"{where} must be 'ubo81', 'rings:STEP,MAX', {{theta_step, theta_max}} or {{list: [[theta, phi], ...]}}, "
            f"got {spec!r}"
        )

    @staticmethod
    def _listed(spec: dict[str, object], where: str) -> DirectionSet:
        unknown = sorted(set(spec) - {"list"})
        if unknown:
            raise ValueError(f"{where}: unknown key {unknown[0]!r} (a listed set has only 'list')")
        items = spec["list"]
        if not isinstance(items, list) or not 1 <= len(items) <= MAX_DIRECTIONS:
            raise ValueError(f"{where}.list must be a list of 1 to {MAX_DIRECTIONS} [theta, phi] pairs")
        directions = []
        for i, item in enumerate(items):
            ok = isinstance(item, list | tuple) and len(item) == 2
            ok = ok and all(not isinstance(v, bool) and isinstance(v, int | float) for v in item)
            if not ok:
                raise ValueError(f"{where}.list[{i}] must be [theta, phi] in degrees, got {item!r}")
            try:
                directions.append(Direction(float(item[0]), float(item[1])))
            except ValueError as e:
                raise ValueError(f"{where}.list[{i}]: {e}") from None
        if len(set(directions)) != len(directions):
            raise ValueError(f"{where}.list holds the same direction twice")
        return DirectionSet({"list": [[d.theta, d.phi] for d in directions]}, tuple(directions))

    def __hash__(self) -> int:  # the spec may be a dict: hashed by its items (plans are cache keys)
        return hash(json.dumps(self.spec, sort_keys=True))

    def to_json(self) -> str | dict[str, Any]:
        return self.spec

    def vectors(self) -> NDArray[np.float64]:
        return np.array([d.vector() for d in self.directions])


class Reach(Protocol):
    """What a plan needs of a rig (its kinematics provide it): which pairs it cannot reach, and why. Hashable,
    since bound plans are cached per rig."""

    def unreachable(self, pairs: list[tuple[Direction, Direction]]) -> list[str | None]:
        """For each (light, view) pair, None if the rig reaches it, else the reason it does not."""
        ...

    def __hash__(self) -> int: ...


@dataclass(frozen=True)
class Excluded:
    """A pair of the product the rig cannot reach, and why."""

    light: Direction
    view: Direction
    reason: str


@dataclass(frozen=True)
class HemispherePlan(PairSequence):
    """Every (light, view) pair of two direction sets, minus those `excluded` on the rig it is bound to (the
    samplers see positions 0..m-1 of its pairs, as of an explicit list)."""

    lights: DirectionSet
    views: DirectionSet
    excluded: tuple[Excluded, ...] = ()

    @cached_property
    def pairs(self) -> tuple[tuple[Direction, Direction], ...]:
        dropped = {(e.light, e.view) for e in self.excluded}
        return tuple(
            (light, view)
            for view in self.views.directions
            for light in self.lights.directions
            if (light, view) not in dropped
        )

    @cached_property
    def light_vectors(self) -> NDArray[np.float64]:
        """Each pair's light as a unit vector (pairs, 3)."""
        return np.array([light.vector() for light, _ in self.pairs]).reshape(-1, 3)

    @cached_property
    def view_vectors(self) -> NDArray[np.float64]:
        return np.array([view.vector() for _, view in self.pairs]).reshape(-1, 3)

    @cached_property
    def _index(self) -> dict[tuple[Direction, Direction], int]:
        return {pair: k for k, pair in enumerate(self.pairs)}

    def on_rig(self, reach: Reach) -> HemispherePlan:
        """The plan without the pairs `reach` says the rig cannot reach, each kept in `excluded` with its reason."""
        product = [(light, view) for view in self.views.directions for light in self.lights.directions]
        reasons = reach.unreachable(product)
        excluded = [Excluded(light, view, why) for (light, view), why in zip(product, reasons, strict=True) if why]
        plan = HemispherePlan(self.lights, self.views, tuple(excluded))
        if len(plan.pairs) < 2:
            raise ValueError(f"the rig reaches only {len(plan.pairs)} of the plan's {self.size} (light, view) pairs")
        return plan

    @property
    def size(self) -> int:
        """Pairs of the full product."""
        return len(self.lights.directions) * len(self.views.directions)

    def t_of(self, light: Direction, view: Direction) -> float:
        k = self._index.get((light, view))
        if k is None:
            raise ValueError(f"light {light} and view {view} are not a pair of the hemisphere plan")
        return float(k)

    def to_json(self) -> dict[str, object]:
        return {"kind": "hemisphere", "lights": self.lights.to_json(), "views": self.views.to_json()}

    @staticmethod
    def from_json(obj: dict[str, object]) -> HemispherePlan:
        unknown = sorted(set(obj) - {"kind", "lights", "views"})
        if unknown:
            raise ValueError(f"plan: unknown key {unknown[0]!r} (a hemisphere plan has lights and views)")
        return HemispherePlan(
            DirectionSet.from_spec(obj.get("lights"), "plan.lights"),
            DirectionSet.from_spec(obj.get("views"), "plan.views"),
        )

    @staticmethod
    def of(lights: str, views: str | None = None) -> HemispherePlan:
        """The plan of two set specs as typed on the command line (`views` defaults to `lights`)."""
        return HemispherePlan(
            DirectionSet.from_spec(lights, "lights"), DirectionSet.from_spec(views or lights, "views")
        )
