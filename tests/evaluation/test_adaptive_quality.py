"""The default strategy against the baselines on every simulated material, n = 10..60 (128 px images).

Never worse than uniform (by more than 0.001 SSIM, far below what anyone can see); better than the paper's
rule where the paper failed (metal, velvet); as good as the paper's rule on glossy resin.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from btfscan.evaluation.experiment import DenseScan, score
from btfscan.geometry import InPlanePath
from btfscan.materials import Material, material_names

NS = range(10, 61)
PATH = InPlanePath()


@cache
def curves(name: str) -> dict[str, np.ndarray]:
    m = Material(name, 128)
    dense = DenseScan(name, PATH, {float(t): m.render(*PATH.directions(t)) for t in range(-79, 80)})
    return {
        s: np.array([score(dense, s, n, with_flip=False).ssim for n in NS]) for s in ("adaptive", "paper", "uniform")
    }


@pytest.mark.parametrize("name", material_names())
def test_adaptive_is_never_worse_than_uniform(name: str) -> None:
    c = curves(name)
    margin = c["adaptive"] - c["uniform"]
    worst = int(np.argmin(margin))
    assert margin[worst] > -1e-3, f"{name}: adaptive {c['adaptive'][worst]:.4f} < uniform at n={NS[worst]}"


@pytest.mark.parametrize("name", ["stainless-sus2b", "black-velvet"])
def test_adaptive_beats_the_paper_where_the_paper_failed(name: str) -> None:
    c = curves(name)
    assert c["adaptive"][NS.index(30)] > c["paper"][NS.index(30)]
    assert (c["adaptive"] - c["paper"]).mean() > 0.005


def test_adaptive_keeps_the_papers_gain_on_glossy_resin() -> None:
    c = curves("green-resin")
    i = NS.index(30)
    assert c["adaptive"][i] > c["uniform"][i] + 0.02
    assert c["adaptive"][i] > c["paper"][i] - 0.002
    assert c["adaptive"].mean() > c["paper"].mean() - 0.002
