"""What the verbs share: their argument types (sample counts, seeds, materials, strategies, the path) and
the progress shown on stderr; each type raises `argparse.ArgumentTypeError` naming the flag and what it expects.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sized
from typing import TypeVar

from tqdm import tqdm

from btfscan.evaluation.sphere import (
    parse_light,
)
from btfscan.geometry import InPlanePath
from btfscan.materials import check_material
from btfscan.sampling import STRATEGIES

T = TypeVar("T")


PLAIN_EVERY_S = 30.0  # away from a terminal: a progress line at most this often


def bar(desc: str) -> Callable[[Iterable[T]], Iterable[T]]:
    """Progress on stderr over a finite iterable: a bar on a terminal; elsewhere (a script's log, `nohup`, a
    pipe) a line at most every `PLAIN_EVERY_S` and one at the end (`evaluate: 42 of 168 (25 %), 5 min 10 s,
    about 15 min left`), so that a long command is never silent.

    Items with a length are iterated as they come (the benchmarks' results arrive one material at a time);
    anything else is listed first, so that the total is known.
    """

    def wrap(items: Iterable[T]) -> Iterable[T]:
        sized = items if isinstance(items, Sized) else list(items)
        if sys.stderr.isatty():
            shown: Iterable[T] = tqdm(sized, desc=desc, leave=False, file=sys.stderr, mininterval=0.5)
            return shown
        return _lines(desc, sized, len(sized))

    return wrap


def _lines(desc: str, items: Iterable[T], total: int) -> Iterator[T]:
    started = said = time.monotonic()
    for done, item in enumerate(items, 1):
        yield item
        now = time.monotonic()
        if now - said >= PLAIN_EVERY_S or done == total:
            print(progress_line(desc, done, total, now - started), file=sys.stderr, flush=True)
            said = now


def progress_line(desc: str, done: int, total: int, elapsed_s: float) -> str:
    """`evaluate: 42 of 168 (25 %), 5 min 10 s, about 15 min left` (the rate so far)."""
    line = f"{desc}: {done} of {total} ({100 * done // max(total, 1)} %), {_duration(elapsed_s)}"
    if 0 < done < total:
        line += f", about {_duration(elapsed_s * (total - done) / done)} left"
    return line


def _duration(s: float) -> str:
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60)} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60)} min"


def whole_numbers(text: str) -> list[int]:
    """'30', '10,20,30', '5:60' (inclusive) or '5:60:5'; ValueError for anything else."""
    if ":" not in text:
        return [int(p) for p in text.split(",")]
    parts = [int(p) for p in text.split(":")]
    if len(parts) not in (2, 3):
        raise ValueError(text)
    return list(range(parts[0], parts[1] + 1, parts[2] if len(parts) == 3 else 1))


def _whole_numbers_of(text: str, flag: str, form: str, least: int, rule: str) -> list[int]:
    try:
        values = whole_numbers(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: expected {form}") from None
    if not values or min(values) < least:
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: {rule}")
    return values


def parse_ns(text: str) -> list[int]:
    """'30', '10,20,30', '5:60' (inclusive) or '5:60:5'."""
    return _whole_numbers_of(text, "--n", "N, N,M,... or A:B[:STEP]", 1, "sample counts must be at least 1")


def parse_seeds(text: str) -> list[int]:
    """'1000:1199' (inclusive) or '3,17,40': seeds of the random family."""
    return _whole_numbers_of(text, "--seeds", "A:B or S,T,...", 0, "seeds are whole numbers from 0")


def material_arg(text: str) -> str:
    try:
        return check_material(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def material_list(text: str) -> list[str]:
    return [material_arg(m) for m in text.split(",")]


def parse_strategies(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in STRATEGIES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown strategy {', '.join(unknown) or text!r}; known: {', '.join(sorted(STRATEGIES))}"
        )
    return names


def light_arg(text: str) -> tuple[float, float]:
    try:
        return parse_light(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def path_args(p: argparse.ArgumentParser) -> None:
    d = InPlanePath()
    p.add_argument("--start", type=float, default=d.start, help="first view angle t (deg)")
    p.add_argument("--stop", type=float, default=d.stop, help="last view angle t (deg)")
    p.add_argument("--resolution", type=float, default=d.resolution, help="grid step (deg)")
    p.add_argument("--light-offset", type=float, default=d.light_offset, help="light angle minus view angle")
