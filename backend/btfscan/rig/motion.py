"""Trapezoidal motion of stage axes: how long a move takes and where an axis is on the way.

Pure functions of (distance, speed, acceleration); the simulated stage and the controller simulators share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Profile:
    """An axis' motion limits: top speed (deg/s) and acceleration = deceleration (deg/s^2)."""

    speed: float = 20.0
    accel: float = 40.0

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.accel > 0):
            raise ValueError(f"speed and acceleration must be positive, got {self.speed}, {self.accel}")

    def duration(self, distance: float) -> float:
        """Seconds to travel |distance| degrees from rest to rest."""
        d = abs(distance)
        ramp = self.speed * self.speed / self.accel  # distance spent accelerating plus decelerating
        if d >= ramp:
            return d / self.speed + self.speed / self.accel
        return 2.0 * math.sqrt(d / self.accel)

    def travelled(self, distance: float, elapsed: float) -> float:
        """Signed degrees covered `elapsed` seconds into a move of `distance` degrees."""
        d, sign = abs(distance), math.copysign(1.0, distance)
        total = self.duration(d)
        if elapsed <= 0:
            return 0.0
        if elapsed >= total:
            return distance
        peak = min(self.speed, math.sqrt(d * self.accel))  # a short move never reaches top speed
        t_ramp = peak / self.accel
        if elapsed < t_ramp:
            s = 0.5 * self.accel * elapsed * elapsed
        elif elapsed < total - t_ramp:
            s = 0.5 * self.accel * t_ramp * t_ramp + peak * (elapsed - t_ramp)
        else:
            left = total - elapsed
            s = d - 0.5 * self.accel * left * left
        return sign * s
