"""The simulated materials: well-formed, deterministic, and shaped like the paper's Figure 8 describes.

What was checked against the paper's text (mean luminance along the in-plane path, light at t - 10):
- resin: a sharp peak at the mirror direction t = 5, falling by more than half within 6 degrees;
- steel: its peak also at the mirror direction but broad, with scratch glints that travel over the image
  as the angles change while their share of the mean luminance hardly changes;
- fleece: slow change everywhere (no step above 5% of the peak per degree; resin: 14%), brightest near the normal;
- velvet: dark seen from above, brightening towards grazing at t -> 80, more than towards t -> -80.
"""

from __future__ import annotations

import numpy as np
import pytest

from btfscan.geometry import Direction, InPlanePath
from btfscan.imaging import luminance, mean_luminance
from btfscan.materials import Material, material_names

PATH = InPlanePath()


def curve(name: str, size: int = 96) -> dict[int, float]:
    m = Material(name, size)
    return {t: mean_luminance(m.render(*PATH.directions(t))) for t in range(-79, 80)}


@pytest.mark.parametrize("name", material_names())
def test_images_are_linear_float32_rgb_deterministic_and_any_size(name: str) -> None:
    light, view = PATH.directions(12)
    a = Material(name, (24, 40), seed=1).render(light, view)
    assert a.shape == (24, 40, 3)
    assert a.dtype == np.float32
    assert np.isfinite(a).all()
    assert (a >= 0).all()
    assert a.mean() > 0
    np.testing.assert_array_equal(a, Material(name, (24, 40), seed=1).render(light, view))
    assert not np.array_equal(a, Material(name, (24, 40), seed=2).render(light, view))


def test_unknown_material_and_tiny_images_are_refused() -> None:
    with pytest.raises(ValueError, match=r"unknown material .wood.; known: beige-fleece.*random:SEED"):
        Material("wood")
    with pytest.raises(ValueError, match="at least 8x8"):
        Material("green-resin", 4)


@pytest.mark.parametrize("name", material_names())
def test_grazing_light_is_dimmer_than_light_from_above(name: str) -> None:
    m = Material(name, 32)
    assert m.render(Direction(89, 0), Direction(0, 0)).mean() < 0.3 * m.render(Direction(10, 0), Direction(0, 0)).mean()


def test_resin_has_a_sharp_highlight_at_the_mirror_direction() -> None:
    L = curve("green-resin")
    assert max(L, key=L.__getitem__) in range(3, 8)
    assert L[-1] < 0.5 * L[5]
    assert L[11] < 0.5 * L[5]
    assert L[5] > 4 * max(L[-20], L[25])


def test_steel_peaks_broadly_and_its_glints_move_without_moving_the_mean() -> None:
    L = curve("stainless-sus2b")
    assert max(L, key=L.__getitem__) in range(3, 8)
    assert L[-1] > 0.5 * L[5]  # broader than the resin's
    assert L[11] > 0.5 * L[5]
    m = Material("stainless-sus2b", 256)

    def glints(t: float) -> tuple[np.ndarray, np.ndarray]:
        y = luminance(m.render(*PATH.directions(t)))
        return y, y > 4 * np.median(y)

    for t in (-10, 20, 30):
        (ya, ga), (yb, gb) = glints(t), glints(t + 3)
        assert ga.mean() > 0.002, t  # scratches glint far from the mirror direction too
        assert (ga & gb).sum() < 0.8 * ga.sum(), t  # and the glints travel as the angles change
        glint_change = abs((ya * ga).mean() - (yb * gb).mean())
        assert glint_change < 0.25 * abs(ya.mean() - yb.mean()), t  # while the mean follows the rough lobe


def test_fleece_changes_slowly_and_is_brightest_near_the_normal() -> None:
    L = curve("beige-fleece")
    peak = max(L.values())
    assert max(abs(L[t + 1] - L[t]) for t in range(-79, 79)) < 0.05 * peak
    assert max(L, key=L.__getitem__) in range(0, 21)
    assert min(L[t] for t in range(-20, 21)) > 0.85 * peak


def test_velvet_is_dark_from_above_and_brightens_towards_grazing() -> None:
    L = curve("black-velvet")
    assert L[0] < 0.01
    assert L[70] > 4 * L[0]
    assert L[70] > 2 * L[-70]
    assert all(L[t + 10] > L[t] for t in range(0, 61, 10))
