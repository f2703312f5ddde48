"""Benchmarks of the sampling core; prints numbers, kept in bench/results/run.txt (the docs:
results/benchmarks.md). Not a test: nothing is asserted.

.venv/bin/python bench/run.py [--size 512] [--repeat 20]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from btfscan.exr import read_exr, write_exr
from btfscan.geometry import InPlanePath
from btfscan.materials import Material, material_names
from btfscan.sampling import STRATEGIES, make_sampler
from record import recorded  # bench/record.py: the script's own folder is on sys.path


def timed(fn: Callable[[], object], repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def ms(xs: list[float]) -> str:
    return (
        f"mean {1000 * statistics.mean(xs):7.2f} ms   median {1000 * statistics.median(xs):7.2f} ms"
        f"   max {1000 * max(xs):7.2f} ms"
    )


def bench_simulator(size: int, repeat: int) -> None:
    path = InPlanePath()
    print(f"simulator, one {size}x{size} image (after the material's maps are built once):")
    for name in material_names():
        m = Material(name, size)
        t0 = time.perf_counter()
        _ = m.surface
        build = time.perf_counter() - t0
        xs = []
        for t in np.linspace(-79, 79, repeat):
            light, view = path.directions(float(t))
            xs += timed(functools.partial(m.render, light, view), 1)
        print(f"  {name:16s} {ms(xs)}   (maps: {1000 * build:.0f} ms once)")


def bench_samplers(size: int, ns: tuple[int, ...] = (30, 159, 1000, 2000)) -> None:
    """Building a sampler, and each decision (tell + ask) over a whole scan, at n samples.

    n <= 159 runs on the paper's path (1 degree); larger n on the same range at 0.05 degrees (3,161
    points), each point shown the image of its nearest whole degree (a decision's cost does not depend on
    what the image shows, only on its size).
    """
    m = Material("stainless-sus2b", size)
    images = {t: m.render(*InPlanePath().directions(t)) for t in range(-79, 80)}
    print(f"samplers on {size}x{size} images: build, first decision after the seed, every decision (tell + ask):")
    for n in ns:
        path = InPlanePath() if n <= 159 else InPlanePath(resolution=0.05)
        for name in sorted(STRATEGIES):
            t0 = time.perf_counter()
            sampler = make_sampler(name, path.grid, n)
            build = time.perf_counter() - t0
            seed = len(getattr(sampler, "seed", ()))
            decisions = []
            point = sampler.ask()
            while point is not None:
                image = images[round(path.t(point))]
                t0 = time.perf_counter()
                sampler.tell(point, image)
                point = sampler.ask()
                decisions.append(time.perf_counter() - t0)
            after_seed = decisions[seed] if seed < len(decisions) else float("nan")
            print(
                f"  n={n:4d} {name:8s} build {1000 * build:6.1f} ms   first after seed {1000 * after_seed:6.2f} ms"
                f"   decision {ms(decisions)}   whole scan {sum(decisions):6.2f} s"
            )


def bench_exr(size: int, repeat: int) -> None:
    image = Material("beige-fleece", size).render(*InPlanePath().directions(5.0))
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "a.exr"
        w = timed(lambda: write_exr(target, image), repeat)
        r = timed(lambda: read_exr(target), repeat)
        kib = target.stat().st_size / 1024
    print(f"OpenEXR {size}x{size} RGB float32 ZIP ({kib:.0f} KiB; write is fsynced):")
    print(f"  write {ms(w)}")
    print(f"  read  {ms(r)}")


def bench_rig(size: int, samples: int = 30) -> None:
    """Software overhead per sample of move + HDR capture (5 exposures) + merge, simulated rig at time_scale 0."""
    import asyncio

    from btfscan.rig.camera import VirtualCamera
    from btfscan.rig.kinematics import Kinematics
    from btfscan.rig.rig import Rig
    from btfscan.rig.stage import SimulatedStage

    path = InPlanePath()
    kin, stage = Kinematics(), SimulatedStage(time_scale=0)
    rig = Rig("bench", stage, VirtualCamera(Material("green-resin", size), stage, kin), kin)
    ts = [path.axis.value(k) for k in np.linspace(0, path.axis.steps, samples).astype(int)]

    async def run() -> tuple[list[float], list[float], list[float]]:
        await rig.measure(*path.directions(ts[0]))  # build the material's maps outside the timing
        moves, captures, totals = [], [], []
        for t in ts:
            t0 = time.perf_counter()
            m = await rig.measure(*path.directions(t))
            totals.append(time.perf_counter() - t0)
            moves.append(m.move_s)
            captures.append(m.capture_s)
        return moves, captures, totals

    moves, captures, totals = asyncio.run(run())
    print(f"simulated rig at time_scale 0, {size}x{size}, {samples} samples (render + 5 exposures + merge):")
    print(f"  move          {ms(moves)}")
    print(f"  capture+merge {ms(captures)}")
    print(f"  per sample    {ms(totals)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--repeat", type=int, default=20)
    a = p.parse_args()
    with recorded("run"):
        bench_simulator(a.size, a.repeat)
        bench_samplers(a.size)
        bench_exr(a.size, a.repeat)
        bench_rig(a.size)


if __name__ == "__main__":
    main()
