"""The rig layer's exceptions: every fault a stage or camera can have, each naming the axis and what happened.

The server maps these to responses in one place; drivers raise nothing else for device faults.
"""

from __future__ import annotations


class RigError(Exception):
    """A fault of the rig hardware (or its simulator)."""


class OutOfRange(RigError):
    """A requested position outside an axis' soft limits; refused before any byte is sent."""

    def __init__(self, axis: str, value: float, low: float, high: float) -> None:
        over = value - high if value > high else low - value
        super().__init__(f"{axis}: {value:g} deg is outside the soft limits {low:g}..{high:g} deg (by {over:g} deg)")
        self.axis = axis


class StageTimeout(RigError):
    """A reply or a move that did not come in time."""


class DeviceError(RigError):
    """The controller refused a command or answered something that cannot be understood."""


class LimitHit(RigError):
    """A limit sensor stopped an axis."""


class Alarm(RigError):
    """The controller raised an alarm (its code and meaning are in the message)."""


class ConnectionLost(RigError):
    """The transport to the controller closed or failed."""
