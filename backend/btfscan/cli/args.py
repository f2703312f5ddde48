"""What the verbs share: their argument types (sample counts, seeds, materials, strategies, the path) and
the progress bar; each type raises `argparse.ArgumentTypeError` naming the flag and what it expects.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Sized
from typing import TypeVar

from tqdm import tqdm

from btfscan.evaluation.sphere import (
    parse_light,
)
from btfscan.geometry import InPlanePath
from btfscan.materials import check_material
from btfscan.sampling import STRATEGIES

T = TypeVar("T")


def bar(desc: str) -> Callable[[Iterable[T]], Iterable[T]]:
    """A progress bar on stderr (shown on a terminal only) over a finite iterable.

    Items with a length are iterated as they come (the benchmarks' results arrive one material at a time);
    anything else is listed first, so that tqdm knows the total.
    """

    def wrap(items: Iterable[T]) -> Iterable[T]:
        sized = items if isinstance(items, Sized) else list(items)
        bar: Iterable[T] = tqdm(sized, desc=desc, leave=False, file=sys.stderr, mininterval=0.5, disable=None)
        return bar

    return wrap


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
