"""The whole BTF as a dataset folder: a hemisphere scan's samples in, every plan pair out.

`measured_of(dataset)` reads the samples the manifest lists (nothing else in the folder) as plan positions and
one image array; `reconstruct_dataset` writes the dense folder: every pair of the plan in its order, the same
format, the manifest's `reconstruction` naming the method (and, for `auto`, the one it chose and each
candidate's cross-validated estimate), the prior's version if one was used, and which pairs were measured;
each sample says whether it was measured. The output folder must be new or empty: nothing is overwritten.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from btfscan.dataset import Dataset, DatasetError, Sample, load_dataset, save_manifest
from btfscan.exr import write_exr
from btfscan.hemisphere import HemispherePlan
from btfscan.reconstruction.base import Reconstruction, Stack
from btfscan.reconstruction.methods import Auto, reconstruct
from btfscan.reconstruction.prior import PriorFit


@dataclass(frozen=True)
class Written:
    pairs: int
    measured: int
    method: str  # the reconstructor that made the unmeasured pairs (auto's choice, not "auto")


def measured_of(dataset: Dataset) -> tuple[HemispherePlan, list[int], Stack]:
    """The plan, the measured plan positions and their images (n, h, w, 3) of a hemisphere dataset."""
    plan = dataset.path
    if not isinstance(plan, HemispherePlan):
        raise DatasetError(f"{dataset.root}: not a hemisphere scan (its manifest has no hemisphere plan)")
    positions: list[int] = []
    seen: dict[int, int] = {}
    for i, s in enumerate(dataset.samples):
        try:
            k = int(plan.t_of(s.light, s.view))
        except ValueError as e:
            raise DatasetError(f"{dataset.root}: sample {i} ({s.image}): {e}") from e
        if k in seen:
            raise DatasetError(f"{dataset.root}: samples {seen[k]} and {i} are the same pair of the plan")
        seen[k] = i
        positions.append(k)
    first = dataset.image(0)
    images = np.empty((len(positions), *first.shape), dtype=np.float32)
    for i in range(len(positions)):
        image = first if i == 0 else dataset.image(i)
        if image.shape != first.shape:
            raise DatasetError(f"{dataset.root}: images differ in size: {first.shape} and {image.shape} (sample {i})")
        images[i] = image
    return plan, positions, images


def describe(rec: Reconstruction) -> dict[str, Any]:
    """What the manifest records of a reconstruction."""
    chosen = rec.chosen if isinstance(rec, Auto) else rec
    out: dict[str, Any] = {"method": rec.method, "made_by": chosen.method, "measured": list(rec.measured)}
    if isinstance(rec, Auto):
        out["estimates"] = rec.estimates
        if rec.skipped:
            out["skipped"] = rec.skipped  # the candidates that cannot reconstruct this plan, and why
    if isinstance(chosen, PriorFit):
        out["prior"] = chosen.prior.version
        out["alpha"] = chosen.alpha
    return out


def reconstruct_dataset(
    source: Path, out: Path, method: str, progress: Callable[[Iterable[int]], Iterable[int]] = iter
) -> Written:
    """Every plan pair of the scan in `source`, by `method`, as a dense dataset folder `out`."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out}: exists and is not an empty folder; nothing was written")
    if out.resolve() == source.resolve():
        raise DatasetError(f"{out}: is the source folder")
    dataset = load_dataset(source)
    plan, positions, images = measured_of(dataset)
    rec = reconstruct(method, plan, positions, images)
    dense = rec.dense()
    record = describe(rec)
    measured = set(positions)
    samples = []
    for k in progress(range(len(plan.pairs))):
        light, view = plan.pairs[k]
        name = f"images/{k:05d}.exr"
        write_exr(out / name, np.ascontiguousarray(dense[k]))
        samples.append(Sample(light, view, name, {"measured": k in measured}))
    extra = {key: v for key, v in dataset.extra.items() if key != "reconstruction"}
    save_manifest(Dataset(out, dataset.material, samples, plan, {**extra, "reconstruction": record}))
    return Written(len(plan.pairs), len(positions), str(record["made_by"]))
