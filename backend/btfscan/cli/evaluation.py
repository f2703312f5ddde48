"""The verbs that replay strategies on dense scans and score them: `plan`, `evaluate`, `render`, `cylinder`,
`benchmark-strategies` and `experiment`.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from PIL import Image as PILImage

from btfscan.cli.args import bar, light_arg, material_list, parse_ns, parse_seeds, parse_strategies
from btfscan.dataset import DenseScan, load_dataset
from btfscan.evaluation.benchmark import (
    HEMISPHERE_METHODS,
    run_benchmark,
    run_hemisphere_benchmark,
    write_hemisphere_report,
    write_report,
)
from btfscan.evaluation.benchmark import PATH as BENCH_PATH
from btfscan.evaluation.cylinder import DEFAULT_WIDTH, render_cylinder
from btfscan.evaluation.experiment import plan, reference
from btfscan.evaluation.metrics import flip_available
from btfscan.evaluation.paper import run_experiment
from btfscan.evaluation.report import evaluate
from btfscan.evaluation.sphere import (
    DenseHemisphere,
    budgets,
    evaluate_hemisphere,
    hemisphere_table,
    render_from,
    render_sphere,
)
from btfscan.exr import write_exr
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance, to_srgb8, white_point
from btfscan.materials import material_names
from btfscan.reconstruction.methods import DEFAULT as DEFAULT_METHOD
from btfscan.reconstruction.methods import METHODS
from btfscan.reconstruction.prior import PriorError, shipped
from btfscan.sampling import DEFAULT, STRATEGIES


def _dense(dataset: Path) -> DenseScan:
    ds = load_dataset(dataset)
    return DenseScan.from_dataset(ds, bar(f"load {dataset.name}"))


def _scan(dataset: Path) -> DenseScan | DenseHemisphere:
    """The dense scan in the dataset folder: a hemisphere one if its manifest holds a hemisphere plan."""
    ds = load_dataset(dataset)
    if isinstance(ds.path, HemispherePlan):
        return DenseHemisphere.from_dataset(ds, bar(f"load {dataset.name}"))
    return DenseScan.from_dataset(ds, bar(f"load {dataset.name}"))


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
        data = evaluate_hemisphere(dense, a.strategies, ns, not a.no_unsampled, bar("evaluate"), a.method)
        out.mkdir(parents=True, exist_ok=True)
        (out / "scores.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        table = hemisphere_table(data)
        (out / "table.md").write_text(table + "\n", encoding="utf-8")
        print(table)
        print(f"\nwrote scores.json and table.md to {out}")
        return
    with_flip = not a.no_flip and flip_available()
    result = evaluate(dense, a.strategies, a.n or parse_ns("5:60"), out, with_flip, a.placement_n, bar("evaluate"))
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
        ts, cylinder = sorted(dense.images), reference(dense, a.width)
    if kind == ".exr":
        write_exr(a.out, cylinder)
    else:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        white = white_point(luminance(reference(dense, a.width)))
        PILImage.fromarray(to_srgb8(cylinder, white)).save(a.out)
    print(f"wrote the cylinder from {len(ts)} samples to {a.out}")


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
        image = render_from(scan.reconstruction(chosen, a.method), a.light, a.size)
    if kind == ".exr":
        write_exr(a.out, image)
    else:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        y = luminance(dense)  # the white of the dense render, so a strategy's render is comparable
        PILImage.fromarray(to_srgb8(image, white_point(y[y > 0]) if (y > 0).any() else 1.0)).save(a.out)
    print(f"wrote the sphere lit from {a.light[0]:g},{a.light[1]:g} from {len(chosen)} samples to {a.out}")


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
        methods = a.methods or applicable(hemisphere)
        kept = a.kept or a.out / "materials.jsonl"
        found = run_hemisphere_benchmark(materials, a.plan, ns, a.size, a.jobs, bar("materials"), methods, kept)
        print(write_hemisphere_report(a.out, found, a.plan, len(hemisphere.pairs)), end="")
        print(f"table and results.json in {a.out}/")
        return
    cache = None if a.no_cache else (a.cache or a.out / "dense")
    results = run_benchmark(materials, a.n, a.size, a.jobs, cache, a.width, bar("materials"))
    print(write_report(a.out, results), end="")
    print(f"table, results.json and figures in {a.out}/")


def cmd_experiment(a: argparse.Namespace) -> None:
    run_experiment(a.out, a.size, a.n, a.materials, not a.no_flip and flip_available(), bar, a.datasets)


METHOD_HELP = f"hemisphere: the reconstructor ({', '.join(METHODS)}; default {DEFAULT_METHOD})"


def parse_methods(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [n for n in names if n not in METHODS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown reconstructor {unknown[0] if unknown else text!r}; known: {', '.join(METHODS)}"
        )
    return list(dict.fromkeys(names))


def applicable(plan: HemispherePlan) -> list[str]:
    """The benchmark's reconstructors that can reconstruct `plan` (the prior's only if it covers its pairs)."""
    try:
        shipped().rows_for(plan)
    except PriorError:
        return ["interpolation"]
    return list(HEMISPHERE_METHODS)


def add_plan(sub: Any) -> None:
    """`btfscan plan`"""
    s = sub.add_parser("plan", help="the samples a strategy chooses on a dense dataset, in order")
    s.add_argument("dataset", type=Path, help="a dense dataset folder")
    s.add_argument("--strategy", type=str, choices=sorted(STRATEGIES), default=DEFAULT, help=f"default {DEFAULT}")
    s.add_argument("-n", type=int, required=True, help="how many samples")
    s.add_argument("--json", action="store_true", help="print them as JSON")
    s.set_defaults(func=cmd_plan)


def add_evaluate(sub: Any) -> None:
    """`btfscan evaluate`"""
    s = sub.add_parser("evaluate", help="SSIM (and FLIP) against n per strategy, with plots")
    s.add_argument("dataset", type=Path, help="a dense dataset folder")
    s.add_argument(
        "--strategies",
        type=parse_strategies,
        default=sorted(STRATEGIES),
        help=f"comma-separated, of {', '.join(sorted(STRATEGIES))} (default all)",
    )
    s.add_argument("--n", type=parse_ns, help="sample counts (default 5:60; on a hemisphere scan 2, 5, 10 %%)")
    s.add_argument("--out", type=Path, help="output folder (default out/evaluate/DATASET)")
    s.add_argument("--placement-n", type=int, default=30, help="n of the sample-placement plot")
    s.add_argument("--no-flip", action="store_true", help="skip the FLIP second opinion")
    s.add_argument("--no-unsampled", action="store_true", help="hemisphere: skip the unsampled images' error")
    s.add_argument("--method", choices=list(METHODS), default=DEFAULT_METHOD, help=METHOD_HELP)
    s.set_defaults(func=cmd_evaluate)


def add_render(sub: Any) -> None:
    """`btfscan render`"""
    s = sub.add_parser("render", help="the sphere of a hemisphere scan, lit from one direction")
    s.add_argument("dataset", type=Path, help="a hemisphere dataset folder")
    s.add_argument("out", type=Path, help="OUT.png (tone-mapped) or OUT.exr (linear)")
    s.add_argument("--light", type=light_arg, default=(45.0, 0.0), help="THETA,PHI from the view (default 45,0)")
    s.add_argument("--strategy", choices=sorted(STRATEGIES), help="from this strategy's samples, not all")
    s.add_argument("-n", type=int, help="samples of --strategy (default 5 %% of the plan)")
    s.add_argument("--size", type=int, help="pixels across (default: the images' size)")
    s.add_argument("--method", choices=list(METHODS), default=DEFAULT_METHOD, help=METHOD_HELP)
    s.set_defaults(func=cmd_render)


def add_cylinder(sub: Any) -> None:
    """`btfscan cylinder`"""
    s = sub.add_parser("cylinder", help="the cylinder image from all or a strategy's samples")
    s.add_argument("dataset", type=Path, help="an in-plane dataset folder")
    s.add_argument("out", type=Path, help="OUT.png (tone-mapped) or OUT.exr (linear)")
    s.add_argument("--strategy", choices=sorted(STRATEGIES), help="from this strategy's samples, not all")
    s.add_argument("-n", type=int, default=30, help="samples of --strategy (default 30)")
    s.add_argument("--width", type=int, default=DEFAULT_WIDTH, help=f"columns (default {DEFAULT_WIDTH})")
    s.set_defaults(func=cmd_cylinder)


def add_benchmark(sub: Any) -> None:
    """`btfscan benchmark-strategies`"""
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
    s.add_argument("--out", type=Path, default=Path("out/benchmark"), help="output folder (default out/benchmark)")
    s.add_argument("--cache", type=Path, help="dense scans kept here (default OUT/dense)")
    s.add_argument("--no-cache", action="store_true", help="render every dense scan afresh, keep none")
    s.add_argument(
        "--kept",
        type=Path,
        help="with --plan: each material's scores appended here as made, and taken from here when made before "
        "with the same settings and code, so a stopped run goes on (default OUT/materials.jsonl)",
    )
    s.add_argument(
        "--methods",
        type=parse_methods,
        help=f"with --plan: reconstructors, comma-separated (default {','.join(HEMISPHERE_METHODS)}, those of them "
        "that reach the plan: the shipped prior covers ubo81's pairs)",
    )
    s.set_defaults(func=cmd_benchmark)


def add_experiment(sub: Any) -> None:
    """`btfscan experiment`"""
    s = sub.add_parser("experiment", help="the paper's experiment on the four simulated materials")
    s.add_argument("--out", type=Path, default=Path("out/experiment"), help="output folder (default out/experiment)")
    s.add_argument("--datasets", type=Path, help="keep the dense scans as dataset folders here (and reuse them)")
    s.add_argument("--size", type=int, default=512, help="image size in pixels (default 512)")
    s.add_argument("--n", type=parse_ns, default=parse_ns("5:60"), help="sample counts (default 5:60)")
    s.add_argument(
        "--materials",
        type=material_list,
        default=material_names(),
        help=f"comma-separated (default {','.join(material_names())})",
    )
    s.add_argument("--no-flip", action="store_true", help="skip the FLIP second opinion")
    s.set_defaults(func=cmd_experiment)
