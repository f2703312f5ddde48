"""Benchmarks of hemisphere scans: the 4-D samplers' decisions and memory, and travel-aware order.

Prints numbers (kept in bench/results/hemisphere.txt; the docs: results/benchmarks.md); nothing is asserted.

.venv/bin/python bench/hemisphere.py [--material random:1000] [--size 64] [--batch 16]
"""

from __future__ import annotations

import argparse
import statistics
import time
import tracemalloc

import numpy as np

from btfscan.hemisphere import HemispherePlan
from btfscan.materials import Material
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.stage import default_axes
from btfscan.rig.travel import path_time, poses_of, travel_order
from btfscan.sampling import sampler_for
from record import recorded  # bench/record.py: the script's own folder is on sys.path


def bench_decisions(material: Material, n: int) -> None:
    plan = HemispherePlan.of("ubo81")
    print(f"4-D samplers on ubo81 x ubo81 ({len(plan.pairs)} pairs), n = {n}, {material.shape[0]} px images:")
    images: dict[int, np.ndarray] = {}
    for strategy in ("uniform", "paper", "adaptive"):
        sampler = sampler_for(strategy, plan, n)
        asks: list[float] = []
        while True:  # timed: ask only (the render is the camera's time)
            t0 = time.perf_counter()
            point = sampler.ask()
            asks.append(time.perf_counter() - t0)
            if point is None:
                break
            image = images.setdefault(point[0], material.render(*plan.pairs[point[0]]))
            sampler.tell(point, image)
        tracemalloc.start()  # again, for what the sampler keeps (the images are made before)
        sampler = sampler_for(strategy, plan, n)
        while (point := sampler.ask()) is not None:
            sampler.tell(point, images[point[0]])
        kept, _ = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        whole = n * next(iter(images.values())).nbytes / 2**20
        print(
            f"  {strategy:8s} decision median {1000 * statistics.median(asks):6.2f} ms   max {1000 * max(asks):7.2f} ms"
            f"   memory kept {kept / 2**20:5.2f} MiB (the {n} images: {whole:.0f} MiB)"
        )


def bench_batches(material: Material, batch: int) -> None:
    """The worker's decision: a batch of `batch` asked at once (adaptive weighs each split by the prior)."""
    plan = HemispherePlan.of("ubo81")
    print(f"adaptive batches of {batch} on ubo81 x ubo81 ({len(plan.pairs)} pairs), {material.shape[0]} px images:")
    images: dict[int, np.ndarray] = {}
    for share in (0.02, 0.05, 0.10):
        n = round(share * len(plan.pairs))
        sampler = sampler_for("adaptive", plan, n)
        spent: list[float] = []
        while True:
            t0 = time.perf_counter()
            points = sampler.ask_batch(batch)  # type: ignore[attr-defined]
            spent.append(time.perf_counter() - t0)
            if not points:
                break
            for point in points:
                sampler.tell(point, images.setdefault(point[0], material.render(*plan.pairs[point[0]])))
        print(
            f"  n = {n:4d} ({share:.0%}): per batch mean {1000 * statistics.mean(spent):6.1f} ms"
            f"   max {1000 * max(spent):6.1f} ms   ({len(spent) - 1} batches)"
        )


def bench_travel(material: Material, share: float, batch: int) -> None:
    kinematics, config = Kinematics(), default_axes()
    plan = HemispherePlan.of("ubo81").on_rig(kinematics)
    t0 = time.perf_counter()
    poses = poses_of(kinematics, plan.pairs)
    spent = time.perf_counter() - t0
    print(f"travel on the paper's rig (ubo81, {len(plan.pairs)} reachable pairs; their poses in {spent:.1f} s):")
    n = round(share * len(plan.pairs))
    sampler = sampler_for("adaptive", plan, n)
    asked: list[int] = []
    batched: list[int] = []
    here = Axes()
    while batch_points := sampler.ask_batch(batch):  # type: ignore[attr-defined]
        ks = [p[0] for p in batch_points]
        order = travel_order(config, poses[ks], here)
        for i in order:
            sampler.tell((ks[i],), material.render(*plan.pairs[ks[i]]))
            batched.append(ks[i])
        here = Axes(*poses[batched[-1]])
        asked += ks
    whole = travel_order(config, poses[batched])
    minutes = [path_time(config, poses, asked), path_time(config, poses, batched)]
    minutes.append(path_time(config, poses[batched], whole))
    print(
        f"  {share:.0%} adaptive scan ({n} samples, batches of {batch}): acquisition order {minutes[0] / 60:6.1f} min,"
        f" each batch optimised {minutes[1] / 60:6.1f} min (the whole set optimised at once {minutes[2] / 60:6.1f} min)"
    )
    t0 = time.perf_counter()
    dense = travel_order(config, poses, max_passes=3)
    spent = time.perf_counter() - t0
    hours = [path_time(config, poses, range(len(plan.pairs))) / 3600, path_time(config, poses, dense) / 3600]
    print(
        f"  dense scan ({len(plan.pairs)}): plan order {hours[0]:5.2f} h, optimised {hours[1]:5.2f} h"
        f" (ordering took {spent:.0f} s)"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--material", default="random:1000")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--batch", type=int, default=16)
    a = p.parse_args()
    material = Material(a.material, a.size)
    with recorded("hemisphere"):
        bench_decisions(material, 656)
        bench_batches(material, a.batch)
        bench_travel(material, 0.05, a.batch)


if __name__ == "__main__":
    main()
