"""The default strategy against both baselines: the four named materials and the first eight report seeds
of the family, 32 px images, n = 10 .. 60 (the benchmark's small version; docs/results/strategies.md has the full one).

What the design promises and this holds it to: from n = 30 on, never below the better of uniform and the
paper's rule by more than 0.002 SSIM (far below what anyone can see); below that, where a handful of
samples must find the change first, within 0.005 here; and ahead of both on average at every n.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from btfscan.evaluation.benchmark import MaterialResult, score_material
from btfscan.materials import material_names

NS = (10, 15, 20, 30, 40, 60)
MATERIALS = (*material_names(), *(f"random:{s}" for s in range(1000, 1008)))


@cache
def result(material: str) -> MaterialResult:
    return score_material(material, NS, 32, None, 512)


@pytest.mark.parametrize("material", MATERIALS)
def test_adaptive_keeps_up_with_the_better_baseline(material: str) -> None:
    margin = result(material).margin()
    for n, m in zip(NS, margin, strict=True):
        assert m >= (-0.002 if n >= 30 else -0.005), f"{material} at n = {n}: {m:+.4f} behind"


def test_adaptive_is_ahead_of_both_baselines_on_average() -> None:
    margins = np.array([result(m).margin() for m in MATERIALS])
    assert (margins.mean(axis=0) > 0).all(), margins.mean(axis=0)


def test_adaptive_closes_most_of_the_gap_to_the_oracle() -> None:
    shares = np.array([result(m).gap_share() for m in MATERIALS])
    assert np.nanmean(shares) >= 0.5, np.nanmean(shares, axis=0)
