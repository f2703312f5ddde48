"""The previews a server keeps of its scans: white points, cylinders and spheres, cached per archive, scan and
what was stored, and the score of a scan against a dense one (transient rows: no database is needed)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from btfscan.evaluation.sphere import RenderCancelled, render_sphere
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance, white_point
from btfscan.service.errors import Busy, Invalid, NotPossible
from btfscan.service.previews import CylinderCache, SphereCache, WhiteCache, cylinder_score, exr_bytes, png
from btfscan.store.archive import Archive
from btfscan.store.models import Scan
from tests.service.archived import PATH, add, in_plane, picture, scan_of


@pytest.fixture
def archive(tmp_path: Path) -> Archive:
    return Archive(tmp_path / "archive")


def test_a_white_point_is_the_samples_own_and_read_once(archive: Archive) -> None:
    scan = in_plane(archive, 1, [-20.0, 0.0, 20.0])
    whites = WhiteCache()
    first = scan.samples[0]
    image = picture(1.0 + 20 / 10)
    assert whites.of(archive, scan, first) == pytest.approx(white_point(luminance(image)))
    archive.resolve(f"{scan.folder}/{first.image}").unlink()  # known now: not read again
    assert whites.of(archive, scan, first) == pytest.approx(white_point(luminance(image)))
    assert whites.shared(archive, scan) == max(whites.of(archive, scan, s) for s in scan.samples)
    assert whites.shared(archive, Scan(id=2, folder="scans/000002", plan={}, samples=[])) == 1.0


def test_a_white_point_is_measured_again_for_another_image_under_the_same_order(archive: Archive) -> None:
    scan = in_plane(archive, 1, [0.0])
    whites = WhiteCache()
    before = whites.of(archive, scan, scan.samples[0])
    scan.samples.clear()
    again = add(archive, scan, 0, *PATH.directions(0.0), picture(5.0))  # the same order, a new checksum
    assert whites.of(archive, scan, again) == pytest.approx(5 * before, rel=0.2)


def test_a_cylinder_is_rebuilt_only_when_a_sample_arrives(archive: Archive) -> None:
    scan = in_plane(archive, 1, [-20.0, 20.0])
    cylinders = CylinderCache()
    first = cylinders.get(archive, scan, 64)
    assert first.shape[1] == 64
    assert cylinders.get(archive, scan, 64) is first
    add(archive, scan, 2, *PATH.directions(0.0), picture(9.0))
    grown = cylinders.get(archive, scan, 64)
    assert grown is not first
    assert not np.allclose(grown, first)  # the new sample shows
    assert cylinders.get(archive, scan, 32).shape[1] == 32


def test_cylinders_of_two_archives_are_not_confused(tmp_path: Path) -> None:
    one, two = Archive(tmp_path / "one"), Archive(tmp_path / "two")
    a, b = in_plane(one, 1, [-20.0, 20.0]), scan_of(two, 1, PATH, [PATH.directions(0.0)] * 2, [7.0, 7.0])
    cylinders = CylinderCache()
    assert not np.allclose(cylinders.get(one, a, 32), cylinders.get(two, b, 32))


def test_the_cylinder_cache_keeps_the_last_few(archive: Archive) -> None:
    cylinders = CylinderCache(size=2)
    scans = [in_plane(archive, k, [-20.0, 20.0]) for k in (1, 2, 3)]
    made = [cylinders.get(archive, s, 32) for s in scans]
    assert cylinders.get(archive, scans[2], 32) is made[2]
    assert cylinders.get(archive, scans[0], 32) is not made[0]  # dropped, made again


def test_a_scan_without_a_cylinder_says_why(archive: Archive) -> None:
    cylinders = CylinderCache()
    plan = HemispherePlan.of("rings:45,45")
    with pytest.raises(NotPossible, match="not on an in-plane path"):
        cylinders.get(archive, scan_of(archive, 1, plan, list(plan.pairs[:2]), [1.0, 2.0]), 32)
    with pytest.raises(NotPossible, match="has no samples yet"):
        cylinders.get(archive, Scan(id=2, folder="scans/000002", plan=PATH.to_json(), samples=[]), 32)


def test_a_sphere_is_rendered_from_a_hemisphere_scan_and_kept(archive: Archive) -> None:
    plan = HemispherePlan.of("rings:45,45")
    pairs = list(plan.pairs)
    scan = scan_of(archive, 1, plan, pairs, [1.0 + k / len(pairs) for k in range(len(pairs))])
    spheres = SphereCache()
    sphere = spheres.get(archive, scan, (45.0, 0.0), 48)
    assert sphere.shape[:2] == (48, 48)
    assert float(sphere.max()) > 0
    assert spheres.get(archive, scan, (45.0, 0.0), 48) is sphere
    assert spheres.get(archive, scan, (10.0, 90.0), 48) is not sphere  # another light: rendered
    with pytest.raises(NotPossible, match="not a hemisphere scan"):
        spheres.get(archive, in_plane(archive, 2, [0.0]), (45.0, 0.0), 48)


def test_a_scan_of_the_dense_scans_every_point_scores_one(archive: Archive) -> None:
    ts = [PATH.axis.value(k) for k in range(PATH.grid.size)]
    dense = in_plane(archive, 1, ts)
    same = in_plane(archive, 2, ts)
    few = in_plane(archive, 3, ts[::4])
    cylinders = CylinderCache()
    assert cylinder_score(archive, cylinders, same, dense).ssim == pytest.approx(1.0)
    score = cylinder_score(archive, cylinders, few, dense)
    assert score.samples == 3
    assert 0.0 < score.ssim < 1.0


def test_a_score_against_a_scan_that_is_not_dense_says_so(archive: Archive) -> None:
    cylinders = CylinderCache()
    partial, other = in_plane(archive, 1, [-20.0, 0.0]), in_plane(archive, 2, [0.0])
    with pytest.raises(NotPossible, match="scan 1 is not dense: 2 of its path's 9 points"):
        cylinder_score(archive, cylinders, other, partial)


def test_the_encodings_are_a_png_and_an_exr() -> None:
    image = picture(1.0, 40)
    assert png(image).startswith(b"\x89PNG")
    assert png(image, size=20) != png(image)
    assert exr_bytes(image)[:4] == b"\x76\x2f\x31\x01"  # OpenEXR's magic number


def test_a_sphere_names_its_reconstructor_and_keeps_the_reconstruction(archive: Archive) -> None:
    plan = HemispherePlan.of("rings:30,60")  # its pairs are ubo81's: the shipped prior covers it
    pairs = list(plan.pairs)[::5]
    scan = scan_of(archive, 1, plan, pairs, [1.0 + (k % 7) / 3 for k in range(len(pairs))])
    spheres = SphereCache()
    made = {m: spheres.get(archive, scan, (45.0, 0.0), 32, m) for m in ("interpolation", "prior", "auto")}
    assert all(float(s.max()) > 0 for s in made.values())
    assert not np.array_equal(made["interpolation"], made["prior"])
    assert len(spheres.reconstructions) == 2  # prior and auto's, kept for the other lights
    kept = dict(spheres.reconstructions)
    spheres.get(archive, scan, (70.0, 90.0), 32, "prior")
    assert dict(spheres.reconstructions) == kept  # another light: rendered again, not reconstructed
    with pytest.raises(Invalid, match="method: 'magic' is not one of auto, interpolation, prior"):
        spheres.get(archive, scan, (45.0, 0.0), 32, "magic")
    other = HemispherePlan.of("rings:40,40")
    elsewhere = scan_of(archive, 2, other, list(other.pairs), [1.0] * len(other.pairs))
    with pytest.raises(Invalid, match=r"method: the prior \S+ covers 6561 pairs") as refused:
        spheres.get(archive, elsewhere, (45.0, 0.0), 32, "prior")
    assert refused.value.field == "method"
    assert float(spheres.get(archive, elsewhere, (45.0, 0.0), 32, "auto").max()) > 0  # auto: the interpolation


def test_a_large_sphere_is_a_bounded_render_enlarged(archive: Archive) -> None:
    """Beyond RENDER_MAX px the work would grow as the size squared for a texture of 128 texels: the render is
    made at RENDER_MAX and enlarged, once for every larger size, and stays close to the full render."""
    plan = HemispherePlan.of("rings:30,60")
    scan = Scan(id=1, folder=archive.scan_folder(1), plan=plan.to_json(), material="m", status="completed")
    rows, cols = np.mgrid[0:128, 0:128]
    for k, (light, view) in enumerate(list(plan.pairs)[::4]):  # a texture with structure over several texels
        texture = (1 + 0.5 * np.sin(cols / 5.0 + k) * np.cos(rows / 7.0)) * (1 + k % 5 / 2)
        add(archive, scan, k, light, view, np.repeat(texture[..., None], 3, axis=2).astype(np.float32))
    spheres = SphereCache()
    big = spheres.get(archive, scan, (30.0, 45.0), 1024)
    assert big.shape == (1024, 1024, 3)
    assert spheres.get(archive, scan, (30.0, 45.0), 600).shape == (600, 600, 3)
    assert [k[-2] for k in spheres.renders] == [SphereCache.RENDER_MAX]  # one render for both sizes
    full = render_sphere(spheres.interpolators[next(iter(spheres.interpolators))], (30.0, 45.0), 1024)
    inside = full.sum(axis=2) > 0
    error = np.abs(big - full)[inside].mean() / full[inside].mean()
    assert error < 0.03, error  # measured 0.009 (on noise of one texel, 0.12: the texels' edges softened)


def test_concurrent_spheres_of_a_scan_read_and_stack_its_images_once(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = HemispherePlan.of("rings:45,45")
    scan = scan_of(archive, 1, plan, list(plan.pairs)[:12], [1.0 + k / 4 for k in range(12)])
    reads: list[str] = []
    read = archive.read_image

    def counted(folder: str, image: str) -> Any:
        reads.append(image)
        time.sleep(0.01)  # slow enough for every request to be in flight at once
        return read(folder, image)

    monkeypatch.setattr(archive, "read_image", counted)
    spheres = SphereCache()
    outcomes: list[object] = []

    def one(k: int) -> None:
        try:
            outcomes.append(spheres.get(archive, scan, (10.0 * k, 30.0), 32).shape)
        except Busy as e:
            outcomes.append(e)

    threads = [threading.Thread(target=one, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(reads) == sorted(s.image for s in scan.samples)  # each image read once for all eight
    rendered = [o for o in outcomes if o == (32, 32, 3)]
    refused = [o for o in outcomes if isinstance(o, Busy)]
    assert len(rendered) + len(refused) == 8
    assert len(rendered) >= 1
    assert all(
        str(e).startswith(f"the server is rendering {SphereCache.RENDERS} sphere previews already") for e in refused
    )
    assert len(spheres.interpolators) == 1  # one stack, shared


def test_a_sphere_render_whose_caller_left_stops_and_keeps_nothing(archive: Archive) -> None:
    plan = HemispherePlan.of("rings:30,60")
    pairs = list(plan.pairs)[::5]
    scan = scan_of(archive, 1, plan, pairs, [1.0 + (k % 7) / 3 for k in range(len(pairs))])
    spheres = SphereCache()
    for method in ("interpolation", "prior"):
        asked = []

        def cancelled(asked: list[int] = asked) -> bool:
            asked.append(1)
            return len(asked) > 3  # after three images read

        with pytest.raises(RenderCancelled):
            spheres.get(archive, scan, (45.0, 0.0), 64, method, cancelled)
        assert len(asked) == 4  # not asked again: it stopped
    # auto's cross-validation (most of its time: ten fits) is asked before each fold: stopped at the second
    asked = []

    def during_the_folds() -> bool:
        asked.append(1)
        return len(asked) > len(pairs) + 1

    with pytest.raises(RenderCancelled):
        spheres.get(archive, scan, (45.0, 0.0), 64, "auto", during_the_folds)
    assert len(asked) == len(pairs) + 2  # each image read, the first fold, then the second: stopped there
    assert (spheres.renders, spheres.interpolators, spheres.reconstructions) == ({}, {}, {})
    whole = spheres.get(archive, scan, (45.0, 0.0), 64, "interpolation", lambda: False)
    assert float(whole.max()) > 0
