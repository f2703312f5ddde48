"""The random material family: deterministic per seed, accepted wherever a material name is, and wide.

Wide means the draws differ in the ways a sampler has to cope with: highlights from a degree wide to the
whole path, and from no glinting pixel to nearly all of them (100 seeds at 32 px, every 2 degrees).
"""

from __future__ import annotations

from collections import Counter
from functools import cache

import numpy as np
import pytest

from btfscan.geometry import InPlanePath
from btfscan.imaging import luminance
from btfscan.materials import Material, check_material
from btfscan.materials.family import KINDS, glint_share, peak_width, recipe

PATH = InPlanePath()
TS = np.arange(-79, 80, 2.0)


@cache
def descriptors() -> tuple[np.ndarray, np.ndarray]:
    widths, glints = [], []
    for seed in range(100):
        m = Material(f"random:{seed}", 32)
        y = np.stack([luminance(m.render(*PATH.directions(float(t)))) for t in TS])
        assert np.isfinite(y).all(), f"random:{seed}"
        assert (y >= 0).all(), f"random:{seed}"
        widths.append(peak_width(TS, y.mean(axis=(1, 2))))
        glints.append(glint_share(y))
    return np.array(widths), np.array(glints)


def test_a_seed_always_draws_the_same_material_and_seeds_differ() -> None:
    assert recipe(17) == recipe(17)
    assert recipe(17) != recipe(18)
    light, view = PATH.directions(12.0)
    a = Material("random:17", (24, 40)).render(light, view)
    assert a.shape == (24, 40, 3)
    assert a.dtype == np.float32
    np.testing.assert_array_equal(a, Material("random:17", (24, 40)).render(light, view))
    assert not np.array_equal(a, Material("random:18", (24, 40)).render(light, view))
    assert not np.array_equal(a, Material("random:17", (24, 40), seed=1).render(light, view))  # the maps' seed


def test_every_kind_is_drawn() -> None:
    kinds = Counter(recipe(s)["kind"] for s in range(300))
    assert set(kinds) == set(KINDS)
    parts = Counter(p["kind"] for s in range(300) if recipe(s)["kind"] == "mixture" for p in recipe(s)["parts"])
    assert "mixture" not in parts
    assert len(parts) >= 5


@pytest.mark.parametrize("bad", ["random:", "random:-1", "random:1.5", "random:4294967296", "random: 3", "random:٣"])
def test_a_bad_seed_is_named(bad: str) -> None:
    with pytest.raises(ValueError, match="SEED of random:SEED must be a whole number"):
        check_material(bad)
    with pytest.raises(ValueError, match="SEED"):
        Material(bad)


def test_highlights_range_from_a_degree_to_the_whole_path() -> None:
    widths, _ = descriptors()
    assert np.quantile(widths, 0.9) >= 10 * np.quantile(widths, 0.1), np.sort(widths)
    assert widths.min() <= 4
    assert widths.max() >= 90


def test_the_share_of_glinting_pixels_spans_an_order_of_magnitude() -> None:
    _, glints = descriptors()
    assert (glints < 0.05).sum() >= 5, np.sort(glints)
    assert (glints > 0.5).sum() >= 5, np.sort(glints)
    positive = glints[glints > 0]
    assert positive.max() >= 10 * positive.min()
