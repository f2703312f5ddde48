"""Dataset folders: `manifest.json` plus `images/*.exr`, the format scans are exchanged and archived in.

`load_dataset` validates the manifest and that every image file exists; `Dataset.image` reads one image;
`DenseScan` holds every image of a dense in-plane dataset (what a replay camera serves and evaluations replay).
Every problem is a `DatasetError` that names the file and what is wrong with it.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from functools import reduce
from pathlib import Path
from typing import Any

from btfscan.exr import ExrError, read_exr, write_exr
from btfscan.geometry import Direction, InPlanePath, Point, exact
from btfscan.hemisphere import Excluded, HemispherePlan
from btfscan.imaging import Image, mean_luminance

FORMAT = "btf-scan"
VERSION = 1
MANIFEST = "manifest.json"


MAX_IMAGE_PIXELS = 1 << 24  # pixels in one image taken in (4096 x 4096): a 6000 x 6000 PNG is 205 KB zipped
MAX_PIXELS = 1 << 32  # in all images of one import (a dense ubo81 scan at 800 x 800 is 4.2 billion)


class DatasetError(ValueError):
    """A dataset folder that cannot be used, with the file and the problem in the message."""


def check_pixels(sizes: Iterable[tuple[str, int, int]]) -> None:
    """Each image (name, width, height, from its header) at most `MAX_IMAGE_PIXELS`, all of them at most
    `MAX_PIXELS`: checked before any is decoded (decoding is where the time and memory go)."""
    total = 0
    for name, width, height in sizes:
        if width * height > MAX_IMAGE_PIXELS:
            raise DatasetError(f"{name}: {width:,} x {height:,} px, more than {MAX_IMAGE_PIXELS:,} pixels in one image")
        total += width * height
        if total > MAX_PIXELS:
            raise DatasetError(f"{name}: the images so far hold more than {MAX_PIXELS:,} pixels in all")


@dataclass(frozen=True)
class Sample:
    light: Direction
    view: Direction
    image: str  # path relative to the dataset folder
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def angles(self) -> dict[str, float]:
        return {
            "theta_l": self.light.theta,
            "phi_l": self.light.phi,
            "theta_v": self.view.theta,
            "phi_v": self.view.phi,
        }


@dataclass
class Dataset:
    root: Path
    material: str
    samples: list[Sample]
    path: InPlanePath | HemispherePlan | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def image(self, index: int) -> Image:
        try:
            return read_exr(self.root / self.samples[index].image)
        except ExrError as e:
            raise DatasetError(f"sample {index}: {e}") from e

    def images(self) -> Iterator[Image]:
        for i in range(len(self.samples)):
            yield self.image(i)

    def in_plane_path(self) -> InPlanePath:
        """The manifest's path, or the in-plane path its samples lie on."""
        if isinstance(self.path, HemispherePlan):
            raise DatasetError(
                f"{self.root / MANIFEST}: a hemisphere scan ({len(self.samples)} samples); this needs an in-plane one"
            )
        return self.path if self.path is not None else infer_path(self.samples, self.root / MANIFEST)


def _number(obj: dict[str, Any], key: str, where: str) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise DatasetError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def _pair(obj: dict[str, Any], where: str) -> tuple[Direction, Direction]:
    """The (light, view) of a manifest entry's four angles; ValueError (DatasetError for a non-number)."""
    light = Direction(_number(obj, "theta_l", where), _number(obj, "phi_l", where) % 360.0)
    view = Direction(_number(obj, "theta_v", where), _number(obj, "phi_v", where) % 360.0)
    return light, view


def _parse_sample(obj: object, i: int, root: Path, manifest: Path) -> Sample:
    where = f"{manifest}: samples[{i}]"
    if not isinstance(obj, dict):
        raise DatasetError(f"{where} must be an object, got {type(obj).__name__}")
    try:
        light, view = _pair(obj, where)
        for key in ("phi_l", "phi_v"):
            if not 0.0 <= obj[key] <= 360.0:
                raise ValueError(f"{key} must be in [0, 360) degrees, got {obj[key]}")
    except ValueError as e:
        raise DatasetError(f"{where}: {e}") from e
    image = obj.get("image")
    if not isinstance(image, str) or not image or "\x00" in image:
        raise DatasetError(f"{where}: image must be a relative file path, got {image!r}")
    target = (root / image).resolve()
    if Path(image).is_absolute() or not target.is_relative_to(root.resolve()):
        raise DatasetError(f"{where}: image {image!r} points outside the dataset folder")
    if not target.is_file():
        raise DatasetError(f"{where}: image file {root / image} is missing")
    extra = {k: v for k, v in obj.items() if k not in ("theta_l", "phi_l", "theta_v", "phi_v", "image")}
    return Sample(light, view, image, extra)


def load_dataset(root: Path) -> Dataset:
    """Read and validate a dataset folder's manifest (images are read on demand by `Dataset.image`)."""
    manifest = root / MANIFEST
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder")
    if not manifest.is_file():
        raise DatasetError(f"{manifest}: manifest is missing")
    try:
        obj = json.loads(manifest.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{manifest}: not valid JSON ({e})") from e
    if not isinstance(obj, dict):
        raise DatasetError(f"{manifest}: must hold a JSON object")
    if obj.get("format") != FORMAT:
        raise DatasetError(f"{manifest}: format must be {FORMAT!r}, got {obj.get('format')!r}")
    if obj.get("version") != VERSION:
        raise DatasetError(f"{manifest}: version {obj.get('version')!r} is not supported (only {VERSION})")
    material = obj.get("material")
    if not isinstance(material, str):
        raise DatasetError(f"{manifest}: material must be a string, got {material!r}")
    samples_obj = obj.get("samples")
    if not isinstance(samples_obj, list) or not samples_obj:
        raise DatasetError(f"{manifest}: samples must be a non-empty list")
    samples = [_parse_sample(s, i, root, manifest) for i, s in enumerate(samples_obj)]
    path = None
    if obj.get("path") is not None:
        try:
            kind = obj["path"].get("kind") if isinstance(obj["path"], dict) else None
            path = HemispherePlan.from_json(obj["path"]) if kind == "hemisphere" else InPlanePath.from_json(obj["path"])
        except ValueError as e:
            raise DatasetError(f"{manifest}: path: {e}") from e
    if isinstance(path, HemispherePlan) and obj.get("left_out") is not None:
        path = HemispherePlan(path.lights, path.views, _left_out(obj["left_out"], path, manifest))
    extra = {k: v for k, v in obj.items() if k not in ("format", "version", "material", "samples", "path", "left_out")}
    return Dataset(root, material, samples, path, extra)


def _left_out(obj: object, plan: HemispherePlan, manifest: Path) -> tuple[Excluded, ...]:
    """The manifest's `left_out`: the plan's pairs its rig cannot reach, each with the reason."""
    if not isinstance(obj, list):
        raise DatasetError(f"{manifest}: left_out must be a list of pairs, got {type(obj).__name__}")
    product = {(light, view) for view in plan.views.directions for light in plan.lights.directions}
    out = []
    for i, e in enumerate(obj):
        where = f"{manifest}: left_out[{i}]"
        if not isinstance(e, dict):
            raise DatasetError(f"{where} must be an object, got {type(e).__name__}")
        try:
            light, view = _pair(e, where)
        except ValueError as err:
            raise DatasetError(f"{where}: {err}") from err
        if (light, view) not in product:
            raise DatasetError(f"{where}: light {light} and view {view} are not a pair of the plan")
        reason = e.get("reason")
        if not isinstance(reason, str) or not reason:
            raise DatasetError(f"{where}: reason must be a non-empty string, got {reason!r}")
        out.append(Excluded(light, view, reason))
    return tuple(out)


def write_dataset(
    root: Path,
    material: str,
    samples: Iterable[tuple[Direction, Direction, Image]],
    path: InPlanePath | HemispherePlan | None = None,
    extra: dict[str, Any] | None = None,
) -> Dataset:
    """Write images and then the manifest (last, atomically), so a half-written folder never loads."""
    root.mkdir(parents=True, exist_ok=True)
    written: list[Sample] = []
    for i, (light, view, image) in enumerate(samples):
        name = f"images/{i:05d}.exr"
        write_exr(root / name, image)
        written.append(Sample(light, view, name))
    dataset = Dataset(root, material, written, path, dict(extra or {}))
    save_manifest(dataset)
    return dataset


def manifest(dataset: Dataset) -> dict[str, Any]:
    """The manifest.json of a dataset, as an object."""
    obj: dict[str, Any] = {"format": FORMAT, "version": VERSION, "material": dataset.material}
    if dataset.path is not None:
        obj["path"] = dataset.path.to_json()
    if isinstance(dataset.path, HemispherePlan) and dataset.path.excluded:
        obj["left_out"] = [
            {
                "theta_l": e.light.theta,
                "phi_l": e.light.phi,
                "theta_v": e.view.theta,
                "phi_v": e.view.phi,
                "reason": e.reason,
            }
            for e in dataset.path.excluded
        ]
    obj.update({k: v for k, v in dataset.extra.items() if k != "left_out"})
    obj["samples"] = [{**s.angles(), "image": s.image, **s.extra} for s in dataset.samples]
    return obj


def save_manifest(dataset: Dataset) -> None:
    obj = manifest(dataset)
    tmp = dataset.root / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps(obj, indent=1) + "\n", encoding="utf-8")
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, dataset.root / MANIFEST)


def infer_path(samples: list[Sample], where: Path) -> InPlanePath:
    """The in-plane path through samples that carry no `path`: a fixed light offset on a regular grid."""
    try:
        ts = sorted({s.view.signed() for s in samples})
        offsets = {round(s.light.signed() - s.view.signed(), 6) for s in samples}
    except ValueError as e:
        raise DatasetError(f"{where}: samples are not on an in-plane path and no path is given ({e})") from e
    if len(offsets) != 1 or len(ts) < 2:
        raise DatasetError(f"{where}: samples do not share one light offset; cannot infer an in-plane path")
    steps = [exact(b) - exact(a) for a, b in itertools.pairwise(ts)]
    resolution = reduce(_fraction_gcd, steps)
    return InPlanePath(ts[0], ts[-1], float(resolution), offsets.pop())


def _fraction_gcd(a: Fraction, b: Fraction) -> Fraction:
    den = a.denominator * b.denominator
    return Fraction(math.gcd(a.numerator * b.denominator, b.numerator * a.denominator), den)


@dataclass(eq=False)  # compared by identity: evaluation caches what it derives from one (its cylinder)
class DenseScan:
    """All images of a dense in-plane scan, keyed by signed view angle t."""

    material: str
    path: InPlanePath
    images: dict[float, Image]

    @staticmethod
    def from_dataset(dataset: Dataset, progress: Callable[[Iterable[int]], Iterable[int]] = iter) -> DenseScan:
        path = dataset.in_plane_path()
        images: dict[float, Image] = {}
        for i in progress(range(len(dataset.samples))):
            s = dataset.samples[i]
            try:
                t = path.t_of(s.light, s.view)
                path.point(t)
            except ValueError as e:
                raise DatasetError(f"{dataset.root}: sample {i} ({s.image}): {e}") from e
            images[t] = dataset.image(i)
        shapes = {im.shape for im in images.values()}
        if len(shapes) != 1:
            raise DatasetError(f"{dataset.root}: images differ in size: {sorted(shapes)}")
        return DenseScan(dataset.material, path, images)

    def image_at(self, point: Point) -> Image:
        t = self.path.t(point)
        if t not in self.images:
            nearest = min(self.images, key=lambda s: abs(s - t))
            raise DatasetError(f"the dense scan has no image at t={t:g}; the nearest is t={nearest:g}")
        return self.images[t]

    def mean_luminance(self) -> dict[float, float]:
        return {t: mean_luminance(im) for t, im in sorted(self.images.items())}
