"""The `btfscan` command line: simulate dense scans, plan and evaluate strategies, render cylinders.

Each verb is a thin shell over the library; errors in the input end the command with a one-line message.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import zipfile
from collections.abc import Callable, Iterable, Sequence, Sized
from pathlib import Path
from typing import IO, TypeVar

from PIL import Image as PILImage
from tqdm import tqdm

from btfscan.cli_db import add_commands as add_db_commands
from btfscan.cli_rig import add_commands as add_rig_commands
from btfscan.cli_server import add_commands as add_server_commands
from btfscan.cli_worker import add_commands as add_worker_commands
from btfscan.client import ClientError
from btfscan.dataset import MANIFEST, Dataset, DatasetError, load_dataset
from btfscan.evaluation.benchmark import PATH as BENCH_PATH
from btfscan.evaluation.benchmark import (
    run_benchmark,
    run_hemisphere_benchmark,
    write_hemisphere_report,
    write_report,
)
from btfscan.evaluation.cylinder import DEFAULT_WIDTH, render_cylinder
from btfscan.evaluation.experiment import DenseScan, plan
from btfscan.evaluation.metrics import flip_available
from btfscan.evaluation.paper import run_experiment
from btfscan.evaluation.report import evaluate
from btfscan.evaluation.sphere import (
    DenseHemisphere,
    budgets,
    evaluate_hemisphere,
    hemisphere_table,
    parse_light,
    render_sphere,
)
from btfscan.exr import write_exr
from btfscan.geometry import InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance, to_srgb8, white_point
from btfscan.materials import check_material, material_names
from btfscan.rig.calibrate import CalibrationError
from btfscan.rig.errors import RigError
from btfscan.rig.rectify import CalibrationMismatch, RegistrationFailed
from btfscan.sampling import DEFAULT, STRATEGIES
from btfscan.simulation import simulate_scan
from btfscan.store.db import PlaceholderSecret, SchemaOutdated
from btfscan.ubo import UboError, export_ubo, import_ubo, zip_entries

T = TypeVar("T")


def _bar(desc: str) -> Callable[[Iterable[T]], Iterable[T]]:
    """A progress bar on stderr (shown on a terminal only) over a finite iterable.

    Items with a length are iterated as they come (the benchmarks' results arrive one material at a time);
    anything else is listed first, so that tqdm knows the total.
    """

    def wrap(items: Iterable[T]) -> Iterable[T]:
        sized = items if isinstance(items, Sized) else list(items)
        bar: Iterable[T] = tqdm(sized, desc=desc, leave=False, file=sys.stderr, mininterval=0.5, disable=None)
        return bar

    return wrap


def _whole_numbers(text: str) -> list[int]:
    """'30', '10,20,30', '5:60' (inclusive) or '5:60:5'; ValueError for anything else."""
    if ":" not in text:
        return [int(p) for p in text.split(",")]
    parts = [int(p) for p in text.split(":")]
    if len(parts) not in (2, 3):
        raise ValueError(text)
    return list(range(parts[0], parts[1] + 1, parts[2] if len(parts) == 3 else 1))


def parse_ns(text: str) -> list[int]:
    """'30', '10,20,30', '5:60' (inclusive) or '5:60:5'."""
    try:
        ns = _whole_numbers(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--n {text!r}: expected N, N,M,... or A:B[:STEP]") from None
    if not ns or min(ns) < 1:
        raise argparse.ArgumentTypeError(f"--n {text!r}: sample counts must be at least 1")
    return ns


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


def _path_args(p: argparse.ArgumentParser) -> None:
    d = InPlanePath()
    p.add_argument("--start", type=float, default=d.start, help="first view angle t (deg)")
    p.add_argument("--stop", type=float, default=d.stop, help="last view angle t (deg)")
    p.add_argument("--resolution", type=float, default=d.resolution, help="grid step (deg)")
    p.add_argument("--light-offset", type=float, default=d.light_offset, help="light angle minus view angle")


def cmd_simulate(a: argparse.Namespace) -> None:
    path: InPlanePath | HemispherePlan
    if a.plan or a.lights or a.views:
        lights = a.lights or a.plan or a.views
        path = HemispherePlan.of(lights, a.views or a.plan or lights)
    else:
        path = InPlanePath(a.start, a.stop, a.resolution, a.light_offset)
    simulate_scan(a.material, a.out_dir, a.size, a.seed, path, _bar(f"simulate {a.material}"))
    print(f"wrote {path.axis.steps + 1} images of {a.material} to {a.out_dir}")


def _dense(dataset: Path) -> DenseScan:
    ds = load_dataset(dataset)
    return DenseScan.from_dataset(ds, _bar(f"load {dataset.name}"))


def _scan(dataset: Path) -> DenseScan | DenseHemisphere:
    """The dense scan in the dataset folder: a hemisphere one if its manifest holds a hemisphere plan."""
    ds = load_dataset(dataset)
    if isinstance(ds.path, HemispherePlan):
        return DenseHemisphere.from_dataset(ds, _bar(f"load {dataset.name}"))
    return DenseScan.from_dataset(ds, _bar(f"load {dataset.name}"))


def cmd_plan(a: argparse.Namespace) -> None:
    scan = _scan(a.dataset)
    if isinstance(scan, DenseHemisphere):
        pairs = [scan.plan.pairs[k] for k in scan.replay(a.strategy, a.n)]
        ts: list[float | None] = [None] * len(pairs)
    else:
        angles = plan(scan, a.strategy, a.n)
        pairs = [scan.path.directions(t) for t in angles]
        ts = list(angles)
    if a.json:
        samples = [{"theta_l": lt.theta, "phi_l": lt.phi, "theta_v": v.theta, "phi_v": v.phi} for lt, v in pairs]
        print(json.dumps({"strategy": a.strategy, "samples": samples}, indent=1))
        return
    columns = "t, theta_l, phi_l, theta_v, phi_v" if isinstance(scan, DenseScan) else "theta_l, phi_l, theta_v, phi_v"
    print(f"{a.strategy}, n = {len(pairs)}: order, {columns}")
    for i, (t, (lt, v)) in enumerate(zip(ts, pairs, strict=True), 1):
        where = "" if t is None else f" {t:+8g}"
        print(f"{i:4d}{where} {lt.theta:8g} {lt.phi:6g} {v.theta:8g} {v.phi:6g}")


def cmd_evaluate(a: argparse.Namespace) -> None:
    out = a.out or Path("out") / "evaluate" / a.dataset.name
    dense = _scan(a.dataset)
    if isinstance(dense, DenseHemisphere):
        ns = a.n or budgets(dense.plan)
        if max(ns) > len(dense.plan.pairs):
            raise ValueError(f"--n: at most the plan's {len(dense.plan.pairs)} pairs")
        data = evaluate_hemisphere(dense, a.strategies, ns, not a.no_unsampled, _bar("evaluate"))
        out.mkdir(parents=True, exist_ok=True)
        (out / "scores.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        table = hemisphere_table(data)
        (out / "table.md").write_text(table + "\n", encoding="utf-8")
        print(table)
        print(f"\nwrote scores.json and table.md to {out}")
        return
    with_flip = not a.no_flip and flip_available()
    result = evaluate(dense, a.strategies, a.n or parse_ns("5:60"), out, with_flip, a.placement_n, _bar("evaluate"))
    print(result.table())
    print(f"\nwrote scores.json, table.md, ssim.png/.html, placement.png/.html to {out}")
    if not with_flip and not a.no_flip:
        print("(FLIP not installed: pip install flip-evaluator for the second opinion)")


def cmd_cylinder(a: argparse.Namespace) -> None:
    kind = a.out.suffix.lower()
    if kind not in (".png", ".exr"):
        raise ValueError(f"{a.out}: the output must end in .png or .exr")
    dense = _dense(a.dataset)
    if a.strategy:
        ts = plan(dense, a.strategy, a.n)
        cylinder = render_cylinder(dense.path, {t: dense.images[t] for t in ts}, a.width)
    else:
        ts, cylinder = sorted(dense.images), dense.reference(a.width)
    if kind == ".exr":
        write_exr(a.out, cylinder)
    else:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        white = white_point(luminance(dense.reference(a.width)))
        PILImage.fromarray(to_srgb8(cylinder, white)).save(a.out)
    print(f"wrote the cylinder from {len(ts)} samples to {a.out}")


def _light_arg(text: str) -> tuple[float, float]:
    try:
        return parse_light(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def cmd_render(a: argparse.Namespace) -> None:
    kind = a.out.suffix.lower()
    if kind not in (".png", ".exr"):
        raise ValueError(f"{a.out}: the output must end in .png or .exr")
    scan = _scan(a.dataset)
    if not isinstance(scan, DenseHemisphere):
        raise ValueError(f"{a.dataset}: an in-plane scan; `btfscan cylinder` renders those")
    dense = render_sphere(scan.interpolator(), a.light, a.size)
    chosen = list(range(len(scan.plan.pairs)))
    image = dense
    if a.strategy:
        chosen = scan.replay(a.strategy, a.n or budgets(scan.plan, (0.05,))[0])
        image = render_sphere(scan.interpolator(chosen), a.light, a.size)
    if kind == ".exr":
        write_exr(a.out, image)
    else:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        y = luminance(dense)  # the white of the dense render, so a strategy's render is comparable
        PILImage.fromarray(to_srgb8(image, white_point(y[y > 0]) if (y > 0).any() else 1.0)).save(a.out)
    print(f"wrote the sphere lit from {a.light[0]:g},{a.light[1]:g} from {len(chosen)} samples to {a.out}")


def parse_seeds(text: str) -> list[int]:
    """'1000:1199' (inclusive) or '3,17,40': seeds of the random family."""
    try:
        seeds = _whole_numbers(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: expected A:B or S,T,...") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: seeds are whole numbers from 0")
    return seeds


def cmd_benchmark(a: argparse.Namespace) -> None:
    materials = a.materials or [f"random:{s}" for s in a.seeds]
    hemisphere = HemispherePlan.of(a.plan) if a.plan else None
    if hemisphere is not None:
        ns = a.n or budgets(hemisphere)
        if min(ns) < 3 or max(ns) > len(hemisphere.pairs):
            raise ValueError(f"--n: sample counts must be in 3..{len(hemisphere.pairs)} on {a.plan} x {a.plan}")
    else:
        a.n = a.n or parse_ns("10,20,30")
        if min(a.n) < 2 or max(a.n) > BENCH_PATH.grid.size:
            raise ValueError(f"--n: sample counts must be in 2..{BENCH_PATH.grid.size}")
    if a.size < 8:
        raise ValueError("--size: images must be at least 8 pixels")
    if a.jobs < 1:
        raise ValueError("--jobs: at least one process")
    if hemisphere is not None:
        found = run_hemisphere_benchmark(materials, a.plan, ns, a.size, a.jobs, _bar("materials"))
        print(write_hemisphere_report(a.out, found, a.plan, len(hemisphere.pairs)), end="")
        print(f"table and results.json in {a.out}/")
        return
    cache = None if a.no_cache else (a.cache or a.out / "dense")
    results = run_benchmark(materials, a.n, a.size, a.jobs, cache, a.width, _bar("materials"))
    print(write_report(a.out, results), end="")
    print(f"table, results.json and figures in {a.out}/")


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
            dataset = import_ubo(zip_entries(archive), a.out_dir, a.material or a.zip.stem, a.zip.name, _bar("import"))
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


def cmd_experiment(a: argparse.Namespace) -> None:
    run_experiment(a.out, a.size, a.n, a.materials, not a.no_flip and flip_available(), _bar, a.datasets)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="btfscan", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="dense scan of a simulated material along the path, as a dataset")
    s.add_argument("material", type=material_arg, help=f"{', '.join(material_names())}, or random:SEED")
    s.add_argument("out_dir", type=Path)
    s.add_argument("--size", type=int, default=512, help="image size in pixels (default 512)")
    s.add_argument("--seed", type=int, default=0)
    _path_args(s)
    sets = "ubo81 or rings:THETA_STEP,THETA_MAX"
    s.add_argument("--plan", help=f"a hemisphere scan instead of the path: every pair of the set ({sets})")
    s.add_argument("--lights", help="the hemisphere plan's light directions (default: --plan's set)")
    s.add_argument("--views", help="the hemisphere plan's view directions (default: --plan's set)")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("plan", help="the samples a strategy chooses on a dense dataset, in order")
    s.add_argument("dataset", type=Path)
    s.add_argument("--strategy", type=str, choices=sorted(STRATEGIES), default=DEFAULT)
    s.add_argument("-n", type=int, required=True)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_plan)

    s = sub.add_parser("evaluate", help="SSIM (and FLIP) against n per strategy, with plots")
    s.add_argument("dataset", type=Path)
    s.add_argument("--strategies", type=parse_strategies, default=sorted(STRATEGIES))
    s.add_argument("--n", type=parse_ns, help="sample counts (default 5:60; on a hemisphere scan 2, 5, 10 %%)")
    s.add_argument("--out", type=Path, help="output folder (default out/evaluate/DATASET)")
    s.add_argument("--placement-n", type=int, default=30, help="n of the sample-placement plot")
    s.add_argument("--no-flip", action="store_true", help="skip the FLIP second opinion")
    s.add_argument("--no-unsampled", action="store_true", help="hemisphere: skip the unsampled images' error")
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("render", help="the sphere of a hemisphere scan, lit from one direction")
    s.add_argument("dataset", type=Path)
    s.add_argument("out", type=Path, help="OUT.png (tone-mapped) or OUT.exr (linear)")
    s.add_argument("--light", type=_light_arg, default=(45.0, 0.0), help="THETA,PHI from the view (default 45,0)")
    s.add_argument("--strategy", choices=sorted(STRATEGIES), help="from this strategy's samples, not all")
    s.add_argument("-n", type=int, help="samples of --strategy (default 5 %% of the plan)")
    s.add_argument("--size", type=int, help="pixels across (default: the images' size)")
    s.set_defaults(func=cmd_render)

    s = sub.add_parser("cylinder", help="the cylinder image from all or a strategy's samples")
    s.add_argument("dataset", type=Path)
    s.add_argument("out", type=Path, help="OUT.png (tone-mapped) or OUT.exr (linear)")
    s.add_argument("--strategy", choices=sorted(STRATEGIES))
    s.add_argument("-n", type=int, default=30)
    s.add_argument("--width", type=int, default=DEFAULT_WIDTH)
    s.set_defaults(func=cmd_cylinder)

    s = sub.add_parser(
        "benchmark-strategies", help="uniform, paper and adaptive against a greedy oracle on many materials"
    )
    s.add_argument("--seeds", type=parse_seeds, default=parse_seeds("1000:1199"), help="random:SEED materials")
    s.add_argument("--materials", type=material_list, help="instead of --seeds")
    s.add_argument("--n", type=parse_ns, help="sample counts (default 10,20,30; with --plan 2, 5 and 10 %% of it)")
    s.add_argument("--plan", help="hemisphere scans of this direction set (ubo81, rings:S,M), scored on the sphere")
    s.add_argument("--size", type=int, default=64, help="image size in pixels (default 64)")
    s.add_argument("--width", type=int, default=DEFAULT_WIDTH, help="cylinder columns")
    s.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes (default: one per core)")
    s.add_argument("--out", type=Path, default=Path("out/benchmark"))
    s.add_argument("--cache", type=Path, help="dense scans kept here (default OUT/dense)")
    s.add_argument("--no-cache", action="store_true", help="render every dense scan afresh, keep none")
    s.set_defaults(func=cmd_benchmark)

    s = sub.add_parser("import-ubo", help="a Bonn BTF database zip (UBO2003, ATRIUM) as a dense hemisphere dataset")
    s.add_argument("zip", type=Path)
    s.add_argument("out_dir", type=Path)
    s.add_argument("--material", help="the material's name (default: the zip's name)")
    s.set_defaults(func=cmd_import_ubo)

    s = sub.add_parser("export", help="a dataset folder as a zip: the Bonn database layout or the dataset format")
    s.add_argument("dataset", type=Path)
    s.add_argument("out", type=Path, help="OUT.zip")
    s.add_argument("--format", choices=["ubo2003", "dataset"], default="ubo2003")
    s.add_argument("--images", choices=["exr", "jpeg"], default="exr", help="ubo2003: linear EXR or 8-bit sRGB JPEG")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("experiment", help="the paper's experiment on the four simulated materials")
    s.add_argument("--out", type=Path, default=Path("out/experiment"))
    s.add_argument("--datasets", type=Path, help="keep the dense scans as dataset folders here (and reuse them)")
    s.add_argument("--size", type=int, default=512)
    s.add_argument("--n", type=parse_ns, default=parse_ns("5:60"))
    s.add_argument("--materials", type=material_list, default=material_names())
    s.add_argument("--no-flip", action="store_true")
    s.set_defaults(func=cmd_experiment)
    add_rig_commands(sub)
    add_db_commands(sub)
    add_worker_commands(sub)
    add_server_commands(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (DatasetError, ValueError) as e:
        print(f"btfscan: error: {e}", file=sys.stderr)
        return 2
    except (
        SchemaOutdated,
        PlaceholderSecret,
        ClientError,
        CalibrationError,
        CalibrationMismatch,
        RegistrationFailed,
    ) as e:
        print(f"btfscan: error: {e}", file=sys.stderr)
        return 2
    except RigError as e:
        print(f"btfscan: rig error: {e}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
