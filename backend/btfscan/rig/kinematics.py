"""Kinematics of the 4-axis goniometer: stage axis positions <-> light and view directions in the sample frame.

Contract: `forward(axes)` gives (light, view); `inverse(light, view, current)` gives the axis positions within
limits and nearest `current`, or raises `Unreachable` naming the limit and by how much it is missed.

World frame: the camera looks from +X at the origin, Z is up, and the light arm turns about Z in the camera's
horizontal plane (light angle 0 would be the camera itself). The sample stage nests pan (about Z), tilt (about
the horizontal axis across the camera's view) and roll (about the sample normal). At all zeros the sample
normal faces the camera and its +x axis lies horizontal, so pan = t with the light at -offset is the paper's
in-plane path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from btfscan.geometry import Direction

Mat = NDArray[np.float64]

# sample frame at all zeros, as world vectors (columns x_s, y_s, n_s)
R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAMERA = np.array([1.0, 0.0, 0.0])


class Unreachable(ValueError):
    """A pair of directions the rig cannot produce; says which limit and by how much."""

    def __init__(self, axis: str, message: str, excess_deg: float, near_camera: bool = False) -> None:
        super().__init__(message)
        self.axis = axis
        self.excess_deg = excess_deg
        self.near_camera = near_camera  # the light arm too close to the camera (not an axis limit)


@dataclass(frozen=True)
class Axes:
    """Stage positions in degrees."""

    pan: float = 0.0
    tilt: float = 0.0
    roll: float = 0.0
    light: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class AxisLimit:
    """One axis: a travel range (None for an endless axis) and the step it moves in."""

    low: float | None
    high: float | None
    resolution: float

    @property
    def endless(self) -> bool:
        return self.low is None


AXIS_NAMES = ("pan", "tilt", "roll", "light")


@dataclass(frozen=True)
class Kinematics:
    """The rig's geometry and limits (defaults: the paper's stage)."""

    pan: AxisLimit = AxisLimit(-90.0, 90.0, 0.002)
    tilt: AxisLimit = AxisLimit(0.0, 90.0, 0.001)
    roll: AxisLimit = AxisLimit(None, None, 0.002)
    light: AxisLimit = AxisLimit(None, None, 0.002)
    min_light_to_camera: float = 5.0  # the light arm blocks the view closer than this

    def limit(self, axis: str) -> AxisLimit:
        limit: AxisLimit = getattr(self, axis)
        return limit

    def orientation(self, axes: Axes) -> Mat:
        """World coordinates of the sample frame's axes (columns x_s, y_s, n_s)."""
        r: Mat = _rot_z(axes.pan) @ _rot_y(-axes.tilt) @ _rot_x(axes.roll) @ R0
        return r

    def forward(self, axes: Axes) -> tuple[Direction, Direction]:
        """(light, view) in the sample frame for the given stage positions."""
        r = self.orientation(axes)
        view = r.T @ CAMERA
        light = r.T @ _light_vector(axes.light)
        return _direction(light, "light"), _direction(view, "view")

    def check(self, axes: Axes) -> None:
        """Raise `Unreachable` if a position is outside an axis' travel or the light arm blocks the camera."""
        problem = self._violation(tuple(float(getattr(axes, n)) for n in AXIS_NAMES))
        if problem is not None:
            raise problem

    def _violation(self, values: Sequence[float]) -> Unreachable | None:
        """What `check` raises for a position given as (pan, tilt, roll, light), or None."""
        for name, value in zip(AXIS_NAMES, values, strict=True):
            lim = self.limit(name)
            if lim.low is not None and value < lim.low - 1e-9:
                return Unreachable(
                    name,
                    f"{name} {value:.3f} deg is below its limit {lim.low:g} by {lim.low - value:.3f} deg",
                    lim.low - value,
                )
            if lim.high is not None and value > lim.high + 1e-9:
                return Unreachable(
                    name,
                    f"{name} {value:.3f} deg is beyond its limit {lim.high:g} by {value - lim.high:.3f} deg",
                    value - lim.high,
                )
        gap = abs(_wrap(values[3]))
        if gap < self.min_light_to_camera - 1e-9:
            return Unreachable(
                "light",
                f"the light arm would be {gap:.3f} deg from the camera; it must stay {self.min_light_to_camera:g} deg "
                f"away (short by {self.min_light_to_camera - gap:.3f} deg)",
                self.min_light_to_camera - gap,
                near_camera=True,
            )
        return None

    def inverse(self, light: Direction, view: Direction, current: Axes | None = None) -> Axes:
        """Stage positions that produce (light, view), within limits and with the least travel from `current`.

        Parameters
        ----------
        light, view
            Directions in the sample frame.
        current
            Where the stage is now; endless axes are unwrapped to the nearest equivalent angle.

        Raises
        ------
        Unreachable
            If no solution respects every limit; the error names the limit missed by the least.
        """
        current = current or Axes()
        v, lv = view.vector(), light.vector()
        gap = math.degrees(math.acos(float(np.clip(v @ lv, -1.0, 1.0))))
        if gap < self.min_light_to_camera:
            raise Unreachable(
                "light",
                f"light and view are {gap:.3f} deg apart; the light arm must stay {self.min_light_to_camera:g} deg "
                f"from the camera (short by {self.min_light_to_camera - gap:.3f} deg)",
                self.min_light_to_camera - gap,
                near_camera=True,
            )
        candidates: list[Axes] = []
        failures: list[Unreachable] = []
        for sign in (1.0, -1.0):
            axes = self._solve(v, lv, sign * gap, current)
            try:
                self.check(axes)
            except Unreachable as e:
                failures.append(e)
                continue
            candidates.append(axes)
        if not candidates:
            raise min(failures, key=lambda e: e.excess_deg)
        return min(candidates, key=lambda a: _travel(a, current))

    def unreachable(self, pairs: list[tuple[Direction, Direction]]) -> list[str | None]:
        """For each (light, view) pair, None if the rig reaches it from the rest pose, else why not (what a
        hemisphere plan needs of a rig: `btfscan.hemisphere.Reach`; vectorised, 6,561 pairs in a few ms)."""
        _, errors = self.inverse_many(pairs)
        return [None if e is None else str(e) for e in errors]

    def inverse_many(
        self, pairs: Sequence[tuple[Direction, Direction]], current: Axes | None = None
    ) -> tuple[Mat, list[Unreachable | None]]:
        """`inverse` for many pairs at once, vectorised: (poses, errors). Row i of poses (pan, tilt, roll, light)
        is what `inverse(*pairs[i], current)` gives, and errors[i] is None; for a pair it cannot reach the row is
        NaN and errors[i] the `Unreachable` it would raise, with the same message (6,561 pairs: ~20 ms)."""
        current = current or Axes()
        m = len(pairs)
        poses = np.full((m, 4), np.nan)
        errors: list[Unreachable | None] = [None] * m
        if m == 0:
            return poses, errors
        v = np.array([view.vector() for _, view in pairs])
        lv = np.array([light.vector() for light, _ in pairs])
        gap = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", v, lv), -1.0, 1.0)))
        e2 = lv - np.einsum("ij,ij->i", lv, v)[:, None] * v
        norm = np.linalg.norm(e2, axis=1)
        degenerate = (gap < self.min_light_to_camera) | (norm < 1e-12)
        e2 = e2 / np.where(norm < 1e-12, 1.0, norm)[:, None]
        sample = np.stack([v, e2, np.cross(v, e2)], axis=2)  # frame(v, lv): columns e1, e2, e3
        here = np.array([getattr(current, n) for n in AXIS_NAMES])
        solutions: list[Mat] = []
        for sign in (1.0, -1.0):
            world = np.diag([1.0, sign, sign])  # frame(camera, light at sign * gap): gap is in (0, 180)
            mm = np.einsum("ab,ncb,cd->nad", world, sample, R0.T)  # frame(world) frame(sample)^T R0^T
            tilt = np.degrees(np.arcsin(np.clip(mm[:, 2, 0], -1.0, 1.0)))
            pan = np.degrees(np.arctan2(mm[:, 1, 0], mm[:, 0, 0]))
            roll = np.degrees(np.arctan2(mm[:, 2, 1], mm[:, 2, 2]))
            degenerate |= np.abs(mm[:, 2, 0]) > 1.0 - 1e-12  # gimbal: the scalar rule keeps pan
            columns = [pan, tilt, here[2] + _wrap_many(roll - here[2]), here[3] + _wrap_many(sign * gap - here[3])]
            solutions.append(np.stack([self._quantise_many(n, c) for n, c in zip(AXIS_NAMES, columns, strict=True)], 1))
        ok = [self._within(s) for s in solutions]
        travel = [np.abs(s - here).sum(axis=1) for s in solutions]
        second = ok[1] & (~ok[0] | (travel[1] < travel[0]))  # min() keeps the first of equals
        poses = np.where(second[:, None], solutions[1], np.where(ok[0][:, None], solutions[0], np.nan))
        for i in np.flatnonzero(~degenerate & ~(ok[0] | ok[1])):  # both solutions fail: the nearer miss, as `inverse`
            misses = [self._violation([float(x) for x in s[i]]) for s in solutions]
            errors[i] = min((e for e in misses if e is not None), key=lambda e: e.excess_deg)
        for i in np.flatnonzero(degenerate):  # the light at the camera, or the rare gimbal: the scalar rule
            poses[i] = np.nan
            try:
                a = self.inverse(*pairs[int(i)], current)
            except Unreachable as e:
                errors[i] = e
            else:
                poses[i] = [getattr(a, n) for n in AXIS_NAMES]
        return poses, errors

    def _within(self, poses: Mat) -> NDArray[np.bool_]:
        """Rows that `check` accepts."""
        ok = np.ones(len(poses), dtype=bool)
        for i, name in enumerate(AXIS_NAMES):
            lim = self.limit(name)
            if lim.low is not None:
                ok &= poses[:, i] >= lim.low - 1e-9
            if lim.high is not None:
                ok &= poses[:, i] <= lim.high + 1e-9
        return ok & (np.abs(_wrap_many(poses[:, 3])) >= self.min_light_to_camera - 1e-9)

    def _quantise_many(self, axis: str, values: Mat) -> Mat:
        step = self.limit(axis).resolution
        return np.asarray(np.round(np.round(values / step) * step, 9))

    def _solve(self, v: Mat, lv: Mat, light_angle: float, current: Axes) -> Axes:
        """The orientation that sends v to the camera and lv to the light at `light_angle`, as stage angles."""
        world = np.stack([CAMERA, _light_vector(light_angle)])
        sample = np.stack([v, lv])
        m = _rotation_between(sample, world) @ R0.T  # = Rz(pan) Ry(-tilt) Rx(roll)
        tilt = math.degrees(math.asin(float(np.clip(m[2, 0], -1.0, 1.0))))
        if abs(m[2, 0]) > 1.0 - 1e-12:  # normal vertical: pan and roll turn about the same axis; keep pan
            pan = current.pan
            roll = _gimbal_roll(m, pan)
        else:
            pan = math.degrees(math.atan2(m[1, 0], m[0, 0]))
            roll = math.degrees(math.atan2(m[2, 1], m[2, 2]))
        return Axes(
            pan=self._quantise("pan", pan),
            tilt=self._quantise("tilt", tilt),
            roll=self._quantise("roll", current.roll + _wrap(roll - current.roll)),
            light=self._quantise("light", current.light + _wrap(light_angle - current.light)),
        )

    def _quantise(self, axis: str, value: float) -> float:
        step = self.limit(axis).resolution
        return round(round(value / step) * step, 9)


def _gimbal_roll(m: Mat, pan: float) -> float:
    """Roll at tilt = +-90 deg, given the pan kept: solve Rz(pan) Ry(-tilt) Rx(roll) = m for roll."""
    rest = _rot_y(-90.0 if m[2, 0] > 0 else 90.0).T @ _rot_z(pan).T @ m
    return math.degrees(math.atan2(rest[2, 1], rest[1, 1]))


def _travel(a: Axes, b: Axes) -> float:
    return sum(abs(float(getattr(a, n)) - float(getattr(b, n))) for n in AXIS_NAMES)


def _wrap_many(deg: Mat) -> Mat:
    """`_wrap`, elementwise."""
    w = np.fmod(deg + 180.0, 360.0)
    return np.asarray(np.where(w <= 0, w + 360.0, w) - 180.0)


def _wrap(deg: float) -> float:
    """The angle in (-180, 180]."""
    w = math.fmod(deg + 180.0, 360.0)
    return (w + 360.0 if w <= 0 else w) - 180.0


def _light_vector(angle: float) -> Mat:
    a = math.radians(angle)
    return np.array([math.cos(a), math.sin(a), 0.0])


def _direction(vec: Mat, what: str) -> Direction:
    z = float(np.clip(vec[2], -1.0, 1.0))
    if z < -1e-9:
        raise Unreachable(
            what,
            f"the {what} is {math.degrees(math.asin(-z)):.3f} deg below the sample's horizon",
            math.degrees(math.asin(-z)),
        )
    theta = math.degrees(math.acos(z))
    phi = math.degrees(math.atan2(vec[1], vec[0])) % 360.0 if theta > 1e-9 else 0.0
    return Direction(min(theta, 90.0), 0.0 if phi >= 360.0 - 1e-9 else phi)


def _rot_x(deg: float) -> Mat:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(deg: float) -> Mat:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(deg: float) -> Mat:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_between(a: Mat, b: Mat) -> Mat:
    """The rotation R with R a_i = b_i for two pairs of unit vectors at the same angle (rows of a and b)."""

    def frame(p: Mat, q: Mat) -> Mat:
        e1 = p / np.linalg.norm(p)
        e2 = q - (q @ e1) * e1
        e2 /= np.linalg.norm(e2)
        return np.stack([e1, e2, np.cross(e1, e2)], axis=1)

    return frame(b[0], b[1]) @ frame(a[0], a[1]).T
