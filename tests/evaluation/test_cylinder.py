"""The cylinder image follows the stated protocol, and a full scan reproduces the reference exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from btfscan.evaluation.cylinder import column_angles, render_cylinder
from btfscan.evaluation.metrics import flip, flip_available, ssim
from btfscan.geometry import InPlanePath

PATH = InPlanePath()


def flat(value: float, h: int = 4, w: int = 9) -> np.ndarray:
    return np.full((h, w, 3), value, np.float32)


def test_columns_are_uniform_in_sin_and_span_the_range() -> None:
    beta = column_angles(PATH, 512)
    assert beta[0] == pytest.approx(-79)
    assert beta[-1] == pytest.approx(79)
    x = np.sin(np.radians(beta))
    np.testing.assert_allclose(np.diff(x), np.diff(x)[0], rtol=1e-9)


def test_each_column_shows_its_texture_column() -> None:
    w = 16
    image = np.broadcast_to(np.arange(w, dtype=np.float32)[None, :, None], (3, w, 3)).copy()
    cyl = render_cylinder(PATH, {-79.0: image, 79.0: image}, 64)
    beta = column_angles(PATH, 64)
    expected = np.round((beta + 79) / 158 * (w - 1))
    np.testing.assert_array_equal(cyl[0, :, 0], expected)


def test_between_samples_the_image_is_interpolated_linearly_in_t() -> None:
    cyl = render_cylinder(PATH, {-79.0: flat(0.0), 79.0: flat(158.0)}, 100)
    np.testing.assert_allclose(cyl[0, :, 0], column_angles(PATH, 100) + 79, rtol=1e-5, atol=1e-4)


def test_outside_the_outermost_samples_the_nearest_end_sample_is_shown() -> None:
    cyl = render_cylinder(PATH, {-40.0: flat(1.0), 40.0: flat(3.0)}, 200)
    beta = column_angles(PATH, 200)
    assert np.all(cyl[:, beta <= -40] == 1.0)
    assert np.all(cyl[:, beta >= 40] == 3.0)


def test_all_samples_reproduce_the_reference_exactly() -> None:
    rng = np.random.default_rng(3)
    dense = {float(t): rng.random((8, 12, 3), dtype=np.float32) for t in range(-79, 80)}
    reference = render_cylinder(PATH, dense)
    again = render_cylinder(PATH, dict(reversed(list(dense.items()))))
    np.testing.assert_array_equal(again, reference)
    assert ssim(reference, again) == 1.0


def test_ssim_drops_when_samples_are_missing() -> None:
    ts = range(-79, 80)
    dense = {float(t): flat(1.0 + math.sin(math.radians(4 * t)), 16, 16) for t in ts}
    dense = {t: im * np.linspace(0.5, 1.5, 16, dtype=np.float32)[None, :, None] for t, im in dense.items()}
    reference = render_cylinder(PATH, dense)
    sparse = render_cylinder(PATH, {t: dense[t] for t in (-79.0, 0.0, 79.0)})
    assert ssim(reference, sparse) < 0.95


@pytest.mark.skipif(not flip_available(), reason="flip-evaluator is not installed")
def test_flip_is_zero_for_identical_images_and_positive_otherwise() -> None:
    rng = np.random.default_rng(0)
    a = rng.random((32, 32, 3), dtype=np.float32)
    assert flip(a, a) == pytest.approx(0.0, abs=1e-6)
    assert (flip(a, a * 0.5) or 0) > 0.01
