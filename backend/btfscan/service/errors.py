"""The errors the archive's services raise for a request they refuse, each mapped to one HTTP status in
`btfscan.api.deps.ERRORS`: `Invalid` (422, naming the field), `TooLarge` (413), `NotPossible` (409), `Busy` (503,
with Retry-After).
"""

from __future__ import annotations


def shorten(text: str, most: int = 120, kept: int = 80) -> str:
    """`text` as it is, or when longer than `most` its first `kept` characters and its length: what a message
    shows of a value it refuses (a name, a repr), never the whole of a long one."""
    return text if len(text) <= most else f"{text[:kept]}... ({len(text):,} characters)"


class Invalid(ValueError):
    """What was sent cannot be used; `field` names the part of the request that is wrong."""

    def __init__(self, detail: str, field: str | None = None) -> None:
        super().__init__(detail)
        self.field = field


class TooLarge(Invalid):
    """What was sent is larger than the server takes."""


class NotPossible(RuntimeError):
    """Not possible with the object as it is now (a scan still running, one that is not dense)."""


class Busy(RuntimeError):
    """The server is doing as much of this work as it takes at once; `retry_after_s`: when to ask again."""

    def __init__(self, detail: str, retry_after_s: int = 2) -> None:
        super().__init__(detail)
        self.retry_after_s = retry_after_s
