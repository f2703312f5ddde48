"""The paper's experiment on the simulated materials: dense scans, every strategy against n, the n = 30 table.

`run_experiment` writes `summary.md` (the table beside the paper's numbers) and each material's evaluation.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from btfscan.dataset import DatasetError, DenseScan, load_dataset
from btfscan.evaluation.report import Evaluation, evaluate
from btfscan.geometry import InPlanePath
from btfscan.plots import write_curves
from btfscan.simulation import render_scan, simulate_scan

# The paper's Table 1 (SSIM at n = 30), by the simulated class that stands for its material.
PAPER_TABLE = {
    "green-resin": ("green resin", 0.999, 0.969),
    "stainless-sus2b": ("SUS 2B stainless steel", 0.931, 0.925),
    "beige-fleece": ("beige fleece", 0.976, 0.976),
    "black-velvet": ("black velvet", 0.833, 0.961),
}
STRATEGIES = ("adaptive", "paper", "uniform")
PATH = InPlanePath()
TABLE_N = 30
MARGINS_FROM = 10  # the margins' table starts where the sampler's design range does (n = 10..60)

Bar = Callable[[str], Callable[[Iterable[Any]], Iterable[Any]]]


def dense_in_memory(material: str, size: int, bar: Bar) -> DenseScan:
    """The dense simulated scan of `material` along the paper's path, rendered without touching the disk."""
    scan = render_scan(material, size, path=PATH, progress=bar(f"simulate {material}"))
    return DenseScan(material, PATH, {t: image for t, _, _, image in scan})


def dense_dataset(root: Path, material: str, size: int, bar: Bar) -> DenseScan:
    """The dense simulated scan of `material` as a dataset folder under root, simulated once and reused."""
    folder = root / f"{material}-{size}"
    try:
        ds = load_dataset(folder)
        if ds.extra.get("simulated", {}).get("size") != size or len(ds.samples) != PATH.grid.size:
            raise DatasetError("stale")
    except DatasetError:
        simulate_scan(material, folder, size, 0, PATH, bar(f"simulate {material}"))
        ds = load_dataset(folder)
    return DenseScan.from_dataset(ds, bar(f"load {material}"))


def summary(evaluations: dict[str, Evaluation]) -> str:
    lines = [
        f"SSIM of the cylinder at n = {TABLE_N} (the paper's Table 1; paper = the paper's rule re-implemented).",
        "",
        "| material | adaptive | paper | uniform | paper's adaptive | paper's uniform |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for material, ev in evaluations.items():
        label, p_adaptive, p_uniform = PAPER_TABLE.get(material, (material, float("nan"), float("nan")))
        ours = [f"{ev.at(st, TABLE_N).ssim:.4f}" for st in STRATEGIES]
        lines.append(f"| {material} ({label}) | {' | '.join(ours)} | {p_adaptive:.3f} | {p_uniform:.3f} |")
    ns = [n for n, _ in next(iter(evaluations.values())).curve("adaptive")]
    ns = [n for n in ns if n >= MARGINS_FROM] or ns
    lines += [
        "",
        f"Adaptive against the others over every n from {min(ns)} to {max(ns)} (margins of SSIM; at n: where the"
        f" lowest is), and FLIP at n = {TABLE_N} (lower is better):",
        "",
        "| material | mean(adaptive - uniform) | min(adaptive - uniform) | at n | mean(adaptive - paper) "
        "| min(adaptive - max(uniform, paper)) | at n | FLIP: adaptive / paper / uniform |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for material, ev in evaluations.items():
        a = {n: v for n, v in ev.curve("adaptive") if n in ns}
        u, p = dict(ev.curve("uniform")), dict(ev.curve("paper"))
        over_u = [(a[n] - u[n], n) for n in a]
        over_best = [(a[n] - max(u[n], p[n]), n) for n in a]
        flips = [ev.at(st, TABLE_N).flip for st in STRATEGIES]
        flip = " / ".join(f"{f:.4f}" for f in flips) if all(f is not None for f in flips) else "not measured"
        lines.append(
            f"| {material} | {sum(m for m, _ in over_u) / len(a):+.4f} | {min(over_u)[0]:+.4f} | {min(over_u)[1]} "
            f"| {sum(a[n] - p[n] for n in a) / len(a):+.4f} | {min(over_best)[0]:+.4f} | {min(over_best)[1]} "
            f"| {flip} |"
        )
    return "\n".join(lines) + "\n"


def run_experiment(
    out: Path,
    size: int,
    ns: Sequence[int],
    materials: Sequence[str],
    with_flip: bool,
    bar: Bar,
    datasets: Path | None = None,
) -> dict[str, Evaluation]:
    """Score every strategy on each material; the dense scans are kept as dataset folders under `datasets`
    (and reused from there) if it is given, else rendered in memory (at 512 px a scan is 0.5 GB on disk)."""
    ns = sorted(set(ns) | {TABLE_N})
    evaluations: dict[str, Evaluation] = {}
    for material in materials:
        dense = dense_dataset(datasets, material, size, bar) if datasets else dense_in_memory(material, size, bar)
        evaluations[material] = evaluate(
            dense, STRATEGIES, ns, out / material, with_flip, TABLE_N, bar(f"evaluate {material}")
        )
        print(
            f"{material}: n = {TABLE_N}: "
            + ", ".join(f"{st} {evaluations[material].at(st, TABLE_N).ssim:.4f}" for st in STRATEGIES),
            flush=True,
        )
    text = summary(evaluations)
    (out / "summary.md").write_text(text, encoding="utf-8")
    (out / "summary.json").write_text(
        json.dumps({m: ev.to_json() for m, ev in evaluations.items()}, indent=1) + "\n", encoding="utf-8"
    )
    for st in STRATEGIES:
        write_curves(out / f"ssim-{st}", f"SSIM against n: {st}", {m: ev.curve(st) for m, ev in evaluations.items()})
    print(text)
    print(f"figures and tables in {out}/")
    return evaluations
