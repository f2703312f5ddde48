"""The strategies against each other and against a greedy oracle, over many materials.

For each material: its dense in-plane scan (rendered once, kept as luminance in a cache folder), then the
cylinder SSIM of uniform, paper and adaptive at every n, and of the oracle: a sampler that knows the dense
scan and adds, each step, the sample that raises the cylinder's SSIM most (greedy, so one run gives every
n). Everything a strategy or the score looks at is luminance (the samplers compare luminance, the score is
SSIM of tone-mapped luminance, and interpolation is linear), so the cache keeps Y alone.

`Cylinder` evaluates the score column by column: SSIM's windows are 7 columns wide, so a sample added
between two others changes only the windows over the columns it brackets, and the oracle re-scores just
those. Its SSIM equals scikit-image's `structural_similarity` (7 x 7 uniform windows, sample covariance,
data_range 1, borders cropped) to rounding; a test holds it to that.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from btfscan.dataset import DenseScan
from btfscan.evaluation.cylinder import DEFAULT_WIDTH, column_angles
from btfscan.evaluation.experiment import plan
from btfscan.evaluation.sphere import DenseHemisphere, SphereReference, score_reconstruction
from btfscan.geometry import InPlanePath
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance, tone_map, white_point
from btfscan.materials import Material
from btfscan.materials.family import peak_width
from btfscan.plots import write_curves
from btfscan.reconstruction.base import Reconstruction
from btfscan.reconstruction.methods import Auto
from btfscan.reconstruction.quality import MIN_SAMPLES, estimate, thumbnail
from btfscan.sampling.hemisphere import UniformHemisphere

PATH = InPlanePath()
STRATEGIES = ("uniform", "paper", "adaptive")
WIN = 7  # scikit-image's default window
C1, C2 = 0.01**2, 0.03**2
COV_NORM = WIN * WIN / (WIN * WIN - 1.0)  # sample covariance, as scikit-image
GAP_FLOOR = 0.001  # materials whose oracle gains less than this over uniform carry no gap share
LOSS_TOLERANCE = 0.002  # adaptive "loses" where it is below max(uniform, paper) by more than this
UNTIL_TARGETS = (0.95, 0.98)  # the quality targets of the stop-when-good-enough scans
BATCH = 16  # the worker's batch (rig.travel.BATCH, a layer above; a test holds them equal)

Array = NDArray[np.float64]
R = TypeVar("R")


@dataclass
class Counted(Generic[R]):
    """Results as they arrive, with how many there will be: a progress bar can show both without waiting."""

    results: Iterator[R]
    count: int

    def __iter__(self) -> Iterator[R]:
        return self.results

    def __len__(self) -> int:
        return self.count


def _box_rows(a: Array) -> Array:
    """Sums over WIN rows for every window that fits (centred on rows WIN // 2 .. h - WIN // 2 - 1)."""
    c = np.concatenate([np.zeros((1, *a.shape[1:])), np.cumsum(a, axis=0)])
    return np.asarray(c[WIN:] - c[:-WIN])


def _box(a: Array) -> Array:
    """Means over every WIN x WIN window that fits."""
    rows = _box_rows(a)
    c = np.concatenate([np.zeros((rows.shape[0], 1)), np.cumsum(rows, axis=1)], axis=1)
    return np.asarray((c[:, WIN:] - c[:, :-WIN]) / (WIN * WIN))


class Cylinder:
    """The cylinder of one dense scan and the SSIM of any subset of its samples, by columns.

    Parameters
    ----------
    path
        The dense scan's path; its grid points are the sample indices 0..steps.
    y
        Linear luminance of every grid point, (steps + 1, h, w).
    width
        Columns of the cylinder.
    """

    def __init__(self, path: InPlanePath, y: NDArray[np.floating], width: int = DEFAULT_WIDTH) -> None:
        if y.shape[1] < WIN or width < WIN:
            raise ValueError(f"the cylinder needs at least {WIN} rows and columns")
        self.path = path
        self.ts = np.array([path.axis.value(k) for k in range(path.axis.steps + 1)])
        self.beta = column_angles(path, width)
        u = np.round((self.beta - path.start) / (path.stop - path.start) * (y.shape[2] - 1)).astype(int)
        self.columns = np.asarray(y[:, :, u], dtype=np.float64)  # (samples, h, width): what each column shows
        reference = self.render(list(range(len(self.ts))))
        self.white = white_point(reference)
        self.ref = tone_map(reference, self.white).astype(np.float64)
        self.ref_mean = _box(self.ref)
        self.ref_var = COV_NORM * (_box(self.ref * self.ref) - self.ref_mean**2)
        self.windows = self.ref_mean.size

    def render(self, chosen: Sequence[int], lo: int = 0, hi: int | None = None) -> Array:
        """Linear luminance of cylinder columns lo..hi-1 from the samples `chosen` (indices, any order)."""
        hi = len(self.beta) if hi is None else hi
        ks = np.array(sorted(chosen))
        tc = self.ts[ks]
        beta = self.beta[lo:hi]
        i = np.searchsorted(tc, beta, side="right")  # tc[i - 1] <= beta < tc[i]
        left, right = ks[np.clip(i - 1, 0, len(ks) - 1)], ks[np.clip(i, 0, len(ks) - 1)]
        span = tc[np.clip(i, 0, len(ks) - 1)] - tc[np.clip(i - 1, 0, len(ks) - 1)]
        w = np.where(span > 0, (beta - self.ts[left]) / np.where(span > 0, span, 1.0), 0.0)
        cols = np.arange(lo, hi)
        a = self.columns[left, :, cols].T  # (h, columns)
        b = self.columns[right, :, cols].T
        return np.asarray((1.0 - w) * a + w * b)

    def window_sums(self, test: Array, lo: int) -> Array:
        """SSIM summed down each window column, for the windows that fit in test columns lo.. (tone-mapped)."""
        j0, j1 = lo, lo + test.shape[1] - WIN + 1  # window indices (left edges) covered
        mx, vx = self.ref_mean[:, j0:j1], self.ref_var[:, j0:j1]
        ref = self.ref[:, lo : lo + test.shape[1]]
        my = _box(test)
        vy = COV_NORM * (_box(test * test) - my * my)
        vxy = COV_NORM * (_box(ref * test) - mx * my)
        s = ((2 * mx * my + C1) * (2 * vxy + C2)) / ((mx * mx + my * my + C1) * (vx + vy + C2))
        return np.asarray(s.sum(axis=0))

    def ssim(self, chosen: Sequence[int]) -> float:
        """The cylinder SSIM of the samples `chosen` against the dense reference."""
        test = tone_map(self.render(chosen), self.white).astype(np.float64)
        return float(self.window_sums(test, 0).sum() / self.windows)

    def oracle(self, n: int) -> list[int]:
        """The greedy oracle's samples in the order it adds them, up to n: each is the one that raises SSIM
        most given those before (ties: the smallest index)."""
        width = len(self.beta)
        chosen: list[int] = []
        current = np.zeros((self.ref.shape[0], width))  # tone-mapped test cylinder
        sums = np.zeros(width - WIN + 1)  # per window column, for `current`
        gains: dict[tuple[int, int], tuple[float, int]] = {}  # gap (a, b) of chosen indices: best (gain, k)
        steps = len(self.ts) - 1
        while len(chosen) < min(n, steps + 1):
            gaps = self._gaps(chosen, steps)
            best: tuple[float, int] | None = None
            for gap in gaps:
                if gap not in gains:
                    gains[gap] = self._best_in(gap, chosen, current, sums)
                g = gains[gap]
                if g[1] >= 0 and (best is None or g[0] > best[0] or (g[0] == best[0] and g[1] < best[1])):
                    best = g
            if best is None:
                break
            k = best[1]
            chosen.append(k)
            lo, hi = self._affected(self._gap_of(k, chosen[:-1], steps))
            current[:, lo:hi] = tone_map(self.render(chosen, lo, hi), self.white)
            w0, w1 = max(lo - WIN + 1, 0), min(hi, width - WIN + 1)
            sums[w0:w1] = self.window_sums(current[:, w0 : w1 + WIN - 1], w0)
            # the new gaps, and their neighbours (whose windows reach over the changed columns), re-scored
            gains = {g: v for g, v in gains.items() if not self._near(g, lo, hi)}
        return chosen

    @staticmethod
    def _gaps(chosen: list[int], steps: int) -> list[tuple[int, int]]:
        """Gaps between chosen samples, as (a, b) with -1 / steps + 1 for the open ends."""
        edges = [-1, *sorted(chosen), steps + 1]
        return [(a, b) for a, b in itertools.pairwise(edges) if b - a >= 2]

    @staticmethod
    def _gap_of(k: int, chosen: list[int], steps: int) -> tuple[int, int]:
        below = [c for c in chosen if c < k]
        above = [c for c in chosen if c > k]
        return (max(below) if below else -1, min(above) if above else steps + 1)

    def _affected(self, gap: tuple[int, int]) -> tuple[int, int]:
        """Columns whose value changes when a sample is added inside the gap."""
        a, b = gap
        lo = 0 if a < 0 else int(np.searchsorted(self.beta, self.ts[a], side="left"))
        # past the outermost sample its column is shown, so an open end changes every column out to the border
        hi = len(self.beta) if b > len(self.ts) - 1 else int(np.searchsorted(self.beta, self.ts[b], side="left"))
        return lo, hi

    def _near(self, gap: tuple[int, int], lo: int, hi: int) -> bool:
        g0, g1 = self._affected(gap)
        return g0 < hi + WIN and g1 > lo - WIN

    def _best_in(self, gap: tuple[int, int], chosen: list[int], current: Array, sums: Array) -> tuple[float, int]:
        lo, hi = self._affected(gap)
        width = len(self.beta)
        s0, s1 = max(lo - WIN + 1, 0), min(hi + WIN - 1, width)
        w0, w1 = s0, s1 - WIN + 1
        before = float(sums[w0:w1].sum())
        best = (-math.inf, -1)
        for k in range(gap[0] + 1, gap[1]):
            slab = current[:, s0:s1].copy()
            slab[:, lo - s0 : hi - s0] = tone_map(self.render([*chosen, k], lo, hi), self.white)
            gain = float(self.window_sums(slab, s0).sum()) - before
            if gain > best[0]:
                best = (gain, k)
        return best


# --- the benchmark ----------------------------------------------------------------------------------


def dense_luminance(material: str, size: int, cache: Path | None) -> NDArray[np.float32]:
    """Y of every grid point of the paper's path, (159, size, size); cached as .npy under `cache`."""
    file = None if cache is None else cache / f"{material.replace(':', '-')}-{size}.npy"
    if file is not None and file.exists():
        try:
            y = np.load(file)
            if y.shape == (PATH.axis.steps + 1, size, size):
                return np.asarray(y, dtype=np.float32)
        except (OSError, ValueError):
            pass  # an unreadable cache entry is rendered again
    m = Material(material, size)
    y = np.stack([luminance(m.render(*PATH.directions(PATH.axis.value(k)))) for k in range(PATH.axis.steps + 1)])
    if file is not None:
        file.parent.mkdir(parents=True, exist_ok=True)
        tmp = file.with_suffix(f".{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.save(f, y)
        tmp.replace(file)
    return np.asarray(y, dtype=np.float32)


@dataclass(frozen=True)
class MaterialResult:
    material: str
    ns: tuple[int, ...]
    scores: dict[str, tuple[float, ...]]  # strategy (and "oracle") -> SSIM per n

    def margin(self, strategy: str = "adaptive") -> NDArray[np.float64]:
        """`strategy` (adaptive, or the oracle) - max(uniform, paper), per n."""
        s = {k: np.array(v) for k, v in self.scores.items()}
        return np.asarray(s[strategy] - np.maximum(s["uniform"], s["paper"]))

    def gap_share(self) -> NDArray[np.float64]:
        """(adaptive - uniform) / (oracle - uniform) per n; NaN where the oracle gains under GAP_FLOOR."""
        s = {k: np.array(v) for k, v in self.scores.items()}
        gap = s["oracle"] - s["uniform"]
        return np.where(gap >= GAP_FLOOR, (s["adaptive"] - s["uniform"]) / np.maximum(gap, GAP_FLOOR), np.nan)


def score_material(material: str, ns: Sequence[int], size: int, cache: Path | None, width: int) -> MaterialResult:
    """Every strategy and the oracle at every n on one material."""
    y = dense_luminance(material, size, cache)
    cylinder = Cylinder(PATH, y, width)
    grey = {PATH.axis.value(k): np.broadcast_to(y[k][..., None], (*y.shape[1:], 3)) for k in range(len(y))}
    dense = DenseScan(material, PATH, grey)  # luminance as grey RGB: Y of it is Y again (the weights sum to 1)
    index = {t: k for k, t in enumerate(cylinder.ts)}
    scores: dict[str, list[float]] = {s: [] for s in (*STRATEGIES, "oracle")}
    top = max(ns)
    paper = [index[t] for t in plan(dense, "paper", top)]  # the paper's rule does not depend on n
    oracle = cylinder.oracle(top)
    for n in ns:
        scores["uniform"].append(cylinder.ssim([index[t] for t in plan(dense, "uniform", n)]))
        scores["paper"].append(cylinder.ssim(paper[:n]))
        scores["adaptive"].append(cylinder.ssim([index[t] for t in plan(dense, "adaptive", n)]))
        scores["oracle"].append(cylinder.ssim(oracle[:n]))
    return MaterialResult(material, tuple(ns), {k: tuple(v) for k, v in scores.items()})


def _score(args: tuple[str, tuple[int, ...], int, Path | None, int]) -> MaterialResult:
    return score_material(*args)


def run_benchmark(
    materials: Sequence[str],
    ns: Sequence[int],
    size: int = 64,
    jobs: int = 1,
    cache: Path | None = None,
    width: int = DEFAULT_WIDTH,
    progress: Callable[[Iterable[MaterialResult]], Iterable[MaterialResult]] = iter,
) -> list[MaterialResult]:
    """Score every material (in `jobs` processes); results in the order of `materials`."""
    tasks = [(m, tuple(ns), size, cache, width) for m in materials]
    if jobs <= 1:
        return list(progress(Counted(map(_score, tasks), len(tasks))))
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(progress(Counted(pool.map(_score, tasks, chunksize=1), len(tasks))))


def summary(results: Sequence[MaterialResult]) -> tuple[str, dict[str, object]]:
    """The table per n (worst margin, mean gap share, losses) as Markdown, and the same as JSON."""
    ns = results[0].ns
    margins = np.array([r.margin() for r in results])
    oracle_margins = np.array([r.margin("oracle") for r in results])
    shares = np.array([r.gap_share() for r in results])
    scores = {s: np.array([r.scores[s] for r in results]) for s in (*STRATEGIES, "oracle")}
    lines = [
        f"{len(results)} materials; SSIM of the cylinder; margin = adaptive - max(uniform, paper); "
        f"gap share = (adaptive - uniform) / (oracle - uniform), averaged where the oracle gains >= {GAP_FLOOR}.",
        "",
        "| n | uniform | paper | adaptive | oracle | worst margin | (material) | mean gap share | losses < -0.002 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    rows = []
    for i, n in enumerate(ns):
        worst = int(np.argmin(margins[:, i]))
        valid = shares[:, i][~np.isnan(shares[:, i])]
        share = float(valid.mean()) if len(valid) else float("nan")
        losers = [results[int(j)].material for j in np.flatnonzero(margins[:, i] < -LOSS_TOLERANCE)]
        rows.append(
            {
                "n": n,
                "mean": {s: float(v[:, i].mean()) for s, v in scores.items()},
                "worst_margin": float(margins[worst, i]),
                "worst_material": results[worst].material,
                "mean_gap_share": share,
                "losses": losers,
                "oracle_losses": int((oracle_margins[:, i] < -LOSS_TOLERANCE).sum()),
            }
        )
        means = " | ".join(f"{scores[s][:, i].mean():.4f}" for s in (*STRATEGIES, "oracle"))
        lost = ", ".join(losers[:6]) + (f" (+{len(losers) - 6})" if len(losers) > 6 else "") if losers else "none"
        lines.append(f"| {n} | {means} | {margins[worst, i]:+.4f} | {results[worst].material} | {share:.0%} | {lost} |")
    overall = shares[~np.isnan(shares)]
    lines += [
        "",
        f"Over all n: worst margin {margins.min():+.4f}, mean gap share "
        f"{overall.mean() if len(overall) else float('nan'):.0%}, "
        f"{int((margins < -LOSS_TOLERANCE).sum())} of {margins.size} (material, n) pairs below the baselines "
        f"by more than {LOSS_TOLERANCE} (the greedy oracle, which knows the dense scan: "
        f"{int((oracle_margins < -LOSS_TOLERANCE).sum())}).",
    ]
    return "\n".join(lines) + "\n", {"rows": rows, "materials": [asdict(r) for r in results]}


def write_report(out: Path, results: Sequence[MaterialResult]) -> str:
    """table.md, results.json and the two figures (margin, gap share against n) under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    text, data = summary(results)
    (out / "table.md").write_text(text, encoding="utf-8")
    (out / "results.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    rows = data["rows"]
    assert isinstance(rows, list)
    mean_margin = np.mean([m.margin() for m in results], axis=0)
    write_curves(
        out / "margin",
        "adaptive - max(uniform, paper): worst and mean over materials",
        {
            "worst": [(r["n"], r["worst_margin"]) for r in rows],
            "mean": [(r["n"], float(mean_margin[i])) for i, r in enumerate(rows)],
        },
        metric="SSIM margin",
    )
    write_curves(
        out / "gap-share",
        "share of the uniform-to-oracle gap that adaptive closes (mean)",
        {"adaptive": [(r["n"], r["mean_gap_share"]) for r in rows]},
        metric="gap share",
    )
    return text


# --- hemisphere plans: the sphere score ---------------------------------------------------------------


HEMISPHERE_STRATEGIES = ("uniform", "paper", "adaptive")
HEMISPHERE_METHODS = ("interpolation", "prior", "auto")
NEAR_DENSE = 0.01  # "within 0.01 of the dense scan's own score" (which is 1: the dense scan is the reference)


def column(strategy: str, method: str) -> str:
    return f"{strategy} {method}"


@dataclass(frozen=True)
class HemisphereResult:
    material: str
    ns: tuple[int, ...]
    scores: dict[str, tuple[float, ...]]  # "strategy method" -> sphere score per n
    peak_width: float  # of the in-plane mean luminance (degrees): the narrower half of the family is the glossy one
    methods: tuple[str, ...] = ("interpolation",)
    estimates: dict[str, tuple[float, ...]] = field(default_factory=dict)  # strategy -> auto's own estimate per n
    until: dict[str, tuple[int, float, float]] = field(default_factory=dict)  # target -> taken, estimate, true

    def margin(self, method: str | None = None) -> NDArray[np.float64]:
        """adaptive - max(uniform, paper), all reconstructed by `method` (the first of `methods` if None)."""
        m = method or self.methods[0]
        s = {k: np.array(self.scores[column(k, m)]) for k in HEMISPHERE_STRATEGIES}
        return np.asarray(s["adaptive"] - np.maximum(s["uniform"], s["paper"]))


def score_hemisphere(
    material: str, plan: str, ns: Sequence[int], size: int, methods: Sequence[str] = ("interpolation",)
) -> HemisphereResult:
    """Every strategy's sphere score at every n, reconstructed by each of `methods`, on the dense hemisphere
    scan of `material` (rendered here); with `auto` among them, its own estimate of each score and the scans
    that stop when good enough (`until_scans`)."""
    hemisphere = HemispherePlan.of(plan)
    m = Material(material, size)
    y = np.stack([luminance(m.render(light, view)) for light, view in hemisphere.pairs])
    dense = DenseHemisphere(material, hemisphere, np.broadcast_to(y[..., None], (*y.shape, 3)))  # grey, no copy
    reference = SphereReference.of(dense)
    scores: dict[str, tuple[float, ...]] = {}
    estimates: dict[str, tuple[float, ...]] = {}
    for s in HEMISPHERE_STRATEGIES:
        chosen = [dense.replay(s, n) for n in ns]
        for method in methods:
            recs = [dense.reconstruction(c, method) for c in chosen]
            scores[column(s, method)] = tuple(
                score_reconstruction(dense, rec, reference, unsampled=False).sphere for rec in recs
            )
            if method == "auto":
                estimates[s] = tuple(_own_estimate(dense, rec) for rec in recs)
    until = until_scans(dense, reference, max(ns)) if "auto" in methods else {}
    line = dense_luminance(material, size, None).mean(axis=(1, 2))
    ts = np.array([PATH.axis.value(k) for k in range(PATH.axis.steps + 1)])
    return HemisphereResult(material, tuple(ns), scores, peak_width(ts, line), tuple(methods), estimates, until)


def _own_estimate(dense: DenseHemisphere, rec: Reconstruction) -> float:
    """Auto's own estimate of its sphere score for these samples: its cross-validation on the benchmark's images,
    where it made one (at 32 px the very values `--until` sees, its thumbnails being the images themselves; at
    64 px the full images, where the worker's estimate uses 32 px thumbnails: `until_scans` is the worker's),
    else `quality.estimate`; NaN if too few samples."""
    if isinstance(rec, Auto) and rec.estimates:
        return max(rec.estimates.values())
    if len(rec.measured) < MIN_SAMPLES:
        return math.nan
    measured = list(rec.measured)
    return estimate(dense.plan, measured, np.stack([thumbnail(dense.images[k]) for k in measured])).sphere


def until_scans(
    dense: DenseHemisphere, reference: SphereReference, ceiling: int, targets: Sequence[float] = UNTIL_TARGETS
) -> dict[str, tuple[int, float, float]]:
    """Adaptive scans with a quality target and `ceiling` as n, as the worker runs them: after each batch of
    BATCH the estimate (`reconstruction.quality`, from the samples before the batch's last) and a stop once it
    reaches the target and every view of the layout has a sample. Per target: photographs taken, the estimate
    that stopped it, the true sphere score of the scan reconstructed by auto. The first batch that reaches a
    target is found by bisection over the batches (the estimate rises with n; where it does not, the bisection
    may stop where the worker would not)."""
    order = dense.replay("adaptive", ceiling)
    layout = UniformHemisphere(dense.plan, ceiling)  # the layout every strategy shares, adaptive's too
    ends = [
        b
        for b in range(BATCH, len(order) + BATCH, BATCH)
        if min(b, len(order)) - 1 >= MIN_SAMPLES and layout.covers_layout(order[: min(b, len(order)) - 1])
    ] or [len(order)]
    thumbs = np.stack([thumbnail(dense.images[k]) for k in order])
    seen: dict[int, float] = {}

    def judged(end: int) -> float:
        if end not in seen:
            told = min(end, len(order)) - 1
            seen[end] = estimate(dense.plan, order[:told], thumbs[:told]).sphere
        return seen[end]

    out: dict[str, tuple[int, float, float]] = {}
    for target in targets:
        lo, hi = 0, len(ends) - 1  # the first end whose estimate reaches the target, else the last
        while lo < hi:
            mid = (lo + hi) // 2
            if judged(ends[mid]) >= target:
                hi = mid
            else:
                lo = mid + 1
        taken = min(ends[lo], len(order))
        true = score_reconstruction(dense, dense.reconstruction(order[:taken], "auto"), reference, False).sphere
        out[f"{target:g}"] = (taken, judged(ends[lo]), true)
    return out


def _score_hemisphere(args: tuple[str, str, tuple[int, ...], int, tuple[str, ...]]) -> HemisphereResult:
    return score_hemisphere(*args)


def run_hemisphere_benchmark(
    materials: Sequence[str],
    plan: str,
    ns: Sequence[int],
    size: int = 64,
    jobs: int = 1,
    progress: Callable[[Iterable[HemisphereResult]], Iterable[HemisphereResult]] = iter,
    methods: Sequence[str] = ("interpolation",),
    kept: Path | None = None,
) -> list[HemisphereResult]:
    """Each material's `score_hemisphere`, in `materials`' order. With `kept` (a JSON-lines file), each result
    is appended to it as it is made, and one made before with the same settings by the same scoring code is
    taken from it instead: a run of hours can stop and go on (`Kept`)."""
    store = Kept(kept, plan, ns, size, methods) if kept is not None else None
    done = store.read() if store is not None else {}
    tasks = [(m, plan, tuple(ns), size, tuple(methods)) for m in materials if m not in done]

    def made() -> Iterator[HemisphereResult]:
        yield from (done[m] for m in materials if m in done)
        if jobs <= 1 or len(tasks) <= 1:
            fresh: Iterable[HemisphereResult] = map(_score_hemisphere, tasks)
            for r in fresh:
                yield _kept(store, r)
            return
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for future in as_completed([pool.submit(_score_hemisphere, t) for t in tasks]):
                yield _kept(store, future.result())

    found = {r.material: r for r in progress(Counted(made(), len(done) + len(tasks)))}
    return [found[m] for m in materials]


def _kept(store: Kept | None, result: HemisphereResult) -> HemisphereResult:
    if store is not None:
        store.append(result)
    return result


# the rooms a hemisphere score is made in: evaluation and every room below its layer (imports point down, so
# nothing else can change a score; tests/test_layers.py holds this to the layers)
SCORING_ROOMS = frozenset(
    {"evaluation", "sampling", "simulation", "ubo", "reconstruction", "plans", "dataset"}
    | {"hemisphere", "exr", "materials", "plots", "geometry", "imaging", "__init__"}
)


@functools.cache
def scoring_code() -> str:
    """A checksum of the code and data a hemisphere score depends on: the modules of SCORING_ROOMS and the
    shipped prior. A kept result made by other code is not reused."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        rel = f.relative_to(root)
        room = rel.parts[0].removesuffix(".py")
        if f.is_file() and room in SCORING_ROOMS and f.suffix in {".py", ".npz", ".json"}:
            digest.update(str(rel).encode() + b"\0" + f.read_bytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class Kept:
    """A hemisphere benchmark's results as JSON lines, one per material, with the settings and the scoring
    code's checksum they were made with. A line with other settings or code, or one cut short (a run killed
    while writing), is passed over: its material is scored again."""

    path: Path
    plan: str
    ns: Sequence[int]
    size: int
    methods: Sequence[str]

    def key(self) -> dict[str, object]:
        return {
            "plan": self.plan,
            "ns": list(self.ns),
            "size": self.size,
            "methods": list(self.methods),
            "code": scoring_code(),
        }

    def read(self) -> dict[str, HemisphereResult]:
        if not self.path.exists():
            return {}
        key = self.key()
        found: dict[str, HemisphereResult] = {}
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                entry = json.loads(line)
                if entry.get("key") != key:
                    continue
                r = entry["result"]
                found[r["material"]] = HemisphereResult(
                    r["material"],
                    tuple(r["ns"]),
                    {k: tuple(float(x) for x in v) for k, v in r["scores"].items()},
                    float(r["peak_width"]),
                    tuple(r["methods"]),
                    {k: tuple(float(x) for x in v) for k, v in r["estimates"].items()},
                    {k: (int(v[0]), float(v[1]), float(v[2])) for k, v in r["until"].items()},
                )
            except (ValueError, KeyError, TypeError, IndexError, AttributeError):
                continue  # cut short or not ours: scored again
        return found

    def append(self, result: HemisphereResult) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps({"key": self.key(), "result": asdict(result)}, allow_nan=True)
        with self.path.open("a+b") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() > 0:
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":
                    f.write(b"\n")  # a line cut short stays alone, passed over on reading
            f.write(line.encode("utf-8") + b"\n")
            f.flush()
            os.fsync(f.fileno())


def hemisphere_summary(results: Sequence[HemisphereResult], plan: str, pairs: int) -> tuple[str, dict[str, object]]:
    """Per n: the mean sphere score of each strategy with each reconstructor; per reconstructor adaptive's worst
    margin against max(uniform, paper), the materials behind by more than LOSS_TOLERANCE, and how many of the
    non-glossy half are within NEAR_DENSE of 1; and each column's worst loss against uniform interpolation."""
    ns = results[0].ns
    methods = results[0].methods
    columns = list(results[0].scores)
    widths = np.array([r.peak_width for r in results])
    matte = widths >= np.median(widths)
    scores = {c: np.array([r.scores[c] for r in results]) for c in columns}
    base = column("uniform", "interpolation")
    lines = [
        f"{len(results)} materials; plan {plan} x {plan} ({pairs} pairs); sphere score (SSIM against the dense "
        f"scan's renders) per strategy and reconstructor; non-glossy: the {int(matte.sum())} with the wider "
        "in-plane peak.",
        "",
        "| n | share | " + " | ".join(columns) + " |",
        "| --- | --- |" + " --- |" * len(columns),
    ]
    rows = []
    for i, n in enumerate(ns):
        row: dict[str, object] = {"n": n, "mean": {c: float(v[:, i].mean()) for c, v in scores.items()}}
        per_method = {}
        for method in methods:
            margins = np.array([r.margin(method) for r in results])
            worst = int(np.argmin(margins[:, i]))
            per_method[method] = {
                "worst_margin": float(margins[worst, i]),
                "worst_material": results[worst].material,
                "losses": [results[int(j)].material for j in np.flatnonzero(margins[:, i] < -LOSS_TOLERANCE)],
                "non_glossy_near_dense": int((scores[column("adaptive", method)][matte, i] >= 1 - NEAR_DENSE).sum()),
                "p10": float(np.percentile(scores[column("adaptive", method)][:, i], 10)),
            }
        row["methods"] = per_method
        if base in scores:
            row["worst_against_uniform_interpolation"] = {
                c: float((v[:, i] - scores[base][:, i]).min()) for c, v in scores.items()
            }
        rows.append(row)
        lines.append(
            f"| {n} | {n / pairs:.1%} | " + " | ".join(f"{scores[c][:, i].mean():.4f}" for c in columns) + " |"
        )
    lines += [
        "",
        "Adaptive per reconstructor: worst margin against max(uniform, paper) with the same reconstructor, "
        f"materials behind by more than {LOSS_TOLERANCE}, non-glossy within {NEAR_DENSE} of 1.",
        "",
        "| n | reconstructor | worst margin | (material) | behind | non-glossy >= 0.99 |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        assert isinstance(row["methods"], dict)
        for method, m in row["methods"].items():
            lines.append(
                f"| {row['n']} | {method} | {m['worst_margin']:+.4f} | {m['worst_material']} | {len(m['losses'])} | "
                f"{m['non_glossy_near_dense']} of {int(matte.sum())} |"
            )
    lines += _estimate_lines(results, scores)
    data = {"plan": plan, "pairs": pairs, "rows": rows, "materials": [asdict(r) for r in results]}
    return "\n".join(lines) + "\n", data


def _estimate_lines(results: Sequence[HemisphereResult], scores: dict[str, NDArray[np.float64]]) -> list[str]:
    """The tables of auto's own estimate against its true score, and of the scans that stop when good enough."""
    if not results[0].estimates:
        return []
    ns = results[0].ns
    lines = [
        "",
        "Auto's estimate of its own sphere score (cross-validation over the measured pairs) against the true one: "
        "mean and P90 of |estimate - true|, and the mean of estimate - true (positive: optimistic).",
        "",
        "| n | strategy | mean abs | P90 abs | mean signed |",
        "| --- | --- | --- | --- | --- |",
    ]
    for i, n in enumerate(ns):
        for strategy in results[0].estimates:
            est = np.array([r.estimates[strategy][i] for r in results])
            err = est - scores[column(strategy, "auto")][:, i]
            err = err[np.isfinite(err)]
            if len(err):
                lines.append(
                    f"| {n} | {strategy} | {np.abs(err).mean():.4f} | {np.percentile(np.abs(err), 90):.4f} | "
                    f"{err.mean():+.4f} |"
                )
    if results[0].until:
        lines += [
            "",
            f"Adaptive scans that stop when good enough (n = {max(ns)} the ceiling, an estimate after each batch): "
            "photographs taken, the true score reached (auto), materials whose true score reached the target.",
            "",
            "| target | photographs (mean) | (min - max) | true score (mean) | true >= target | mean abs est - true |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for target in results[0].until:
            taken = np.array([r.until[target][0] for r in results])
            est = np.array([r.until[target][1] for r in results])
            true = np.array([r.until[target][2] for r in results])
            lines.append(
                f"| {target} | {taken.mean():.0f} | {taken.min()} - {taken.max()} | {true.mean():.4f} | "
                f"{int((true >= float(target)).sum())} of {len(results)} | {np.abs(est - true).mean():.4f} |"
            )
    return lines


def write_hemisphere_report(out: Path, results: Sequence[HemisphereResult], plan: str, pairs: int) -> str:
    out.mkdir(parents=True, exist_ok=True)
    text, data = hemisphere_summary(results, plan, pairs)
    (out / "table.md").write_text(text, encoding="utf-8")
    (out / "results.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    return text
