"""A scan's own estimate of its sphere score (`--until`): made on thumbnails, by the reconstructor that
cross-validates best, refused with too few samples; and the prior's design weight the adaptive sampler uses."""

from __future__ import annotations

import numpy as np
import pytest

from btfscan.hemisphere import HemispherePlan
from btfscan.materials import Material
from btfscan.reconstruction.base import ReconstructionError
from btfscan.reconstruction.methods import CANDIDATES, cross_validate
from btfscan.reconstruction.quality import MIN_SAMPLES, THUMBNAIL, estimate, thumbnail
from btfscan.sampling import sampler_for
from btfscan.sampling.hemisphere import PriorDesign

UBO = HemispherePlan.of("ubo81")


def test_a_thumbnail_is_luminance_at_least_thumbnail_pixels_on_the_short_side() -> None:
    image = np.random.default_rng(1).random((130, 70, 3)).astype(np.float32)
    thumb = thumbnail(image)
    assert thumb.shape == (65, 35, 1)  # 70 // 32 = 2: block means of 2 x 2
    assert thumb.shape[1] >= THUMBNAIL
    y = image @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    assert thumb[0, 0, 0] == pytest.approx(y[:2, :2].mean(), rel=1e-5)
    small = thumbnail(image[:20, :20])
    assert small.shape == (20, 20, 1)  # smaller than a thumbnail: as it is


def _scan(n: int, plan: HemispherePlan = UBO) -> tuple[list[int], np.ndarray]:
    material = Material("random:1004", 16)
    chosen = [int(k) for k in np.linspace(0, len(plan.pairs) - 1, n).round()]
    images = np.stack([thumbnail(material.render(*plan.pairs[k])) for k in chosen])
    return chosen, images


def test_the_estimate_is_the_best_cross_validation_of_the_reconstructors_that_reach_the_plan() -> None:
    chosen, thumbs = _scan(60)
    e = estimate(UBO, chosen, thumbs)
    assert set(e.validated) == set(CANDIDATES)
    assert e.method == max(e.validated, key=lambda k: e.validated[k])
    assert e.sphere == e.validated[e.method] == cross_validate(CANDIDATES[e.method], UBO, chosen, thumbs)
    assert 0.0 < e.sphere <= 1.0
    assert e.samples == 60
    assert e.as_json() == {"samples": 60, "sphere": round(e.sphere, 5), "method": e.method, "views_measured": True}
    rings = HemispherePlan.of("rings:40,80")  # not ubo81's: the interpolation alone
    chosen, thumbs = _scan(30, rings)
    assert set(estimate(rings, chosen, thumbs).validated) == {"interpolation"}


def test_too_few_samples_have_no_estimate() -> None:
    chosen, thumbs = _scan(MIN_SAMPLES - 1)
    with pytest.raises(ReconstructionError, match=f"{MIN_SAMPLES - 1} measured pairs are too few to estimate"):
        estimate(UBO, chosen, thumbs)


def test_the_design_weight_falls_where_pairs_are_taken_and_is_absent_off_the_prior() -> None:
    design = PriorDesign.of(UBO)
    assert design is not None
    assert PriorDesign.of(HemispherePlan.of("rings:40,80")) is None
    probe = [100, 2000, 4000]
    before = design.spread(probe, [])
    for k in (99, 101, 2000):
        design.add(k)
    after = design.spread(probe, [])
    assert np.all(after <= before + 1e-12)  # more pairs taken: never less sure anywhere
    assert after[1] < 0.5 * before[1]  # and much surer at a pair taken
    reserved = design.spread(probe, [4000])
    assert reserved[2] < after[2]  # a batch's reserved pairs count as taken


def test_the_adaptive_sampler_off_the_prior_is_the_papers_rule_with_unit_weights() -> None:
    rings = HemispherePlan.of("rings:40,80")
    sampler = sampler_for("adaptive", rings, 30)
    assert getattr(sampler, "design", "missing") is None
    material = Material("random:1004", 8)
    taken = []
    while (point := sampler.ask()) is not None:
        sampler.tell(point, material.render(*rings.pairs[point[0]]))
        taken.append(point[0])
    assert len(set(taken)) == 30
