"""What a benchmark prints, kept: `recorded(name)` copies stdout into `bench/results/NAME.txt`.

The documentation shows benchmark numbers from these files (docs/hooks.py includes them), so a figure in the
docs is what a run printed, not text copied by hand. Each file starts with one line saying when, on what and
at which commit it was made; `make bench` writes them all anew.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import platform
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

RESULTS = Path(__file__).resolve().parent / "results"


class _Tee:
    def __init__(self, *streams: TextIO) -> None:
        self.streams = streams

    def write(self, text: str) -> int:
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self) -> None:
        for s in self.streams:
            s.flush()


def provenance() -> str:
    """One line: the UTC date, the machine (CPU count, Python) and the commit the numbers were measured at."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True, cwd=RESULTS.parent
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    return f"measured {when} on {os.cpu_count()} cores, Python {platform.python_version()}, commit {commit}"


@contextlib.contextmanager
def recorded(name: str) -> Iterator[None]:
    """Print as usual and also into bench/results/NAME.txt (written whole at the end, so a failed run keeps the
    previous file)."""
    RESULTS.mkdir(exist_ok=True)
    target = RESULTS / f"{name}.txt"
    partial = target.with_suffix(".txt.tmp")
    with partial.open("w", encoding="utf-8") as f:
        f.write(f"# {provenance()}\n")
        with contextlib.redirect_stdout(_Tee(sys.stdout, f)):
            yield
    partial.replace(target)
