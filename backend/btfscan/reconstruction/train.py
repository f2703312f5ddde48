"""Training the prior from the random family's design seeds: dense renders, texel curves, principal components.

For each seed: the material `random:SEED` rendered at every pair of the plan (luminance, SIZE px), TEXELS
texels drawn (a fixed generator per seed), each texel's curve over the pairs encoded as the fit encodes it
(`prior.encode`, its mean as the scale). Over all curves: the mean curve, and the first K principal
components by a randomised SVD (Halko et al. 2011, a fixed generator), with each component's variance. The
same seeds, size and library versions give the same file (the checksum in its provenance file says so).
"""

from __future__ import annotations

import importlib.metadata
import platform
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import NDArray

from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance
from btfscan.materials import Material
from btfscan.materials.family import recipe
from btfscan.reconstruction.prior import Prior, encode

DESIGN_SEEDS = range(0, 200)  # the report seeds are 1000-1199: never trained on
SIZE = 32
TEXELS = 96
COMPONENTS = 48
OVERSAMPLE = 16
POWER_STEPS = 3


def kind_of(seed: int) -> str:
    return str(recipe(seed)["kind"])


def curves(task: tuple[int, str, int, int]) -> NDArray[np.float32]:
    """One seed's TEXELS encoded texel curves over the plan's pairs (texels, pairs)."""
    seed, plan, size, texels = task
    hemisphere = HemispherePlan.of(plan)
    m = Material(f"random:{seed}", size)
    y = np.stack([luminance(m.render(light, view)) for light, view in hemisphere.pairs]).reshape(
        len(hemisphere.pairs), -1
    )
    pick = np.random.default_rng(seed).choice(y.shape[1], size=min(texels, y.shape[1]), replace=False)
    chosen = y[:, pick].T.astype(np.float64)  # (texels, pairs)
    scale = np.maximum(chosen.mean(axis=1, keepdims=True), 1e-8)
    return encode(chosen, scale)


def components(z: NDArray[np.float32], k: int) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """The mean (pairs,), the first k principal directions (pairs, k) and their variances (k,) of rows z."""
    mean = z.mean(axis=0, dtype=np.float64)
    x = (z - mean).astype(np.float64)
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(x.T @ rng.standard_normal((x.shape[0], k + OVERSAMPLE)))  # (pairs, k + o)
    for _ in range(POWER_STEPS):
        q, _ = np.linalg.qr(x.T @ (x @ q))
    _, s, vt = np.linalg.svd(x @ q, full_matrices=False)
    basis = (q @ vt.T)[:, :k]
    basis *= np.sign(basis[np.argmax(np.abs(basis), axis=0), np.arange(k)])  # a fixed sign per component
    variance = s[:k] ** 2 / max(len(x) - 1, 1)
    return mean.astype(np.float32), basis.astype(np.float32), variance.astype(np.float32)


def train(
    seeds: Sequence[int],
    plan: str = "ubo81",
    size: int = SIZE,
    texels: int = TEXELS,
    k: int = COMPONENTS,
    jobs: int = 1,
    progress: Callable[[Iterable[NDArray[np.float32]]], Iterable[NDArray[np.float32]]] = iter,
    rendered: dict[int, NDArray[np.float32]] | None = None,
) -> Prior:
    """The prior of `seeds` (`rendered`: curves already made, by seed, reused and filled in)."""
    done = rendered if rendered is not None else {}
    todo = [s for s in seeds if s not in done]
    tasks = [(s, plan, size, texels) for s in todo]
    if jobs <= 1:
        for s, c in zip(todo, progress(Sized(map(curves, tasks), len(tasks))), strict=True):
            done[s] = c
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            made = Sized(pool.map(curves, tasks, chunksize=1), len(tasks))
            for s, c in zip(todo, progress(made), strict=True):
                done[s] = c
    z = np.concatenate([done[s] for s in seeds])
    mean, basis, variance = components(z, k)
    hemisphere = HemispherePlan.of(plan)
    pairs = np.array([(lt.theta, lt.phi, v.theta, v.phi) for lt, v in hemisphere.pairs], dtype=np.float64)
    return Prior(pairs, mean, basis, variance, {})


class Sized(Iterable[NDArray[np.float32]]):
    """Results as they arrive, with their count known (a progress bar shows them one by one)."""

    def __init__(self, items: Iterator[NDArray[np.float32]], count: int) -> None:
        self.items, self.count = items, count

    def __iter__(self) -> Iterator[NDArray[np.float32]]:
        return self.items

    def __len__(self) -> int:
        return self.count


def provenance(command: str, seeds: Sequence[int], plan: str, size: int, texels: int, k: int) -> dict[str, Any]:
    """What the provenance file records besides the checksum: how to make the file again."""
    libraries = {name: importlib.metadata.version(name) for name in ("numpy", "scipy", "btfscan")}
    return {
        "name": f"prior-{plan}",
        "command": command,
        "plan": f"{plan} x {plan}",
        "seeds": _ranges(seeds),
        "size": size,
        "texels_per_seed": texels,
        "components": k,
        "python": platform.python_version(),
        "libraries": libraries,
        "platform": sys.platform,
    }


def _ranges(seeds: Sequence[int]) -> str:
    """'0:199' or '0:9,12': the seeds as the command line takes them."""
    out: list[str] = []
    ordered = sorted(set(seeds))
    start = prev = ordered[0]
    for s in [*ordered[1:], None]:
        if s is not None and s == prev + 1:
            prev = s
            continue
        out.append(f"{start}:{prev}" if prev > start else str(start))
        if s is not None:
            start = prev = s
    return ",".join(out)
