"""Per-pixel reflectance of a flat, spatially varying material under one distant light and a distant view.

A `Surface` holds precomputed per-pixel maps; `render` turns a (light, view) pair into linear radiance for a
unit-irradiance light at normal incidence, so a white Lambertian surface lit from the normal reads 1/pi.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
Vec = NDArray[np.float64]

HORIZON_AZIMUTHS = 16
EPS = np.float32(1e-6)


@dataclass(frozen=True)
class Film:
    """A thin transparent film (interference coat, mica flake) whose reflectance depends on wavelength and angle.

    Two-beam interference: the reflection at the film's top and the one at its bottom add with the phase
    4 pi n d cos(theta_t) / lambda, so the colour shifts towards blue as the angle grows (cos theta_t falls).
    """

    thickness_nm: F32 | float  # optical film thickness d, one value or (h, w)
    index: float  # the film's refractive index n
    bottom: float = 0.5  # reflectance of the interface below the film (substrate)


@dataclass(frozen=True)
class Retro:
    """Retro-reflection (glass beads, cube corners): light returned in a narrow cone around its own direction.

    Brightest where light and view coincide, falling as a Gaussian of the angle between them; the
    efficiency halves at `acceptance_deg` of incidence, as for beads that stop catching light at an angle.
    """

    color: F32  # (3,) or (h, w, 3): peak radiance for unit irradiance at normal incidence
    width_deg: float  # angular spread of the returned cone
    acceptance_deg: float


@dataclass(frozen=True)
class Specular:
    """Anisotropic GGX lobe with Schlick Fresnel, covering the pixels where `weight` > 0."""

    f0: F32  # (3,) or (h, w, 3)
    alpha_t: F32 | float  # roughness along the tangent
    alpha_b: F32 | float  # roughness along the bitangent
    weight: F32 | float = 1.0
    normal: F32 | None = None  # per-lobe normals (h, w, 3); the surface normal if None
    frame: tuple[F32, F32] | None = field(default=None, compare=False)  # its (tangent, bitangent), by `prepared`
    film: Film | None = None  # interference reflectance instead of Schlick's


@dataclass(frozen=True)
class Sheen:
    """Charlie sheen (Estevez and Kulla 2017): retro-reflection of fibres, brightest at grazing."""

    color: F32  # (3,) or (h, w, 3)
    roughness: float
    normal: F32 | None = None  # pile direction (h, w, 3); the surface normal if None


@dataclass(frozen=True)
class Surface:
    """Per-pixel maps of one material sample, in texture space (rows y, columns x)."""

    normal: F32  # (h, w, 3) unit geometric normals
    tangent: F32  # (h, w, 3) unit tangents, orthogonal to the normals
    albedo: F32  # (h, w, 3) diffuse reflectance
    oren_nayar_sigma: float = 0.0  # 0: Lambert
    coat_f0: float | None = None  # dielectric coat over the diffuse base (resin); None for none
    speculars: tuple[Specular, ...] = ()
    sheen: Sheen | None = None
    retro: Retro | None = None
    height: F32 | None = None  # (h, w) in pixels, for self-shadowing and masking
    penumbra_deg: float = 4.0
    horizon: F32 | None = field(default=None, compare=False)  # (azimuths, h, w) horizon elevation, rad
    bitangent: F32 | None = field(default=None, compare=False)  # normal x tangent, cached by `prepared`

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.normal.shape[0]), int(self.normal.shape[1]))


def normals_from_height(height: NDArray[np.floating]) -> F32:
    """Unit normals of a periodic height field given in pixels."""
    dx = (np.roll(height, -1, axis=1) - np.roll(height, 1, axis=1)) * 0.5
    dy = (np.roll(height, -1, axis=0) - np.roll(height, 1, axis=0)) * 0.5
    n = np.stack([-dx, -dy, np.ones_like(height)], axis=-1)
    return normalise(n)


def normalise(v: NDArray[np.floating]) -> F32:
    return np.asarray(v / np.linalg.norm(v, axis=-1, keepdims=True), dtype=np.float32)


def tangent_frame(normal: F32, direction: F32 | Vec) -> F32:
    """Tangents: `direction` (per pixel or one vector) projected onto each normal's tangent plane."""
    d = np.broadcast_to(np.asarray(direction, dtype=np.float32), normal.shape)
    t = d - np.sum(d * normal, axis=-1, keepdims=True) * normal
    return normalise(t)


def lobe_frame(normal: F32, tangent_hint: F32) -> tuple[F32, F32]:
    """An orthonormal (tangent, bitangent) around `normal`, the tangent as near `tangent_hint` as it can be."""
    t = tangent_frame(normal, tangent_hint)
    return t, np.cross(normal, t).astype(np.float32)


def horizon_map(height: F32, azimuths: int = HORIZON_AZIMUTHS) -> F32:
    """Elevation (rad) of the horizon seen from each pixel towards each of `azimuths` directions."""
    h, w = height.shape
    reach = max(h, w) / 8.0
    steps = sorted({round(s) for s in np.geomspace(1.0, reach, 10)})
    out = np.empty((azimuths, h, w), dtype=np.float32)
    for i in range(azimuths):
        a = 2.0 * np.pi * i / azimuths
        best = np.zeros((h, w), dtype=np.float32)
        for s in steps:
            sx, sy = round(s * np.cos(a)), round(s * np.sin(a))
            if sx == 0 and sy == 0:
                continue
            dist = float(np.hypot(sx, sy))
            ahead = np.roll(height, (-sy, -sx), axis=(0, 1))
            np.maximum(best, (ahead - height) / dist, out=best)
        out[i] = np.arctan(best)
    return out


def prepared(surface: Surface) -> Surface:
    """The surface with what every render needs computed once: bitangents and the horizon map."""
    horizon = surface.horizon
    if surface.height is not None and horizon is None:
        horizon = horizon_map(surface.height)
    bitangent = np.cross(surface.normal, surface.tangent).astype(np.float32)
    lobes = []
    for lobe in surface.speculars:
        if lobe.normal is not None and lobe.frame is None:
            lobe = Specular(**{**lobe.__dict__, "frame": lobe_frame(lobe.normal, surface.tangent)})
        lobes.append(lobe)
    return Surface(**{**surface.__dict__, "horizon": horizon, "bitangent": bitangent, "speculars": tuple(lobes)})


def _visibility(surface: Surface, d: Vec) -> F32 | None:
    """Soft visibility of the distant direction d over the height field (1 lit, 0 occluded)."""
    if surface.horizon is None:
        return None
    n = surface.horizon.shape[0]
    elevation = np.arctan2(d[2], np.hypot(d[0], d[1]))
    azimuth = np.arctan2(d[1], d[0]) % (2.0 * np.pi)
    pos = azimuth / (2.0 * np.pi) * n
    i0 = int(np.floor(pos)) % n
    frac = np.float32(pos - np.floor(pos))
    horizon = surface.horizon[i0] * (1 - frac) + surface.horizon[(i0 + 1) % n] * frac
    soft = np.float32(np.radians(surface.penumbra_deg))
    return np.asarray(np.clip((np.float32(elevation) - horizon) / soft + 0.5, 0.0, 1.0), dtype=np.float32)


def _dot(a: F32, v: Vec) -> F32:
    return np.asarray(a @ v.astype(np.float32), dtype=np.float32)


def _schlick(f0: F32 | float, cos: F32 | float) -> F32:
    m = np.clip(1.0 - np.asarray(cos, dtype=np.float32), 0.0, 1.0)
    return np.asarray(f0 + (1.0 - np.asarray(f0, dtype=np.float32)) * (m**5), dtype=np.float32)


def _smith_lambda(cos_n: F32, cos_t: F32, cos_b: F32, at: F32 | float, ab: F32 | float) -> F32:
    tan2 = ((cos_t * at) ** 2 + (cos_b * ab) ** 2) / np.maximum(cos_n * cos_n, EPS)
    return np.asarray((np.sqrt(1.0 + tan2) - 1.0) * 0.5, dtype=np.float32)


def _specular(lobe: Specular, n: F32, t: F32, b: F32, light: Vec, view: Vec, half: Vec) -> F32:
    nl, nv, nh = _dot(n, light), _dot(n, view), _dot(n, half)
    ht, hb = _dot(t, half), _dot(b, half)
    at, ab = lobe.alpha_t, lobe.alpha_b
    denom = (ht / at) ** 2 + (hb / ab) ** 2 + nh * nh
    d = 1.0 / (np.pi * at * ab * denom * denom)
    lam_l = _smith_lambda(nl, _dot(t, light), _dot(b, light), at, ab)
    lam_v = _smith_lambda(nv, _dot(t, view), _dot(b, view), at, ab)
    g = 1.0 / (1.0 + lam_l + lam_v)
    front = (nl > 0) & (nv > 0) & (nh > 0)
    # radiance = f * cos(theta_l); the cosine cancels one factor of the microfacet denominator
    scalar = np.where(front, d * g / (4.0 * np.maximum(nv, EPS)), 0.0).astype(np.float32)
    cos_vh = float(np.dot(view, half))
    fresnel = _schlick(lobe.f0, cos_vh) if lobe.film is None else lobe.f0 * _film(lobe.film, cos_vh)
    out = scalar[..., None] * fresnel * np.asarray(lobe.weight, dtype=np.float32)[..., None]
    return np.asarray(out, dtype=np.float32)


WAVELENGTHS_NM = np.array([610.0, 550.0, 465.0], dtype=np.float32)  # dominant R, G, B of Rec. 709 primaries


def _film(film: Film, cos_i: float) -> F32:
    """Two-beam interference reflectance (..., 3) of a thin film lit at incidence cos_i."""
    n = film.index
    cos_t = np.sqrt(max(1.0 - (1.0 - cos_i * cos_i) / (n * n), 0.0))
    top = float(_schlick(((n - 1.0) / (n + 1.0)) ** 2, cos_i))
    bottom = film.bottom
    phase = 4.0 * np.pi * n * np.asarray(film.thickness_nm, dtype=np.float32)[..., None] * cos_t / WAVELENGTHS_NM
    amplitude = 2.0 * np.sqrt(top * bottom * (1.0 - top) ** 2)
    reflectance = top + (1.0 - top) ** 2 * bottom + amplitude * np.cos(phase)
    return np.asarray(np.clip(reflectance, 0.0, 1.0), dtype=np.float32)


def _retro(retro: Retro, light: Vec, view: Vec, nl: F32) -> F32:
    gamma = np.degrees(np.arccos(np.clip(float(np.dot(light, view)), -1.0, 1.0)))
    cone = np.float32(np.exp(-0.5 * (gamma / retro.width_deg) ** 2))
    incidence = np.degrees(np.arccos(np.clip(nl, 0.0, 1.0)))
    accept = 1.0 / (1.0 + (incidence / retro.acceptance_deg) ** 4)
    scale = np.maximum(nl, 0.0) * accept * cone
    return np.asarray(scale[..., None] * retro.color, dtype=np.float32)


def _oren_nayar(light: Vec, view: Vec, nl: F32, nv: F32, sigma: float) -> F32:
    """Qualitative Oren-Nayar factor (A + B max(0, cos dphi) sin(alpha) tan(beta)); 1 is Lambert."""
    s2 = sigma * sigma
    a = 1.0 - 0.5 * s2 / (s2 + 0.33)
    b = 0.45 * s2 / (s2 + 0.09)
    cl, cv = np.clip(nl, EPS, 1.0), np.clip(nv, EPS, 1.0)
    sl, sv = np.sqrt(1.0 - cl * cl), np.sqrt(1.0 - cv * cv)
    # the tangent-plane projections of l and v have lengths sl, sv and dot product l.v - nl nv
    cos_dphi = (np.float32(np.dot(light, view)) - cl * cv) / np.maximum(sl * sv, EPS)
    # alpha = max(theta_l, theta_v), beta = min(...): the larger angle has the smaller cosine
    light_larger = cl < cv
    sin_alpha = np.where(light_larger, sl, sv)
    tan_beta = np.where(light_larger, sv / cv, sl / cl)
    return np.asarray(a + b * np.maximum(cos_dphi, 0.0) * sin_alpha * tan_beta, dtype=np.float32)


def _sheen(sheen: Sheen, n: F32, light: Vec, view: Vec, half: Vec, nl: F32, nv: F32) -> F32:
    pile = n if sheen.normal is None else sheen.normal
    cos_h = np.clip(_dot(pile, half), -1.0, 1.0)
    sin_h = np.sqrt(np.maximum(1.0 - cos_h * cos_h, 0.0))
    inv_r = 1.0 / sheen.roughness
    d = (2.0 + inv_r) * sin_h**inv_r / (2.0 * np.pi)
    cl, cv = np.maximum(nl, 0.0), np.maximum(nv, 0.0)
    vis = 1.0 / (4.0 * np.maximum(cl + cv - cl * cv, EPS))
    return np.asarray((d * vis * cl)[..., None] * sheen.color, dtype=np.float32)


def render(surface: Surface, light: Vec, view: Vec) -> F32:
    """Linear RGB radiance (h, w, 3) float32 of the surface lit from `light`, seen from `view` (unit vectors)."""
    n = surface.normal
    half = light + view
    half = half / np.linalg.norm(half)
    nl, nv = _dot(n, light), _dot(n, view)
    lit = np.maximum(nl, 0.0)
    diffuse_scale = lit / np.float32(np.pi)
    if surface.oren_nayar_sigma > 0:
        diffuse_scale = diffuse_scale * _oren_nayar(light, view, nl, nv, surface.oren_nayar_sigma)
    if surface.coat_f0 is not None:
        # light refracts into the coat and out again: both crossings lose their Fresnel reflection
        transmit = (1.0 - _schlick(surface.coat_f0, lit)) * (1.0 - _schlick(surface.coat_f0, np.maximum(nv, 0)))
        diffuse_scale = diffuse_scale * transmit
    out = surface.albedo * diffuse_scale[..., None]
    bitangent = np.cross(n, surface.tangent) if surface.bitangent is None else surface.bitangent
    for lobe in surface.speculars:
        if lobe.normal is None:
            out += _specular(lobe, n, surface.tangent, bitangent, light, view, half)
        else:  # its own normals need their own frame, the tangent kept as close to the surface's as it can be
            t, b = lobe.frame if lobe.frame is not None else lobe_frame(lobe.normal, surface.tangent)
            out += _specular(lobe, lobe.normal, t, b, light, view, half)
    if surface.sheen is not None:
        out += _sheen(surface.sheen, n, light, view, half, nl, nv)
    if surface.retro is not None:
        out += _retro(surface.retro, light, view, nl)
    shadow = _visibility(surface, light)
    mask = _visibility(surface, view)
    if shadow is not None and mask is not None:
        out *= (shadow * mask)[..., None]
    out *= (nv > 0)[..., None]
    return np.asarray(np.maximum(out, 0.0), dtype=np.float32)
