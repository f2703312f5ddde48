"""The verbs of reconstruction: `reconstruct` (every pair of a hemisphere scan from its samples) and
`train-prior` (the learned prior from the random family's design seeds)."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from btfscan.cli.args import bar, parse_seeds
from btfscan.reconstruction.methods import DEFAULT, METHODS
from btfscan.reconstruction.output import reconstruct_dataset
from btfscan.reconstruction.prior import shipped_path
from btfscan.reconstruction.train import COMPONENTS, DESIGN_SEEDS, SIZE, TEXELS, provenance, train


def cmd_reconstruct(a: argparse.Namespace) -> None:
    start = time.monotonic()
    done = reconstruct_dataset(a.dataset, a.out, a.method, bar("write"))
    print(
        f"wrote {done.pairs} pairs ({done.measured} measured, the rest by {done.method}) to {a.out} "
        f"in {time.monotonic() - start:.1f} s"
    )


def cmd_train_prior(a: argparse.Namespace) -> None:
    if max(a.seeds) >= 1000:
        raise ValueError("--seeds: the prior learns from design seeds (below 1000); 1000-1199 are the report's")
    prior = train(a.seeds, a.plan, a.size, a.texels, a.components, a.jobs, bar("materials"))
    command = "btfscan " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["train-prior"] else "btfscan train-prior"
    prior.save(a.out, provenance(command, a.seeds, a.plan, a.size, a.texels, a.components))
    print(f"wrote {a.out} ({a.out.stat().st_size // 1024} kB) and {a.out.with_suffix('.json').name}")


def add_commands(sub: Any) -> None:
    """`btfscan reconstruct`, `btfscan train-prior`"""
    s = sub.add_parser("reconstruct", help="every pair of a hemisphere scan from its samples, as a dense dataset")
    s.add_argument("dataset", type=Path, help="a hemisphere dataset folder (only the samples its manifest lists)")
    s.add_argument("out", type=Path, help="the dense dataset folder to write (new or empty)")
    s.add_argument(
        "--method",
        choices=list(METHODS),
        default=DEFAULT,
        help=f"reconstructor (default {DEFAULT}: the better "
        "of interpolation and prior by cross-validation over the measured pairs)",
    )
    s.set_defaults(func=cmd_reconstruct)

    s = sub.add_parser("train-prior", help="the learned prior from the random family's design seeds")
    s.add_argument("--seeds", type=parse_seeds, default=list(DESIGN_SEEDS), help="design seeds (default 0:199)")
    s.add_argument("--plan", default="ubo81", help="the direction set of lights and views (default ubo81)")
    s.add_argument("--size", type=int, default=SIZE, help=f"render size in pixels (default {SIZE})")
    s.add_argument("--texels", type=int, default=TEXELS, help=f"texels drawn per material (default {TEXELS})")
    s.add_argument("--components", type=int, default=COMPONENTS, help=f"basis curves (default {COMPONENTS})")
    s.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes (default: one per core)")
    s.add_argument("--out", type=Path, default=shipped_path(), help="the .npz to write (default: the shipped one)")
    s.set_defaults(func=cmd_train_prior)
