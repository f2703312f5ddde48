"""An evaluation run's outputs: the score table, its JSON, the SSIM-vs-n curves and the placement plot.

`evaluate` scores every strategy at every n on one dense scan and writes them under an output folder.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypeVar

from btfscan.dataset import DenseScan
from btfscan.evaluation.experiment import Score, plan, score
from btfscan.plots import write_curves, write_placement

T = TypeVar("T")
Progress = Callable[[Iterable[T]], Iterable[T]]


def _plain(items: Iterable[T]) -> Iterable[T]:
    return items


@dataclass
class Evaluation:
    material: str
    scores: list[Score]

    def curve(self, strategy: str, metric: str = "ssim") -> list[tuple[int, float]]:
        return [(s.n, float(getattr(s, metric))) for s in self.scores if s.strategy == strategy]

    def at(self, strategy: str, n: int) -> Score:
        for s in self.scores:
            if s.strategy == strategy and s.n == n:
                return s
        raise KeyError(f"no score for {strategy} at n={n}")

    def table(self) -> str:
        strategies = list(dict.fromkeys(s.strategy for s in self.scores))
        ns = sorted({s.n for s in self.scores})
        with_flip = any(s.flip is not None for s in self.scores)
        head = ["n", *(f"SSIM {st}" for st in strategies)]
        if with_flip:
            head += [f"FLIP {st}" for st in strategies]
        lines = [" | ".join(head), " | ".join("---" for _ in head)]
        for n in ns:
            row = [str(n), *(f"{self.at(st, n).ssim:.4f}" for st in strategies)]
            if with_flip:
                row += [_fmt(self.at(st, n).flip) for st in strategies]
            lines.append(" | ".join(row))
        return "\n".join(f"| {line} |" for line in lines)

    def to_json(self) -> dict[str, object]:
        return {"material": self.material, "scores": [asdict(s) for s in self.scores]}


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def evaluate(
    dense: DenseScan,
    strategies: Sequence[str],
    ns: Sequence[int],
    out: Path | None = None,
    with_flip: bool = True,
    placement_n: int = 30,
    progress: Progress[tuple[str, int]] = _plain,
) -> Evaluation:
    """Score each strategy at each n; with `out`, write scores.json, table.md and the figures there."""
    jobs = [(st, n) for st in strategies for n in ns]
    scores = [score(dense, st, n, with_flip) for st, n in progress(jobs)]
    result = Evaluation(dense.material, scores)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "scores.json").write_text(json.dumps(result.to_json(), indent=1) + "\n", encoding="utf-8")
        (out / "table.md").write_text(result.table() + "\n", encoding="utf-8")
        write_curves(
            out / "ssim",
            f"{dense.material}: SSIM of the cylinder",
            {st: result.curve(st) for st in strategies},
        )
        if with_flip and any(s.flip is not None for s in scores):
            write_curves(
                out / "flip",
                f"{dense.material}: FLIP error (lower is better)",
                {st: result.curve(st, "flip") for st in strategies},
                metric="FLIP",
            )
        chosen = {
            st: list(result.at(st, placement_n).samples) if placement_n in ns else plan(dense, st, placement_n)
            for st in strategies
        }
        write_placement(
            out / "placement",
            f"{dense.material}: sample placement at n = {placement_n}",
            dense.mean_luminance(),
            chosen,
        )
    return result
