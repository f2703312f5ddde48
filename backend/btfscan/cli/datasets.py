"""The verbs on dataset folders that make or move them: `simulate`, `import-ubo` and `export`."""

from __future__ import annotations

import argparse
import shutil
import zipfile
from pathlib import Path
from typing import IO, Any

from btfscan.cli.args import bar, material_arg, path_args
from btfscan.dataset import MANIFEST, Dataset, load_dataset
from btfscan.geometry import InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.materials import material_names
from btfscan.rig.kinematics import Kinematics
from btfscan.simulation import simulate_scan
from btfscan.ubo import IMAGE_KINDS, UboError, export_ubo, import_ubo, zip_entries


def cmd_simulate(a: argparse.Namespace) -> None:
    path: InPlanePath | HemispherePlan
    if a.plan or a.lights or a.views:
        lights = a.lights or a.plan or a.views
        path = HemispherePlan.of(lights, a.views or a.plan or lights)
        if a.on_rig:
            path = path.on_rig(Kinematics())
    else:
        path = InPlanePath(a.start, a.stop, a.resolution, a.light_offset)
    simulate_scan(a.material, a.out_dir, a.size, a.seed, path, bar(f"simulate {a.material}"))
    left = (
        f" ({len(path.excluded)} pairs the rig cannot reach left out)"
        if isinstance(path, HemispherePlan) and path.excluded
        else ""
    )
    print(f"wrote {path.axis.steps + 1} images of {a.material} to {a.out_dir}{left}")


def cmd_import_ubo(a: argparse.Namespace) -> None:
    if a.out_dir.exists() and any(a.out_dir.iterdir()):
        raise ValueError(f"{a.out_dir} exists and is not empty; name a new folder")
    try:
        archive = zipfile.ZipFile(a.zip)
    except (OSError, zipfile.BadZipFile) as e:
        raise ValueError(f"{a.zip}: not a zip archive ({e})") from None
    made = not a.out_dir.exists()
    try:
        with archive:
            dataset = import_ubo(zip_entries(archive), a.out_dir, a.material or a.zip.stem, a.zip.name, bar("import"))
    except (UboError, zipfile.BadZipFile, OSError) as e:
        if made:
            shutil.rmtree(a.out_dir, ignore_errors=True)  # ours, half written: nothing of the user's is lost
        raise ValueError(f"{a.zip}: {e}") from None
    plan = dataset.path
    assert isinstance(plan, HemispherePlan)
    print(
        f"wrote {len(dataset.samples)} images ({len(plan.lights.directions)} lights x {len(plan.views.directions)} "
        f"views) of {dataset.material} to {a.out_dir}: {dataset.extra['source']['images']}"
    )


def cmd_export(a: argparse.Namespace) -> None:
    dataset = load_dataset(a.dataset)
    tmp = a.out.with_name(f".{a.out.name}.tmp")
    try:
        with open(tmp, "wb") as out:
            if a.format == "ubo2003":
                count = export_ubo(dataset, out, a.images, folder=a.dataset.name)
            else:
                count = _zip_folder(dataset, out)
        tmp.replace(a.out)  # complete or not at all
    finally:
        tmp.unlink(missing_ok=True)
    print(f"wrote {count} images of {dataset.material} to {a.out} ({a.format})")


def _zip_folder(dataset: Dataset, out: IO[bytes]) -> int:
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        z.write(dataset.root / MANIFEST, f"{dataset.root.name}/{MANIFEST}")
        for s in dataset.samples:
            z.write(dataset.root / s.image, f"{dataset.root.name}/{s.image}")
    return len(dataset.samples)


def add_simulate(sub: Any) -> None:
    """`btfscan simulate`"""
    s = sub.add_parser("simulate", help="dense scan of a simulated material along the path, as a dataset")
    s.add_argument("material", type=material_arg, help=f"{', '.join(material_names())}, or random:SEED")
    s.add_argument("out_dir", type=Path, help="the dataset folder to write")
    s.add_argument("--size", type=int, default=512, help="image size in pixels (default 512)")
    s.add_argument("--seed", type=int, default=0, help="the camera noise's seed (default 0)")
    path_args(s)
    sets = "ubo81 or rings:THETA_STEP,THETA_MAX"
    s.add_argument("--plan", help=f"a hemisphere scan instead of the path: every pair of the set ({sets})")
    s.add_argument("--lights", help="the hemisphere plan's light directions (default: --plan's set)")
    s.add_argument("--views", help="the hemisphere plan's view directions (default: --plan's set)")
    s.add_argument(
        "--on-rig",
        action="store_true",
        help="hemisphere: only the pairs the paper's rig reaches (the manifest's left_out names the others, and why)",
    )
    s.set_defaults(func=cmd_simulate)


def add_import_ubo(sub: Any) -> None:
    """`btfscan import-ubo`"""
    s = sub.add_parser("import-ubo", help="a Bonn BTF database zip (UBO2003, ATRIUM) as a dense hemisphere dataset")
    s.add_argument("zip", type=Path, help="the database's zip (images named by their angles)")
    s.add_argument("out_dir", type=Path, help="the dataset folder to write")
    s.add_argument("--material", help="the material's name (default: the zip's name)")
    s.set_defaults(func=cmd_import_ubo)


def add_export(sub: Any) -> None:
    """`btfscan export`"""
    s = sub.add_parser("export", help="a dataset folder as a zip: the Bonn database layout or the dataset format")
    s.add_argument("dataset", type=Path, help="the dataset folder")
    s.add_argument("out", type=Path, help="OUT.zip")
    s.add_argument(
        "--format",
        choices=["ubo2003", "dataset"],
        default="ubo2003",
        help="ubo2003: the Bonn layout (default); dataset: the folder as it is",
    )
    s.add_argument(
        "--images",
        choices=IMAGE_KINDS,
        default="exr",
        help="ubo2003: linear EXR (32-bit floats), half (16-bit floats: half the size) or 8-bit sRGB JPEG",
    )
    s.set_defaults(func=cmd_export)
