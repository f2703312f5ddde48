"""Reconstruction's costs: loading the shipped prior, and `btfscan reconstruct` of a 64 px ubo81 x ubo81 scan
from 328 measured pairs (5 %), wall time and peak memory of the process, for each method.

The issue's targets: the prior loads in under a second; `reconstruct` from 328 pairs at 64 px takes under 30 s
and under 2 GB on 2 cores. Prints numbers (bench/results/reconstruction.txt); nothing asserted.

.venv/bin/python bench/reconstruction.py [--material random:1000] [--size 64] [-n 328]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from btfscan.dataset import write_dataset
from btfscan.hemisphere import HemispherePlan
from btfscan.materials import Material
from btfscan.reconstruction.prior import Prior, shipped_path
from btfscan.sampling import sampler_for
from record import recorded  # bench/record.py: the script's own folder is on sys.path

BTFSCAN = Path(sys.executable).with_name("btfscan")
PEAK = (  # runs a command and prints its peak resident memory in kB (of it alone: a process of its own)
    "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL); "
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
)


def uniform(plan: HemispherePlan, n: int) -> list[int]:
    """The uniform strategy's n positions (it places by geometry alone: the images it is told do not matter)."""
    sampler = sampler_for("uniform", plan, n)
    blank = np.zeros((4, 4, 3), np.float32)
    out = []
    while (point := sampler.ask()) is not None:
        sampler.tell(point, blank)
        out.append(point[0])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--material", default="random:1000")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("-n", type=int, default=328)
    a = p.parse_args()
    with recorded("reconstruction"):
        start = time.perf_counter()
        Prior.load(shipped_path())
        print(
            f"shipped prior: loaded in {(time.perf_counter() - start) * 1000:.0f} ms "
            f"({shipped_path().stat().st_size // 1024} kB)"
        )
        plan = HemispherePlan.of("ubo81")
        chosen = uniform(plan, a.n)
        m = Material(a.material, a.size)
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / "scan"
            write_dataset(src, a.material, [(*plan.pairs[k], m.render(*plan.pairs[k])) for k in chosen], plan)
            print(f"{a.material}, {a.size} px colour, {a.n} of {len(plan.pairs)} pairs (uniform):")
            for method in ("interpolation", "prior", "auto"):
                command = [str(BTFSCAN), "reconstruct", str(src), str(Path(tmp) / method), "--method", method]
                start = time.perf_counter()
                peak = subprocess.run(
                    [sys.executable, "-c", PEAK, *command], check=True, capture_output=True, text=True
                ).stdout.strip()
                took = time.perf_counter() - start
                print(f"  reconstruct --method {method:13s} {took:6.1f} s, peak {int(peak) / 1024:6.0f} MB")


if __name__ == "__main__":
    main()
