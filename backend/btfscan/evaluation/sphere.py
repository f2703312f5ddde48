"""The 4-D analogue of the paper's cylinder: an orthographic sphere rendered from a hemisphere scan.

The camera looks at a unit sphere along -z (view vector +z for every pixel). A pixel inside the disk at
(x, y) has the normal N = (x, y, sqrt(1 - x^2 - y^2)); its tangent is the world x axis made orthogonal to N
(defined everywhere on the visible half but the limb points N = +-x), so at the centre the local frame is
the camera's and a light in the x-z plane has local phi = 0, as on the in-plane path. The local light and
view directions are the world ones in that frame; the texel is N's (x, y) mapped onto the texture (an
orthographic decal: the texture is seen whole, once). The pixel shows the BTF interpolated there
(`reconstruction.interpolate.BTFInterpolator`, over the measured pairs or over every pair a reconstruction
made), as the cylinder's columns show the BTF at their angle; a pixel whose local light is below its
horizon is in shadow and black.

A light is given relative to the camera: THETA from the view direction, PHI about it (0 = towards +x,
90 = up). The score uses three (SCORE_LIGHTS): frontal (0), 45 and grazing 70 deg, all towards +x.

Score: the SSIM (scikit-image's, on luminance tone-mapped with the dense render's white, as the cylinder's)
of each render against the same render from the dense scan, averaged over the lit pixels of the disk (the
background and the shadow are black in both and would only pull every score towards 1), then over the
three lights. Alongside it, the error in the scan itself: the mean 1 - SSIM over the dense images not
sampled, each reconstructed from the samples.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from skimage.metrics import structural_similarity

from btfscan.dataset import Dataset, DatasetError
from btfscan.evaluation.metrics import ssim
from btfscan.geometry import Direction, Point
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import Image, luminance, tone_map, white_point
from btfscan.reconstruction.base import Interpolation, Reconstruction, plan_mesh
from btfscan.reconstruction.interpolate import BTFInterpolator, unit
from btfscan.reconstruction.methods import DEFAULT, Auto, reconstruct
from btfscan.sampling import sampler_for

SCORE_LIGHTS = ((0.0, 0.0), (45.0, 0.0), (70.0, 0.0))  # (theta, phi) from the view: frontal, 45, grazing


@dataclass
class DenseHemisphere:
    """Every image of a dense hemisphere scan, in the plan's order (the rig's stand-in for replays)."""

    material: str
    plan: HemispherePlan
    images: NDArray[np.float32]  # (pairs, h, w, 3)

    @staticmethod
    def from_dataset(dataset: Dataset, progress: Callable[[Iterable[int]], Iterable[int]] = iter) -> DenseHemisphere:
        plan = dataset.path
        if not isinstance(plan, HemispherePlan):
            raise DatasetError(f"{dataset.root}: not a hemisphere scan (its manifest has no hemisphere plan)")
        index: dict[int, int] = {}
        for i, s in enumerate(dataset.samples):
            try:
                index[int(plan.t_of(s.light, s.view))] = i
            except ValueError as e:
                raise DatasetError(f"{dataset.root}: sample {i} ({s.image}): {e}") from e
        missing = [k for k in range(len(plan.pairs)) if k not in index]
        if missing:
            light, view = plan.pairs[missing[0]]
            raise DatasetError(
                f"{dataset.root}: {len(missing)} of the plan's {len(plan.pairs)} pairs have no image, e.g. "
                f"light {light.theta:g}/{light.phi:g}, view {view.theta:g}/{view.phi:g}: not a dense scan"
            )
        first = dataset.image(index[0])
        images = np.empty((len(plan.pairs), *first.shape), dtype=np.float32)
        for k in progress(range(len(plan.pairs))):
            image = first if k == 0 else dataset.image(index[k])
            if image.shape != first.shape:
                raise DatasetError(f"{dataset.root}: images differ in size: {first.shape} and {image.shape}")
            images[k] = image
        return DenseHemisphere(dataset.material, plan, images)

    def image_at(self, point: Point) -> Image:
        (k,) = point
        image: Image = self.images[k]
        return image

    def replay(self, strategy: str, n: int) -> list[int]:
        """The plan positions `strategy` chooses for n samples, in acquisition order, served from this scan."""
        sampler = sampler_for(strategy, self.plan, n)
        order: list[int] = []
        while (point := sampler.ask()) is not None:
            sampler.tell(point, self.image_at(point))
            order.append(point[0])
        return order

    def reconstruction(self, chosen: Sequence[int], method: str = DEFAULT) -> Reconstruction:
        """Every pair from the samples `chosen` (plan positions) by the reconstructor `method`."""
        return reconstruct(method, self.plan, chosen, self.images[list(chosen)])

    def interpolator(self, chosen: Sequence[int] | None = None) -> BTFInterpolator:
        if chosen is None:
            return BTFInterpolator(self.plan.pairs, self.images)
        return BTFInterpolator([self.plan.pairs[k] for k in chosen], self.images[list(chosen)])


@dataclass(frozen=True)
class SpherePixels:
    """Which pixels of a size x size sphere render show the sample lit by one light, and what they see."""

    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    lights: NDArray[np.float64]  # local light per pixel (p, 3)
    views: NDArray[np.float64]  # local view per pixel
    texel_rows: NDArray[np.intp]
    texel_cols: NDArray[np.intp]
    disk: NDArray[np.bool_]  # (size, size): inside the sphere's outline


def sphere_pixels(size: int, light: tuple[float, float], texture: tuple[int, int]) -> SpherePixels:
    if size < 8:
        raise ValueError(f"the sphere needs at least 8 pixels across, got {size}")
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(c, -c)  # y up
    disk = x * x + y * y < 1.0
    n = np.stack([x, y, np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, 1.0))], axis=-1)
    world_light = unit(np.array(light[0]), np.array(light[1]))  # about the view axis +z
    lit = disk & (n @ world_light > 0.0)
    rows, cols = np.nonzero(lit)
    normal = n[rows, cols]
    tangent = np.array([1.0, 0.0, 0.0]) - normal[:, :1] * normal
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    bitangent = np.cross(normal, tangent)
    frame = np.stack([tangent, bitangent, normal], axis=1)  # rows: the local axes in world coordinates

    def local(v: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.einsum("pij,j->pi", frame, v)
        out[:, 2] = np.maximum(out[:, 2], 0.0)
        return np.asarray(out / np.linalg.norm(out, axis=1, keepdims=True))

    h, w = texture
    texel_cols = np.round((normal[:, 0] + 1.0) / 2.0 * (w - 1)).astype(np.intp)
    texel_rows = np.round((1.0 - (normal[:, 1] + 1.0) / 2.0) * (h - 1)).astype(np.intp)
    return SpherePixels(rows, cols, local(world_light), local(np.array([0.0, 0.0, 1.0])), texel_rows, texel_cols, disk)


CHUNK = 16_384  # pixels blended at a time: a render asked to stop (`cancelled`) stops within one chunk


class RenderCancelled(RuntimeError):
    """A render stopped because its caller no longer wanted it."""


def _blend(
    px: SpherePixels,
    blend: Callable[[slice], NDArray[np.float64]],
    cancelled: Callable[[], bool] | None,
) -> Image:
    """The sphere image, each `CHUNK` of lit pixels `blend`ed in turn (the same result as all at once)."""
    out: Image | None = None
    for start in range(0, max(len(px.rows), 1), CHUNK):
        if cancelled is not None and cancelled():
            raise RenderCancelled("the render was cancelled")
        part = slice(start, start + CHUNK)
        made = blend(part)
        if out is None:
            out = np.zeros((px.disk.shape[0], px.disk.shape[1], made.shape[-1]), dtype=np.float32)
        out[px.rows[part], px.cols[part]] = made
    assert out is not None
    return out


def render_sphere(
    btf: BTFInterpolator,
    light: tuple[float, float],
    size: int | None = None,
    pixels: SpherePixels | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> Image:
    """The sphere (size x size x 3, linear) lit from `light` (theta, phi from the view), from `btf`'s samples
    (`pixels`: that light's `sphere_pixels`, if already made; `cancelled`: asked between chunks of pixels,
    True stops the render with `RenderCancelled`)."""
    texture = btf.images.shape[1:3]
    px = pixels or sphere_pixels(size or texture[0], light, texture)

    def blend(part: slice) -> NDArray[np.float64]:
        index, weight = btf.weights(px.lights[part], px.views[part])
        texels = btf.images[index, px.texel_rows[part, None], px.texel_cols[part, None]]  # (p, 9, 3)
        return np.asarray(np.einsum("pk,pkc->pc", weight, texels))

    return _blend(px, blend, cancelled)


def render_from(
    rec: Reconstruction,
    light: tuple[float, float],
    size: int | None = None,
    pixels: SpherePixels | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> Image:
    """The sphere rendered from a reconstruction: the interpolation blends its measured pairs as
    `render_sphere`; any other blends every plan pair, looking up only the texels the pixels show."""
    made = rec.chosen if isinstance(rec, Auto) else rec
    if isinstance(made, Interpolation):
        return render_sphere(made.btf(), light, size, pixels, cancelled)
    texture = made.images.shape[1:3]
    px = pixels or sphere_pixels(size or texture[0], light, texture)
    mesh = plan_mesh(made.plan)

    def blend(part: slice) -> NDArray[np.float64]:
        index, weight = mesh.weights(px.lights[part], px.views[part])
        texels = made.texels(index, px.texel_rows[part], px.texel_cols[part])  # (p, 9, c)
        return np.asarray(np.einsum("pk,pkc->pc", weight, texels))

    return _blend(px, blend, cancelled)


def masked_ssim(reference: Image, test: Image, mask: NDArray[np.bool_]) -> float:
    """SSIM of the tone-mapped luminances (white from `reference`), averaged over the pixels of `mask`."""
    y = luminance(reference)
    white = white_point(y[mask]) if mask.any() else 1.0
    _, full = structural_similarity(  # type: ignore[no-untyped-call]
        tone_map(y, white), tone_map(luminance(test), white), data_range=1.0, full=True
    )
    return float(np.asarray(full)[mask].mean()) if mask.any() else 1.0


@dataclass(frozen=True)
class SphereScore:
    sphere: float  # mean SSIM of the three renders against the dense scan's
    per_light: tuple[float, ...]
    unsampled: float  # mean 1 - SSIM of the dense images not sampled, interpolated from the samples


@dataclass(frozen=True)
class SphereReference:
    """The dense scan's renders for SCORE_LIGHTS, with their pixels and lit masks: made once, then every set
    of samples is scored against them."""

    pixels: tuple[SpherePixels, ...]
    renders: tuple[Image, ...]
    lit: tuple[NDArray[np.bool_], ...]

    @staticmethod
    def of(dense: DenseHemisphere, size: int | None = None) -> SphereReference:
        full = dense.interpolator()
        texture = dense.images.shape[1:3]
        pixels = tuple(sphere_pixels(size or texture[0], light, texture) for light in SCORE_LIGHTS)
        renders = tuple(render_sphere(full, light, pixels=px) for light, px in zip(SCORE_LIGHTS, pixels, strict=True))
        lit = []
        for px in pixels:
            mask = np.zeros(px.disk.shape, dtype=bool)
            mask[px.rows, px.cols] = True
            lit.append(mask)
        return SphereReference(pixels, renders, tuple(lit))


def score_samples(
    dense: DenseHemisphere,
    chosen: Sequence[int],
    size: int | None = None,
    reference: SphereReference | None = None,
    unsampled: bool = True,
    method: str = DEFAULT,
) -> SphereScore:
    """The sphere score of the samples `chosen` (plan positions), reconstructed by `method`, against the dense
    scan (`reference`: its renders, if already made; `size` only matters without them)."""
    if not chosen:
        raise ValueError("no samples to score")
    return score_reconstruction(
        dense, dense.reconstruction(chosen, method), reference or SphereReference.of(dense, size), unsampled
    )


def score_reconstruction(
    dense: DenseHemisphere, rec: Reconstruction, reference: SphereReference, unsampled: bool = True
) -> SphereScore:
    """The sphere score of a reconstruction of `dense` from some of its pairs (`score_samples`)."""
    per_light = [
        masked_ssim(render, render_from(rec, light, pixels=px), lit)
        for light, px, render, lit in zip(SCORE_LIGHTS, reference.pixels, reference.renders, reference.lit, strict=True)
    ]
    error = float("nan")
    if unsampled:
        told = set(rec.measured)
        rest = [k for k in range(len(dense.plan.pairs)) if k not in told]
        if rest:
            guess = rec.at(rest)
            errors = [1.0 - ssim(dense.images[k], guess[i]) for i, k in enumerate(rest)]
            error = float(np.mean(errors))
        else:
            error = 0.0
    return SphereScore(float(np.mean(per_light)), tuple(per_light), error)


def parse_light(text: str) -> tuple[float, float]:
    """'THETA,PHI' in degrees (from the view direction, about it)."""
    try:
        theta, phi = (float(p) for p in text.split(","))
        Direction(theta, phi % 360.0)
    except ValueError:
        raise ValueError(f"{text!r} is not THETA,PHI in degrees with THETA in [0, 90]") from None
    return theta, phi % 360.0


def budgets(plan: HemispherePlan, shares: Sequence[float] = (0.02, 0.05, 0.10)) -> list[int]:
    """Sample counts for shares of the plan (at least 3 each)."""
    return [max(3, round(share * len(plan.pairs))) for share in shares]


def evaluate_hemisphere(
    dense: DenseHemisphere,
    strategies: Sequence[str],
    ns: Sequence[int],
    unsampled: bool = True,
    progress: Callable[[Iterable[tuple[str, int]]], Iterable[tuple[str, int]]] = iter,
    method: str = DEFAULT,
) -> dict[str, object]:
    """Every strategy at every n: the sphere score (reconstructed by `method`), per light, the unsampled error,
    and the samples."""
    reference = SphereReference.of(dense)
    rows = []
    for strategy, n in progress([(s, n) for s in strategies for n in ns]):
        chosen = dense.replay(strategy, n)
        score = score_samples(dense, chosen, reference=reference, unsampled=unsampled, method=method)
        rows.append(
            {
                "strategy": strategy,
                "method": method,
                "n": n,
                "sphere": score.sphere,
                "per_light": list(score.per_light),
                "unsampled": score.unsampled,
                "samples": chosen,
            }
        )
    return {
        "material": dense.material,
        "plan": dense.plan.to_json(),
        "pairs": len(dense.plan.pairs),
        "method": method,
        "scores": rows,
    }


def hemisphere_table(result: dict[str, object]) -> str:
    rows = result["scores"]
    assert isinstance(rows, list)
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    ns = sorted({r["n"] for r in rows})
    at = {(r["strategy"], r["n"]): r for r in rows}
    head = ["n", "share", *(f"sphere {s}" for s in strategies), *(f"1 - SSIM unsampled {s}" for s in strategies)]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    pairs = result["pairs"]
    assert isinstance(pairs, int)
    for n in ns:
        cells = [str(n), f"{n / pairs:.1%}"]
        cells += [f"{at[(s, n)]['sphere']:.4f}" for s in strategies]
        cells += [f"{at[(s, n)]['unsampled']:.4f}" for s in strategies]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
