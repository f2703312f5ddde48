"""The simulated material classes, mirroring the paper's: resin, stainless steel, fleece, velvet.

`build(name, shape, seed)` makes a material's per-pixel maps (deterministic per name, shape and seed);
each builder states the physical picture it stands for.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from btfscan.materials.noise import fibres, gaussian_noise, smoothstep
from btfscan.materials.shading import (
    F32,
    Sheen,
    Specular,
    Surface,
    normalise,
    normals_from_height,
    tangent_frame,
)

Builder = Callable[[np.random.Generator, tuple[int, int]], Surface]

X_AXIS = np.array([1.0, 0.0, 0.0], dtype=np.float32)
Y_AXIS = np.array([0.0, 1.0, 0.0], dtype=np.float32)


def _rgb(*c: float) -> F32:
    return np.array(c, dtype=np.float32)


def tilted(normal: F32, towards: F32, tilt_deg: F32 | float) -> F32:
    """Normals leaned by tilt_deg towards the unit tangent vectors `towards`."""
    tilt = np.radians(np.asarray(tilt_deg, dtype=np.float32))[..., None]
    return normalise(normal * np.cos(tilt) + towards * np.sin(tilt))


def green_resin(rng: np.random.Generator, shape: tuple[int, int]) -> Surface:
    """Cast green resin: a smooth dielectric coat (n = 1.5) with a gently wavy surface over pigment.

    The coat's narrow GGX lobe makes the sharp highlight at the mirror direction; the waviness breaks it
    into a moving pattern; the pigment shows through with Fresnel-weighted transmission.
    """
    w = shape[1]
    wave = gaussian_noise(rng, shape, 0.05) * 0.004 * w + gaussian_noise(rng, shape, 0.012) * 0.0006 * w
    normal = normals_from_height(wave)
    mottling = 1.0 + 0.12 * gaussian_noise(rng, shape, 0.03) + 0.05 * gaussian_noise(rng, shape, 0.004)
    albedo = _rgb(0.03, 0.32, 0.12) * np.clip(mottling, 0.5, 1.5)[..., None]
    coat = Specular(f0=_rgb(0.04, 0.04, 0.04), alpha_t=0.035, alpha_b=0.035)
    return Surface(
        normal=normal,
        tangent=tangent_frame(normal, X_AXIS),
        albedo=albedo.astype(np.float32),
        coat_f0=0.04,
        speculars=(coat,),
    )


def _scratches(rng: np.random.Generator, shape: tuple[int, int], count: int) -> tuple[F32, F32, F32]:
    """Rounded grooves: (coverage 0..1, tilt of the groove wall in degrees, direction across the groove)."""
    h, w = shape
    cover = np.zeros(shape, dtype=np.float32)
    tilt = np.zeros(shape, dtype=np.float32)
    across = np.zeros((h, w, 3), dtype=np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(count):
        angle = np.pi / 2 + rng.normal(0.0, np.radians(12.0))  # mostly along y, the rolling direction
        half_len = rng.uniform(0.05, 0.3) * w
        half_width = max(rng.uniform(0.0015, 0.004) * w, 1.0)
        wall = rng.uniform(10.0, 30.0)
        wobble_k, wobble_phase = rng.uniform(20.0, 60.0) / w, rng.uniform(0, 2 * np.pi)
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        ux, uy = np.cos(angle), np.sin(angle)
        along = (xx - cx) * ux + (yy - cy) * uy
        perp = -(xx - cx) * uy + (yy - cy) * ux
        inside = (np.abs(along) < half_len) & (np.abs(perp) < half_width) & (cover == 0)
        cover[inside] = 1.0
        # the groove's walls are uneven along its length, so its glints travel along it as the angles move
        wobble = 12.0 * np.sin(along[inside] * wobble_k + wobble_phase)
        tilt[inside] = wall * (perp[inside] / half_width) + wobble
        across[inside] = (-uy, ux, 0.0)
    return cover, tilt, across


def stainless_sus2b(rng: np.random.Generator, shape: tuple[int, int]) -> Surface:
    """Cold-rolled 2B stainless steel: a rough, anisotropic metal with a rolling grain and fine scratches.

    The rough lobe changes the mean luminance slowly around the mirror direction. Polished scratch walls
    cover ~4% of the pixels, so their glints change the picture a lot and the mean hardly at all.
    """
    w = shape[1]
    grain = gaussian_noise(rng, shape, 0.03, 0.002, np.pi / 2) * 0.0002 * w
    grain += gaussian_noise(rng, shape, 0.02) * 0.002 * w
    normal = normals_from_height(grain)
    cover, tilt, across = _scratches(rng, shape, count=50)
    scratch_normal = tilted(normal, tangent_frame(normal, across + (cover == 0)[..., None] * X_AXIS), tilt)
    tone = 1.0 + 0.06 * gaussian_noise(rng, shape, 0.01)
    steel = _rgb(0.56, 0.56, 0.53)
    rough = Specular(
        f0=steel * tone[..., None], alpha_t=0.30, alpha_b=0.18, weight=(1.0 - 0.6 * cover).astype(np.float32)
    )
    polished = Specular(f0=_rgb(0.62, 0.62, 0.60), alpha_t=0.05, alpha_b=0.1, weight=cover, normal=scratch_normal)
    return Surface(
        normal=normal,
        tangent=tangent_frame(normal, X_AXIS),
        albedo=np.zeros((*shape, 3), dtype=np.float32),
        speculars=(rough, polished),
    )


def beige_fleece(rng: np.random.Generator, shape: tuple[int, int]) -> Surface:
    """Polyester fleece: a fuzzy, rough diffuse pile of beige fibres with a faint sheen.

    Oren-Nayar for the rough pile, a fibre height field that shadows and masks itself, and a wide, weak
    sheen; everything changes slowly with angle.
    """
    w = shape[1]
    felt = fibres(rng, shape, length=0.03, width=0.0025, layers=6)
    clumps = gaussian_noise(rng, shape, 0.02)
    height = (0.6 * felt + 0.4 * clumps) * 0.006 * w
    normal = normals_from_height(height)
    shade = np.clip(1.0 + 0.10 * felt + 0.06 * clumps, 0.6, 1.4)
    albedo = _rgb(0.78, 0.66, 0.50) * shade[..., None]
    gloss = Specular(f0=_rgb(0.03, 0.03, 0.03), alpha_t=0.4, alpha_b=0.4)
    return Surface(
        normal=normal,
        tangent=tangent_frame(normal, X_AXIS),
        albedo=albedo.astype(np.float32),
        oren_nayar_sigma=0.5,
        speculars=(gloss,),
        sheen=Sheen(color=_rgb(0.10, 0.09, 0.07), roughness=0.6),
        height=height.astype(np.float32),
        penumbra_deg=8.0,
    )


def black_velvet(rng: np.random.Generator, shape: tuple[int, int]) -> Surface:
    """Black velvet: a dense pile of fine fibres, dark seen from above and bright at grazing.

    The pile leans towards -x (its nap), so grazing views from +x see the fibres' sides and light up. In
    crushed patches the pile leans the other way: they glow when seen from the -x side and fall dark from
    +x, a change of the picture that moves the mean luminance far less than the grazing sheen does.
    """
    w = shape[1]
    fuzz = gaussian_noise(rng, shape, 0.0015)
    height = (0.5 * fuzz + 0.5 * gaussian_noise(rng, shape, 0.006)) * 0.0008 * w
    normal = normals_from_height(height)
    crushed = smoothstep(0.25, 0.55, gaussian_noise(rng, shape, 0.06))
    lean = 22.0 - 50.0 * crushed  # degrees towards -x; crushed patches lean 28 deg towards +x
    minus_x = tangent_frame(normal, -X_AXIS)
    pile = tilted(normal, minus_x, lean.astype(np.float32))
    strength = np.clip(1.0 + 0.25 * fuzz, 0.3, 2.0) * (1.0 - 0.35 * crushed)
    color = _rgb(0.30, 0.28, 0.31) * strength[..., None]
    return Surface(
        normal=normal,
        tangent=tangent_frame(normal, Y_AXIS),
        albedo=np.broadcast_to(_rgb(0.012, 0.011, 0.013), (*shape, 3)).copy(),
        sheen=Sheen(color=color.astype(np.float32), roughness=0.25, normal=pile),
        height=height.astype(np.float32),
    )


MATERIALS: dict[str, Builder] = {
    "green-resin": green_resin,
    "stainless-sus2b": stainless_sus2b,
    "beige-fleece": beige_fleece,
    "black-velvet": black_velvet,
}
