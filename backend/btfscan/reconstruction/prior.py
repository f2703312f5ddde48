"""A learned prior: what a texel's reflectance over every pair of a plan looks like, and the fit of one scan.

The artefact (`Prior`, one .npz beside a provenance .json) holds, for the pairs of one plan (ubo81 x ubo81):
a mean curve and K basis curves (principal components), each with its variance over the training texels, of
the encoded reflectance z = log(y / s + EPSILON), y a texel's value at every pair, s its mean. The encoding
makes texels that differ only in albedo one curve (a shift of z by the log of the ratio) and keeps a dark
pair's error as large as a bright one's, which is what a tone-mapped render shows.

Fit (`PriorFit`), for one scan from its measured pairs m, per texel and channel column:

1. s = the column's mean over m; z_m = log(y_m / s + EPSILON).
2. Bayesian ridge with a free offset: z = mu + a + B c, c ~ N(c_bar, diag(var) / alpha), where c_bar is the
   same fit to the mean of all columns (the material's shared lobe shape; `alpha` pulls texels towards it).
   alpha (and the mean curve's own) is chosen from ALPHAS by leave-one-out cross-validation over the measured
   pairs, in closed form (a linear smoother's residual over 1 - its leverage): nothing is tuned per scan by hand.
3. Every pair: z = mu + a + B c, plus the fit's residuals at the measured pairs blended to the others with
   the renderer's barycentric weights, so a measured pair comes back exactly as measured.
4. y = s (exp(z) - EPSILON), at least 0.

The uncertainty at a pair is the posterior standard deviation of its encoded value (in log units: a relative
error), sigma * sqrt(b^T (A^T A + R)^-1 b), with sigma from the leave-one-out residuals; 0 where measured.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache, cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from btfscan.hemisphere import HemispherePlan
from btfscan.reconstruction.base import Reconstruction, ReconstructionError, Stack, keep_measured
from btfscan.reconstruction.interpolate import BTFInterpolator

FORMAT = "btfscan-prior"
VERSION = 1
EPSILON = 0.05  # of the texel's mean: the encoding is log-like above it, linear below (no log of 0)
ALPHAS = tuple(float(a) for a in np.logspace(-4, 1, 11))  # prior strengths tried per scan by leave-one-out
SHIPPED = "prior-ubo81"
FLOOR = 1e-8  # a column's scale below this is black: reconstructed as black
ALPHA_COLUMNS = 4096  # columns the leave-one-out choice of alpha looks at (evenly spaced): one alpha per scan


class PriorError(ReconstructionError):
    """A prior file that cannot be used, or a plan it does not cover."""


@dataclass(frozen=True)
class Prior:
    pairs: NDArray[np.float64]  # (P, 4): theta_l, phi_l, theta_v, phi_v in degrees, the plan's order
    mean: NDArray[np.float32]  # (P,)
    basis: NDArray[np.float32]  # (P, K)
    variance: NDArray[np.float32]  # (K,): of each coefficient over the training texels
    meta: dict[str, Any]  # what made it (the provenance file's content)

    @property
    def components(self) -> int:
        return int(self.basis.shape[1])

    @property
    def version(self) -> str:
        return f"{self.meta.get('name', '?')}@{self.meta.get('checksum', '?')[:12]}"

    def save(self, path: Path, meta: dict[str, Any]) -> None:
        """The .npz (arrays only) and beside it the .json: `meta` plus the checksum of the .npz."""
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, pairs=self.pairs, mean=self.mean, basis=self.basis, variance=self.variance)
        record = {"format": FORMAT, "version": VERSION, **meta, "checksum": sha256(path)}
        path.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")

    @staticmethod
    def load(path: Path) -> Prior:
        """Read a prior and check it against its provenance file; PriorError naming what is wrong."""
        side = path.with_suffix(".json")
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise PriorError(f"{side}: the prior's provenance file cannot be read ({e})") from e
        if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise PriorError(f"{side}: not a {FORMAT} version {VERSION} provenance file")
        try:
            digest = sha256(path)
        except OSError as e:
            raise PriorError(f"{path}: cannot be read ({e})") from e
        if digest != meta.get("checksum"):
            raise PriorError(f"{path}: its checksum {digest[:12]} is not the {str(meta.get('checksum'))[:12]} recorded")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("pairs", "mean", "basis", "variance")}
        except (OSError, ValueError, KeyError) as e:
            raise PriorError(f"{path}: not a prior ({e})") from e
        p, k = arrays["basis"].shape
        if arrays["pairs"].shape != (p, 4) or arrays["mean"].shape != (p,) or arrays["variance"].shape != (k,):
            raise PriorError(f"{path}: its arrays do not agree in size")
        return Prior(
            arrays["pairs"].astype(np.float64),
            arrays["mean"].astype(np.float32),
            arrays["basis"].astype(np.float32),
            arrays["variance"].astype(np.float32),
            meta,
        )

    def rows_for(self, plan: HemispherePlan) -> NDArray[np.intp]:
        """The prior's row of each of the plan's pairs; PriorError if the plan has a pair the prior lacks."""
        index = {_key(row): k for k, row in enumerate(self.pairs)}
        rows = []
        for light, view in plan.pairs:
            k = index.get(_key((light.theta, light.phi, view.theta, view.phi)))
            if k is None:
                raise PriorError(
                    f"the prior {self.version} covers {len(self.pairs)} pairs of {self.meta.get('plan', '?')}; "
                    f"this plan's pair light {light.theta:g}/{light.phi:g}, view {view.theta:g}/{view.phi:g} "
                    "is not one of them"
                )
            rows.append(k)
        return np.array(rows, dtype=np.intp)


def _key(row: Any) -> tuple[float, ...]:
    return tuple(round(float(x), 6) for x in row)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def shipped_path() -> Path:
    return Path(str(resources.files("btfscan.reconstruction") / "data" / f"{SHIPPED}.npz"))


@cache
def shipped() -> Prior:
    """The prior shipped with the package (`make prior` rebuilds it), loaded once."""
    return Prior.load(shipped_path())


def encode(y: NDArray[np.floating[Any]], scale: NDArray[np.floating[Any]]) -> NDArray[np.float32]:
    return np.asarray(np.log(np.maximum(y, 0.0) / scale + EPSILON), dtype=np.float32)


def decode(z: NDArray[np.floating[Any]], scale: NDArray[np.floating[Any]]) -> NDArray[np.float32]:
    return np.asarray(np.maximum(scale * (np.exp(z) - EPSILON), 0.0), dtype=np.float32)


@dataclass(frozen=True)
class Ridge:
    """The fit's linear algebra for one set of measured rows: design A = [1, B_m] and its regulariser."""

    design: NDArray[np.float64]  # (n, K + 1)
    penalty: NDArray[np.float64]  # (K + 1,): 0 for the offset, 1 / variance for each component

    def solve(self, alpha: float, target: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Coefficients (K + 1, cols) and the inverse (A^T A + alpha R)^-1."""
        a = self.design
        inverse = np.asarray(np.linalg.inv(a.T @ a + np.diag(alpha * self.penalty)), dtype=np.float64)
        return inverse @ (a.T @ target), inverse

    def loo(self, alpha: float, target: NDArray[np.float64]) -> float:
        """Mean squared leave-one-out residual (closed form: residual / (1 - leverage))."""
        coef, inverse = self.solve(alpha, target)
        leverage = np.einsum("ik,kl,il->i", self.design, inverse, self.design)
        residual = (target - self.design @ coef) / np.maximum(1.0 - leverage, 1e-6)[:, None]
        return float(np.mean(residual**2))


@dataclass(frozen=True)
class Fitted:
    """One scan's fit: coefficients (K + 1, columns), each column's scale, the residuals at the measured pairs
    (n, columns) and the prior's mean at every plan pair; columns are the image's (h, w, c) flattened."""

    coef: NDArray[np.float64]
    scale: NDArray[np.float64]
    residual: NDArray[np.float64]
    mu: NDArray[np.float64]
    shape: tuple[int, ...]


class PriorFit(Reconstruction):
    """Every pair from the measured ones with the learned prior (module docstring)."""

    method = "prior"

    def __init__(self, plan: HemispherePlan, measured: Any, images: Stack, prior: Prior | None = None) -> None:
        super().__init__(plan, measured, images)
        self.prior = prior or shipped()
        self.rows = self.prior.rows_for(plan)
        b = self.prior.basis[self.rows].astype(np.float64)
        m = list(self.measured)
        self.ridge = Ridge(
            np.concatenate([np.ones((len(m), 1)), b[m]], axis=1),
            np.concatenate([[0.0], 1.0 / np.maximum(self.prior.variance.astype(np.float64), 1e-12)]),
        )
        self.alpha = ALPHAS[0]
        self.sigma = 0.0

    @cached_property
    def fitted(self) -> Fitted:
        """The fit to the measured images (one channel of a grey scan)."""
        images = self.images[..., :1] if self.grey else self.images
        n = len(self.measured)
        columns = np.asarray(images, dtype=np.float64).reshape(n, -1)
        scale = np.maximum(columns.mean(axis=0), FLOOR)
        z = encode(columns, scale).astype(np.float64)
        mu = self.prior.mean[self.rows].astype(np.float64)
        target = z - mu[list(self.measured), None]
        curve = target.mean(axis=1, keepdims=True)
        shared_alpha = min(ALPHAS, key=lambda alpha: self.ridge.loo(alpha, curve))
        shared, _ = self.ridge.solve(shared_alpha, curve)
        own = target - self.ridge.design @ shared  # what each column departs from the material's shape
        probe = own[:, :: max(1, own.shape[1] // ALPHA_COLUMNS)]  # alpha is one for the scan: from a sample
        errors = [self.ridge.loo(alpha, probe) for alpha in ALPHAS]
        self.alpha = ALPHAS[int(np.argmin(errors))]
        self.sigma = float(np.sqrt(min(errors)))
        coef, self._inverse = self.ridge.solve(self.alpha, own)
        coef += shared
        residual = target - self.ridge.design @ coef  # at the measured pairs, blended to the others
        return Fitted(coef, scale, residual, mu, images.shape[1:])

    def _predict(self, images: Stack, at: list[int] | None = None) -> Stack:
        fit = self.fitted
        wanted = list(range(len(self.plan.pairs))) if at is None else at
        basis = self.prior.basis[self.rows[wanted]]
        blend_index, blend_weight = self._blend(wanted)
        out = np.empty((len(wanted), fit.coef.shape[1]), dtype=np.float32)
        for s in range(0, len(out), 512):
            rows = slice(s, s + 512)
            zz = fit.mu[wanted][rows, None] + fit.coef[0] + basis[rows].astype(np.float64) @ fit.coef[1:]
            zz += np.einsum("qk,qkc->qc", blend_weight[rows], fit.residual[blend_index[rows]])
            out[rows] = decode(zz, fit.scale)
        shaped = out.reshape(len(wanted), *fit.shape)
        return keep_measured(shaped, wanted, self.measured, images)

    def texels(self, pairs: NDArray[np.intp], rows: NDArray[np.intp], cols: NDArray[np.intp]) -> Stack:
        """The image values (q, m, channels) at plan pairs (q, m) of texels (rows[q], cols[q]), from the fit's
        coefficients (no pair's whole image is made: what a sphere render needs)."""
        fit = self.fitted
        _, w, c = fit.shape
        channels = self.images.shape[-1]
        blend_index, blend_weight = self._blend_all
        where = np.full(len(self.plan.pairs), -1, dtype=np.intp)
        where[list(self.measured)] = np.arange(len(self.measured))
        out = np.empty((*pairs.shape, c), dtype=np.float32)
        b = self.prior.basis[self.rows].astype(np.float64)
        for s in range(0, len(pairs), 4096):
            q = slice(s, s + 4096)
            k = pairs[q]  # (p, m)
            col = ((rows[q] * w + cols[q]) * c)[:, None] + np.arange(c)  # (p, c)
            coef = fit.coef[:, col]  # (K + 1, p, c)
            z = fit.mu[k][..., None] + coef[0][:, None, :] + np.einsum("pmk,kpc->pmc", b[k], coef[1:])
            near = blend_index[k]  # (p, m, 9)
            z += np.einsum("pmj,pmjc->pmc", blend_weight[k], fit.residual[near[..., None], col[:, None, None, :]])
            value = decode(z, fit.scale[col][:, None, :])
            told = where[k] >= 0
            if told.any():  # a measured pair's texel as measured
                pi, mi = np.nonzero(told)
                flat = np.asarray(self.images[..., :c]).reshape(len(self.measured), -1)
                value[pi, mi] = flat[where[k][pi, mi][:, None], col[pi]]
            out[q] = value
        return np.broadcast_to(out, (*pairs.shape, channels)) if c != channels else out

    @cached_property
    def _blend_all(self) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        return self._blend(list(range(len(self.plan.pairs))))

    def _blend(self, wanted: list[int]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Each wanted plan pair's barycentric weights over the measured pairs (the renderer's blend)."""
        m = self.measured
        sparse = BTFInterpolator([self.plan.pairs[k] for k in m], np.zeros((len(m), 1, 1, 1), dtype=np.float32))
        return sparse.weights(self.plan.light_vectors[wanted], self.plan.view_vectors[wanted])

    @cached_property
    def _variance(self) -> NDArray[np.float64]:
        _ = self.fitted  # sets alpha, sigma and the inverse
        b = np.concatenate([np.ones((len(self.rows), 1)), self.prior.basis[self.rows].astype(np.float64)], axis=1)
        return np.asarray(np.einsum("pk,kl,pl->p", b, self._inverse, b))

    def uncertainty(self) -> NDArray[np.float64]:
        out = self.sigma * np.sqrt(np.maximum(self._variance, 0.0))
        out[list(self.measured)] = 0.0
        return np.asarray(out)
