"""The renderer's interpolation: every sample reproduced exactly, and continuous in light and view."""

from __future__ import annotations

import numpy as np
import pytest

from btfscan.geometry import Direction
from btfscan.hemisphere import DirectionSet
from btfscan.reconstruction.interpolate import BTFInterpolator, SphereTriangulation, unit

UBO = DirectionSet.from_spec("ubo81")


def subsets() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    v = UBO.vectors()
    one_sided = np.array([d.vector() for d in UBO.directions if d.phi < 90.0])
    in_plane = unit(np.array([0.0, 20.0, 50.0, 70.0, 30.0]), np.array([0.0, 0.0, 0.0, 180.0, 180.0]))
    one_azimuth = unit(np.array([10.0, 40.0, 80.0]), np.array([120.0, 120.0, 120.0]))
    return {
        "ubo81": v,
        "random 20": v[rng.choice(81, 20, replace=False)],
        "random 4": v[rng.choice(81, 4, replace=False)],
        "one side of the normal": one_sided,
        "in-plane": in_plane,
        "one azimuth": one_azimuth,
        "two": v[[3, 40]],
        "one": v[[17]],
    }


def path(theta: tuple[float, float], phi: tuple[float, float], steps: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, steps)
    return unit(theta[0] + s * (theta[1] - theta[0]), phi[0] + s * (phi[1] - phi[0]))


def dense_weights(tri: SphereTriangulation, d: np.ndarray, k: int) -> np.ndarray:
    index, w = tri.weights(d)
    out = np.zeros((len(d), k))
    np.add.at(out, (np.arange(len(d))[:, None], index), w)
    return out


@pytest.mark.parametrize("name", list(subsets()))
def test_the_sphere_weights_are_exact_at_samples_and_a_partition_of_one(name: str) -> None:
    points = subsets()[name]
    tri = SphereTriangulation(points)
    assert np.array_equal(dense_weights(tri, points, len(points)), np.eye(len(points)))
    q = unit(np.random.default_rng(1).uniform(0, 90, 20000), np.random.default_rng(2).uniform(0, 360, 20000))
    w = dense_weights(tri, q, len(points))
    assert w.min() >= 0.0
    assert np.allclose(w.sum(axis=1), 1.0)


@pytest.mark.parametrize("name", list(subsets()))
def test_the_sphere_weights_are_continuous(name: str) -> None:
    points = subsets()[name]
    tri = SphereTriangulation(points)
    rng = np.random.default_rng(3)
    ends = [(rng.uniform(0, 88, 2), rng.uniform(0, 360, 2)) for _ in range(20)]
    ends += [(np.array([90.0, 90.0]), np.array([60.0, 300.0]))]  # along the horizon, through every circle's pole
    for a, b in ends:
        coarse = np.abs(np.diff(dense_weights(tri, path(a, b, 2000), len(points)), axis=0)).max()
        fine = np.abs(np.diff(dense_weights(tri, path(a, b, 8000), len(points)), axis=0)).max()
        assert fine < 0.01  # no jumps: the largest change per step shrinks with the step...
        assert fine <= coarse / 2.5 + 1e-12  # ...in proportion (4x finer: about 4x smaller)


def images_for(pairs: list[tuple[Direction, Direction]]) -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    return [rng.random((4, 5, 3), dtype=np.float32) for _ in pairs]


def scan_pairs() -> list[tuple[Direction, Direction]]:
    """Every view of ubo81 with a different number of lights: 1, 2, 3 and up to 81 (some views share)."""
    rng = np.random.default_rng(5)
    pairs = []
    for i, view in enumerate(UBO.directions[::4]):
        count = [1, 2, 3, 12, 81][i % 5]
        for k in sorted(rng.choice(81, count, replace=False)):
            pairs.append((UBO.directions[k], view))
    return pairs


def test_the_btf_is_reproduced_exactly_at_every_sample() -> None:
    pairs = scan_pairs()
    images = images_for(pairs)
    btf = BTFInterpolator(pairs, images)
    for (light, view), image in zip(pairs, images, strict=True):
        assert np.array_equal(btf.image(light, view), image)


def test_the_btf_is_continuous_in_light_and_in_view() -> None:
    pairs = scan_pairs()
    btf = BTFInterpolator(pairs, images_for(pairs))

    def largest_step(lights: np.ndarray, views: np.ndarray) -> float:
        index, w = btf.weights(lights, views)
        values = np.einsum("qk,qk...->q...", w, btf.images[index])
        return float(np.abs(np.diff(values, axis=0)).max())

    rng = np.random.default_rng(9)
    for _ in range(10):
        fixed = np.repeat(unit(rng.uniform(0, 80, 1), rng.uniform(0, 360, 1)), 4000, axis=0)
        moving = path(tuple(rng.uniform(0, 85, 2)), tuple(rng.uniform(0, 360, 2)), 4000)
        for lights, views in ((moving, fixed), (fixed, moving)):
            step = largest_step(lights, views)
            assert step < 0.02, step  # images in [0, 1): a step of 1/4000 of a path moves a value by < 2 %


def test_bad_inputs_are_named() -> None:
    pairs = scan_pairs()[:3]
    with pytest.raises(ValueError, match="3 pairs and 2 images"):
        BTFInterpolator(pairs, images_for(pairs)[:2])
    with pytest.raises(ValueError, match="the images differ in size"):
        BTFInterpolator(pairs[:2], [np.zeros((4, 4, 3), np.float32), np.zeros((4, 5, 3), np.float32)])
    with pytest.raises(ValueError, match="no directions"):
        SphereTriangulation(np.zeros((0, 3)))
