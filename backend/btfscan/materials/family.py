"""Random materials `random:SEED`: one draw from a documented distribution over physical parameters.

`recipe(seed)` is the draw (plain JSON: what was chosen and with which parameters); `build(recipe, rng,
shape)` makes the per-pixel maps. The same seed always gives the same recipe, and the same recipe, image
size and map seed the same maps. The distribution (every range below is sampled uniformly unless it says
log-uniform; lengths are fractions of the image width):

- kind: coat 18 %, metal 18 %, fabric 12 %, velvet 10 %, retro 8 %, pearl 12 %, mixture 22 %.
- coat: a dielectric coat (f0 0.02-0.08) over a Lambertian base; GGX alpha log-uniform 0.01-0.5 (mirror-like
  to matte), surface waviness 0-0.6 % of the width at a scale of 2-15 %.
- metal: f0 a random metal tint (value 0.35-0.95, saturation 0-0.5); alpha log-uniform 0.02-0.5; brushed
  (half of them): anisotropy 1.5-5 along a random direction with a matching grain; scratches (60 %):
  8-150 polished grooves whose walls tilt 8-35 degrees, their glints travelling along them.
- fabric: Oren-Nayar base (sigma 0.2-0.7), a felt of fibres as a height field (0.2-1 % of the width) that
  shadows and masks itself, sheen roughness 0.3-0.8 of strength 0.02-0.25, its pile leaning -30..30 degrees.
- velvet: a dark base (albedo 0.005-0.05), a strong sheen (roughness 0.15-0.45, strength 0.1-0.6) leaning
  -35..35 degrees, crushed patches (half of them) leaning the other way: bright towards grazing, either side.
- retro: a matte base with beads: a retro-reflective cone 1-12 degrees wide, peak 0.2-3, acceptance
  20-60 degrees; two in three under a clear coat (alpha 0.01-0.1).
- pearl: a dark-to-mid base under interference flakes: film thickness 250-900 nm varying by +-5..25 % over
  the sample, film index 1.4-2.4, flake normals scattered 2-20 degrees in cells of 0.3-2 %, lobe alpha
  0.03-0.3; two in three under a clear coat.
- mixture: two of the above (never mixtures) side by side in a noise mask of scale 2-20 % with soft or
  hard edges; embossed (half of them): the mask raised as a relief of 0.3-2 % of the width, with shadows.
- highlight shape, for every kind with a GGX lobe: off the mirror direction (25 %), all facets tilted
  4-20 degrees along the path's plane (a ribbed or faceted surface); doubled (20 %), a share 0.25-0.5 of
  the facets tilted 6-30 degrees the other way, so a second highlight stands apart from the first.
- base colours: a random hue, saturation 0-0.8, value log-uniform 0.02-0.8.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import replace
from typing import Any

import numpy as np

from btfscan.materials.library import X_AXIS, tilted
from btfscan.materials.noise import fibres, gaussian_noise, smoothstep
from btfscan.materials.shading import (
    F32,
    Film,
    Retro,
    Sheen,
    Specular,
    Surface,
    normalise,
    normals_from_height,
    tangent_frame,
)

PREFIX = "random:"
MAX_SEED = 2**32 - 1
KINDS = {"coat": 18, "metal": 18, "fabric": 12, "velvet": 10, "retro": 8, "pearl": 12, "mixture": 22}
Recipe = dict[str, Any]


def family_seed(name: str) -> int | None:
    """SEED of a name `random:SEED`; None if the name is not of the family; ValueError if SEED is not valid."""
    if not name.startswith(PREFIX):
        return None
    text = name[len(PREFIX) :]
    if not text.isdigit() or not text.isascii() or int(text) > MAX_SEED:
        raise ValueError(f"material {name!r}: SEED of random:SEED must be a whole number 0..{MAX_SEED}")
    return int(text)


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _colour(rng: np.random.Generator, value: tuple[float, float] = (0.02, 0.8), sat: float = 0.8) -> list[float]:
    rgb = colorsys.hsv_to_rgb(float(rng.uniform()), float(rng.uniform(0, sat)), _log_uniform(rng, *value))
    return [round(c, 5) for c in rgb]


def _highlight(rng: np.random.Generator) -> dict[str, float]:
    """Where the highlights stand: tilts along the path's plane, degrees (0: none)."""
    off = float(rng.choice([-1, 1]) * rng.uniform(4, 20)) if rng.uniform() < 0.25 else 0.0
    if rng.uniform() < 0.2:
        return {
            "tilt": off,
            "second_tilt": float(-np.sign(off or 1) * rng.uniform(6, 30)),
            "second_share": float(rng.uniform(0.25, 0.5)),
        }
    return {"tilt": off, "second_tilt": 0.0, "second_share": 0.0}


def _draw(rng: np.random.Generator, kind: str) -> Recipe:
    if kind == "coat":
        return {
            "kind": kind,
            "base": _colour(rng),
            "f0": float(rng.uniform(0.02, 0.08)),
            "alpha": _log_uniform(rng, 0.01, 0.5),
            "wave": float(rng.uniform(0, 0.006)),
            "wave_scale": float(rng.uniform(0.02, 0.15)),
            **_highlight(rng),
        }
    if kind == "metal":
        brushed = rng.uniform() < 0.5
        return {
            "kind": kind,
            "tint": _colour(rng, (0.35, 0.95), 0.5),
            "alpha": _log_uniform(rng, 0.02, 0.5),
            "anisotropy": float(rng.uniform(1.5, 5)) if brushed else 1.0,
            "brush_angle": float(rng.uniform(0, 180)),
            "scratches": int(rng.integers(8, 151)) if rng.uniform() < 0.6 else 0,
            "scratch_wall": float(rng.uniform(8, 35)),
            **_highlight(rng),
        }
    if kind == "fabric":
        return {
            "kind": kind,
            "base": _colour(rng, (0.05, 0.8)),
            "sigma": float(rng.uniform(0.2, 0.7)),
            "pile": float(rng.uniform(0.002, 0.01)),
            "sheen_roughness": float(rng.uniform(0.3, 0.8)),
            "sheen": float(rng.uniform(0.02, 0.25)),
            "lean": float(rng.uniform(-30, 30)),
        }
    if kind == "velvet":
        return {
            "kind": kind,
            "base": _colour(rng, (0.005, 0.05)),
            "sheen_colour": _colour(rng, (0.1, 0.6), 0.6),
            "sheen_roughness": float(rng.uniform(0.15, 0.45)),
            "lean": float(rng.uniform(-35, 35)),
            "crushed": bool(rng.uniform() < 0.5),
        }
    if kind == "retro":
        return {
            "kind": kind,
            "base": _colour(rng, (0.02, 0.5)),
            "retro_colour": _colour(rng, (0.2, 3.0), 0.5),
            "width": float(rng.uniform(1, 12)),
            "acceptance": float(rng.uniform(20, 60)),
            "coat_alpha": _log_uniform(rng, 0.01, 0.1) if rng.uniform() < 2 / 3 else 0.0,
        }
    if kind == "pearl":
        return {
            "kind": kind,
            "base": _colour(rng, (0.02, 0.4)),
            "thickness": float(rng.uniform(250, 900)),
            "thickness_spread": float(rng.uniform(0.05, 0.25)),
            "index": float(rng.uniform(1.4, 2.4)),
            "flake_spread": float(rng.uniform(2, 20)),
            "flake_size": float(rng.uniform(0.003, 0.02)),
            "alpha": _log_uniform(rng, 0.03, 0.3),
            "coat_alpha": _log_uniform(rng, 0.01, 0.05) if rng.uniform() < 2 / 3 else 0.0,
            **_highlight(rng),
        }
    a, b = _kinds(rng, [k for k in KINDS if k != "mixture"], 2)
    return {
        "kind": "mixture",
        "parts": [_draw(rng, a), _draw(rng, b)],
        "scale": float(rng.uniform(0.02, 0.2)),
        "edge": float(rng.uniform(0.02, 0.5)),
        "share": float(rng.uniform(0.25, 0.75)),
        "emboss": float(rng.uniform(0.003, 0.02)) if rng.uniform() < 0.5 else 0.0,
    }


def recipe(seed: int) -> Recipe:
    """The parameters of `random:SEED`, drawn from the distribution in this module's docstring."""
    rng = np.random.default_rng([seed, 0x6274_6673])  # the family's own stream: recipes never shift with maps
    (kind,) = _kinds(rng, list(KINDS), 1)
    return _draw(rng, kind)


def _kinds(rng: np.random.Generator, kinds: list[str], count: int) -> list[str]:
    """`count` kinds drawn (with repetition) by their weights in KINDS."""
    weights = np.array([KINDS[k] for k in kinds], dtype=float)
    return [str(k) for k in rng.choice(kinds, size=count, p=weights / weights.sum())]


# --- maps --------------------------------------------------------------------------------------------


class _Layer:
    """What one part contributes to a Surface; mixtures blend two of them by a mask."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.albedo = np.zeros((*shape, 3), np.float32)
        self.speculars: list[Specular] = []
        self.sheen_colour = np.zeros((*shape, 3), np.float32)
        self.sheen_normal: F32 | None = None
        self.sheen_roughness = 0.5
        self.retro: Retro | None = None
        self.height = np.zeros(shape, np.float32)
        self.sigma = 0.0
        self.coat_f0: float | None = None
        self.tangent: F32 | None = None  # the direction alpha_t runs along (brushing); +x if None


def _rgb(c: list[float]) -> F32:
    return np.array(c, dtype=np.float32)


def _facets(rng: np.random.Generator, normal: F32, r: Recipe) -> tuple[F32, F32, F32]:
    """(first facets' normals, second facets' normals, second facets' share per pixel) for the highlight shape."""
    towards = tangent_frame(normal, X_AXIS)
    first = tilted(normal, towards, r["tilt"]) if r["tilt"] else normal
    if not r["second_share"]:
        return first, first, np.zeros(normal.shape[:2], np.float32)
    # ribs across x: stripes of the second facet population, their width a few percent of the sample
    stripes = gaussian_noise(rng, normal.shape[:2], 0.01, 0.2, np.pi / 2)
    cut = float(np.quantile(stripes, 1.0 - r["second_share"]))
    share = smoothstep(cut - 0.1, cut + 0.1, stripes)
    return first, tilted(normal, towards, r["second_tilt"]), share


def _lobes(
    rng: np.random.Generator,
    normal: F32,
    r: Recipe,
    f0: F32,
    alpha: tuple[float, float],
    weight: F32 | float,
    film: Film | None = None,
) -> list[Specular]:
    """The GGX lobe of a part, split over its two facet populations when the highlight is doubled."""
    first, second, share = _facets(rng, normal, r)
    at, ab = alpha
    w = np.asarray(weight, np.float32) * np.ones(normal.shape[:2], np.float32)
    lobes = [Specular(f0=f0, alpha_t=at, alpha_b=ab, weight=w * (1 - share), normal=first, film=film)]
    if share.any():
        lobes.append(Specular(f0=f0, alpha_t=at, alpha_b=ab, weight=w * share, normal=second, film=film))
    return lobes


def _scratches(rng: np.random.Generator, shape: tuple[int, int], count: int, wall: float) -> tuple[F32, F32, F32]:
    """Polished grooves in random directions: (coverage, wall tilt in degrees, direction across the groove)."""
    h, w = shape
    cover = np.zeros(shape, np.float32)
    tilt = np.zeros(shape, np.float32)
    across = np.zeros((h, w, 3), np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    main = rng.uniform(0, np.pi)
    for _ in range(count):
        angle = main + rng.normal(0.0, np.radians(20.0))
        half_len, half_width = rng.uniform(0.05, 0.3) * w, max(rng.uniform(0.0015, 0.004) * w, 0.75)
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        ux, uy = np.cos(angle), np.sin(angle)
        along = (xx - cx) * ux + (yy - cy) * uy
        perp = -(xx - cx) * uy + (yy - cy) * ux
        inside = (np.abs(along) < half_len) & (np.abs(perp) < half_width) & (cover == 0)
        cover[inside] = 1.0
        wobble = 0.4 * wall * np.sin(along[inside] * rng.uniform(20.0, 60.0) / w + rng.uniform(0, 2 * np.pi))
        tilt[inside] = wall * (perp[inside] / half_width) + wobble
        across[inside] = (-uy, ux, 0.0)
    return cover, tilt, across


def _part(rng: np.random.Generator, r: Recipe, shape: tuple[int, int]) -> _Layer:
    w = shape[1]
    layer = _Layer(shape)
    kind = r["kind"]
    if kind == "coat":  # its waviness is too shallow to cast shadows: normals only, no height
        normal = normals_from_height((gaussian_noise(rng, shape, r["wave_scale"]) * r["wave"] * w).astype(np.float32))
        layer.albedo[:] = _rgb(r["base"]) * np.clip(1 + 0.1 * gaussian_noise(rng, shape, 0.03), 0.5, 1.5)[..., None]
        layer.coat_f0 = r["f0"]
        f0 = np.full(3, r["f0"], np.float32)
        layer.speculars = _lobes(rng, normal, r, f0, (r["alpha"], r["alpha"]), 1.0)
    elif kind == "metal":
        angle = np.radians(r["brush_angle"])
        grain = gaussian_noise(rng, shape, 0.03, 0.002, angle) * 0.0003 * w * (r["anisotropy"] > 1)
        normal = normals_from_height(grain + gaussian_noise(rng, shape, 0.02) * 0.001 * w)
        dirn = np.array([np.cos(angle), np.sin(angle), 0.0], np.float32)
        tint = _rgb(r["tint"]) * (1 + 0.05 * gaussian_noise(rng, shape, 0.01))[..., None]
        at = r["alpha"] * math.sqrt(r["anisotropy"])
        ab = r["alpha"] / math.sqrt(r["anisotropy"])
        cover = np.zeros(shape, np.float32)
        if r["scratches"]:
            cover, tilt, across = _scratches(rng, shape, r["scratches"], r["scratch_wall"])
            hint = tangent_frame(normal, across + (cover == 0)[..., None] * X_AXIS)
            layer.speculars.append(
                Specular(
                    f0=np.clip(tint * 1.1, 0, 1),
                    alpha_t=0.04,
                    alpha_b=0.08,
                    weight=cover,
                    normal=tilted(normal, hint, tilt),
                )
            )
        layer.speculars += _lobes(rng, normal, r, tint.astype(np.float32), (at, ab), 1.0 - 0.7 * cover)
        layer.tangent = dirn  # the brushing direction: the lobes' roughness is alpha_t along it
    elif kind in ("fabric", "velvet"):
        if kind == "fabric":
            felt = fibres(rng, shape, length=0.03, width=0.0025, layers=6)
            layer.height = ((0.6 * felt + 0.4 * gaussian_noise(rng, shape, 0.02)) * r["pile"] * w).astype(np.float32)
            shade = np.clip(1 + 0.1 * felt, 0.6, 1.4)
            layer.sigma = r["sigma"]
            colour = _rgb(r["base"]) * r["sheen"] / max(max(r["base"]), 1e-3)
            crushed = np.zeros(shape, np.float32)
        else:
            fuzz = gaussian_noise(rng, shape, 0.0015)
            layer.height = ((0.5 * fuzz + 0.5 * gaussian_noise(rng, shape, 0.006)) * 0.0008 * w).astype(np.float32)
            shade = np.clip(1 + 0.25 * fuzz, 0.3, 2.0)
            colour = _rgb(r["sheen_colour"])
            crushed = (
                smoothstep(0.25, 0.55, gaussian_noise(rng, shape, 0.06))
                if r["crushed"]
                else np.zeros(shape, np.float32)
            )
        normal = normals_from_height(layer.height)
        layer.albedo[:] = _rgb(r["base"]) * shade[..., None]
        lean = r["lean"] * (1 - crushed) - r["lean"] * 1.3 * crushed
        layer.sheen_normal = tilted(normal, tangent_frame(normal, -X_AXIS), lean.astype(np.float32))
        layer.sheen_colour[:] = colour * (shade * (1 - 0.35 * crushed))[..., None]
        layer.sheen_roughness = r["sheen_roughness"]
    elif kind == "retro":
        bumps = gaussian_noise(rng, shape, 0.004)
        layer.albedo[:] = _rgb(r["base"]) * np.clip(1 + 0.15 * bumps, 0.5, 1.5)[..., None]
        beads = np.clip(1 + 0.3 * bumps, 0.2, 2.0)[..., None] * _rgb(r["retro_colour"])
        layer.retro = Retro(color=beads.astype(np.float32), width_deg=r["width"], acceptance_deg=r["acceptance"])
        if r["coat_alpha"]:
            layer.coat_f0 = 0.04
            layer.speculars = [
                Specular(f0=np.full(3, 0.04, np.float32), alpha_t=r["coat_alpha"], alpha_b=r["coat_alpha"])
            ]
    elif kind == "pearl":
        layer.albedo[:] = _rgb(r["base"])
        cell = max(r["flake_size"] * w, 1.0)
        h_cells, w_cells = max(1, math.ceil(shape[0] / cell)), max(1, math.ceil(shape[1] / cell))
        jitter = rng.normal(0, np.radians(r["flake_spread"]), size=(h_cells, w_cells, 2))
        rows = (np.arange(shape[0]) / cell).astype(int).clip(0, h_cells - 1)
        cols = (np.arange(shape[1]) / cell).astype(int).clip(0, w_cells - 1)
        j = jitter[rows][:, cols]
        flakes = normalise(np.stack([np.sin(j[..., 0]), np.sin(j[..., 1]), np.ones(shape)], axis=-1))
        thickness = r["thickness"] * (1 + r["thickness_spread"] * gaussian_noise(rng, shape, 0.05))
        film = Film(thickness_nm=thickness.astype(np.float32), index=r["index"])
        layer.speculars = _lobes(rng, flakes, r, np.ones(3, np.float32), (r["alpha"], r["alpha"]), 1.0, film)
        if r["coat_alpha"]:  # a clear coat over the flakes, on the sample's own plane
            layer.coat_f0 = 0.04
            flat = np.broadcast_to(np.array([0, 0, 1], np.float32), (*shape, 3)).astype(np.float32)
            layer.speculars.append(
                Specular(f0=np.full(3, 0.04, np.float32), alpha_t=r["coat_alpha"], alpha_b=r["coat_alpha"], normal=flat)
            )
    return layer


def build(r: Recipe, rng: np.random.Generator, shape: tuple[int, int]) -> Surface:
    """The per-pixel maps of recipe `r` at `shape`, its textures drawn from `rng`."""
    if r["kind"] != "mixture":
        layers, masks = [_part(rng, r, shape)], [np.ones(shape, np.float32)]
    else:
        field = gaussian_noise(rng, shape, r["scale"])
        cut = float(np.quantile(field, 1.0 - r["share"]))
        second = smoothstep(cut - r["edge"], cut + r["edge"], field)
        layers = [_part(rng, p, shape) for p in r["parts"]]
        masks = [1.0 - second, second]
        if r["emboss"]:
            layers[1].height = layers[1].height + (second * r["emboss"] * shape[1]).astype(np.float32)
    height = sum((m * lay.height for m, lay in zip(masks, layers, strict=True)), np.zeros(shape, np.float32))
    relief = normals_from_height(height)
    speculars = []
    for m, lay in zip(masks, layers, strict=True):
        for lobe in lay.speculars:
            normal = relief if lobe.normal is None else _on_relief(lobe.normal, relief)
            speculars.append(
                Specular(
                    **{
                        **lobe.__dict__,
                        "weight": np.asarray(lobe.weight, np.float32) * m,
                        "normal": normal,
                        "frame": None,
                    }
                )
            )
    sheen_colour = sum(m[..., None] * lay.sheen_colour for m, lay in zip(masks, layers, strict=True))
    sheen = None
    if np.any(sheen_colour):
        piles = [
            lay.sheen_normal if lay.sheen_normal is not None and lay.sheen_colour.any() else relief for lay in layers
        ]
        pile = normalise(np.sum([m[..., None] * p for m, p in zip(masks, piles, strict=True)], axis=0))
        rough = max(lay.sheen_roughness for lay in layers if lay.sheen_colour.any())
        sheen = Sheen(color=np.asarray(sheen_colour, np.float32), roughness=rough, normal=_on_relief(pile, relief))
    retro = None
    for m, lay in zip(masks, layers, strict=True):
        if lay.retro is not None:
            retro = replace(lay.retro, color=(lay.retro.color * m[..., None]).astype(np.float32))
    tangent_hint = next((lay.tangent for lay in layers if lay.tangent is not None), X_AXIS)
    coats = [lay.coat_f0 for lay in layers if lay.coat_f0 is not None]
    return Surface(
        normal=relief,
        tangent=tangent_frame(relief, tangent_hint),
        albedo=np.asarray(sum(m[..., None] * lay.albedo for m, lay in zip(masks, layers, strict=True)), np.float32),
        oren_nayar_sigma=max(lay.sigma for lay in layers),
        coat_f0=max(coats) if coats else None,
        speculars=tuple(speculars),
        sheen=sheen,
        retro=retro,
        height=height if np.ptp(height) > 0.05 else None,
        penumbra_deg=6.0,
    )


def _on_relief(normal: F32, relief: F32) -> F32:
    """Normals given on a flat sample, carried onto the relief (rotate +z onto the relief's normals)."""
    if np.allclose(relief[..., 2], 1.0):
        return normal
    # a small-angle composition: add the relief's tilt to the part's own tilt
    return normalise(normal + relief - np.array([0, 0, 1], np.float32))


# --- descriptors: how far the family spans -----------------------------------------------------------


def peak_width(ts: np.ndarray, mean: np.ndarray) -> float:
    """Width (degrees) of the run of angles around the brightest one where the mean luminance stays above
    half-way between its minimum and its maximum: narrow for a mirror-like highlight, wide for a matte one."""
    half = 0.5 * (float(mean.min()) + float(mean.max()))
    top = int(np.argmax(mean))
    lo, hi = top, top
    while lo > 0 and mean[lo - 1] >= half:
        lo -= 1
    while hi < len(mean) - 1 and mean[hi + 1] >= half:
        hi += 1
    step = float(ts[1] - ts[0]) if len(ts) > 1 else 1.0
    return float(ts[hi] - ts[lo]) + step


def glint_share(luminances: np.ndarray) -> float:
    """Share of pixels that glint: at some angle brighter than GLINT times their image's median.

    `luminances` is (angles, h, w). Scratches, flakes and facets glint; a coat's highlight lights the whole
    sample at once and so does not.
    """
    median = np.median(luminances.reshape(len(luminances), -1), axis=1)[:, None, None]
    return float(np.mean(np.any(luminances > GLINT * np.maximum(median, 1e-12), axis=0)))


GLINT = 4.0
