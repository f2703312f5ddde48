"""Leave-one-kind-out: does the prior hold for reflectance it has not seen? For each kind of the random family,
a prior trained on the design seeds of the other kinds only, tested on report seeds of that kind.

For each kind: the first --per-kind report seeds (1000-1199) of that kind, rendered densely over ubo81 x ubo81
(luminance, --size px), sampled by the uniform strategy at 2 and 5 %, reconstructed by interpolation, by the
prior without that kind and by the prior of all kinds (the shipped one's seeds and settings), scored on the
sphere. The design seeds' curves are kept in --cache (rendering them is most of the time). Prints numbers
(bench/results/prior-kinds.txt); nothing asserted.

.venv/bin/python bench/prior_kinds.py [--per-kind 4] [--size 32] [--jobs 2]
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from btfscan.evaluation.sphere import DenseHemisphere, SphereReference, score_reconstruction, score_samples
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance
from btfscan.materials import Material
from btfscan.materials.family import KINDS
from btfscan.reconstruction.prior import Prior, PriorFit
from btfscan.reconstruction.train import COMPONENTS, DESIGN_SEEDS, SIZE, TEXELS, curves, kind_of, train
from record import recorded  # bench/record.py: the script's own folder is on sys.path

PLAN = "ubo81"
SHARES = (0.02, 0.05)


def score(task: tuple[int, int, dict[str, Prior]]) -> dict[str, list[float]]:
    """The sphere score of `seed` at each share, per reconstruction (interpolation and each prior given)."""
    seed, size, priors = task
    plan = HemispherePlan.of(PLAN)
    m = Material(f"random:{seed}", size)
    y = np.stack([luminance(m.render(light, view)) for light, view in plan.pairs])
    dense = DenseHemisphere(f"random:{seed}", plan, np.broadcast_to(y[..., None], (*y.shape, 3)))
    reference = SphereReference.of(dense)
    out: dict[str, list[float]] = {name: [] for name in ["interpolation", *priors]}
    for share in SHARES:
        chosen = dense.replay("uniform", round(share * len(plan.pairs)))
        out["interpolation"].append(
            score_samples(dense, chosen, reference=reference, unsampled=False, method="interpolation").sphere
        )
        for name, prior in priors.items():
            fit = PriorFit(plan, chosen, dense.images[chosen], prior)
            out[name].append(score_reconstruction(dense, fit, reference, unsampled=False).sphere)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--per-kind", type=int, default=4)
    p.add_argument("--size", type=int, default=32)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--cache", type=Path, default=Path("out/prior-curves.npz"))
    a = p.parse_args()
    design = list(DESIGN_SEEDS)
    rendered: dict[int, np.ndarray] = {}
    if a.cache.is_file():
        with np.load(a.cache) as z:
            rendered = {int(k): z[k] for k in z.files}
    missing = [s for s in design if s not in rendered]
    if missing:
        with ProcessPoolExecutor(a.jobs) as pool:
            for s, c in zip(missing, pool.map(curves, [(s, PLAN, SIZE, TEXELS) for s in missing]), strict=True):
                rendered[s] = c
        a.cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(a.cache, **{str(k): v for k, v in rendered.items()})
    kinds = {s: kind_of(s) for s in design}
    every = train(design, PLAN, SIZE, TEXELS, COMPONENTS, rendered=rendered)
    tests: dict[str, list[int]] = {k: [] for k in KINDS}
    for seed in range(1000, 1200):
        kind = kind_of(seed)
        if len(tests[kind]) < a.per_kind:
            tests[kind].append(seed)
    tasks = []
    for kind, seeds in tests.items():
        without = train([s for s in design if kinds[s] != kind], PLAN, SIZE, TEXELS, COMPONENTS, rendered=rendered)
        tasks += [(s, a.size, {"prior without": without, "prior all": every}) for s in seeds]
    with ProcessPoolExecutor(a.jobs) as pool:
        results = list(pool.map(score, tasks, chunksize=1))
    by_seed = {t[0]: r for t, r in zip(tasks, results, strict=True)}
    with recorded("prior-kinds"):
        print(
            f"leave-one-kind-out on {PLAN} x {PLAN}, {a.size} px, uniform sampling; per kind the first {a.per_kind} "
            f"report seeds of it; the prior 'without' trained on the design seeds ({len(design)}) of the other kinds"
        )
        print()
        head = " | ".join(
            f"{name} {share:.0%}" for share in SHARES for name in ("interpolation", "prior without", "prior all")
        )
        print(f"| kind | seeds | {head} | without - interpolation at 5 % (worst) |")
        print("| --- | --- |" + " --- |" * (3 * len(SHARES) + 1))
        for kind, seeds in tests.items():
            r = [by_seed[s] for s in seeds]
            cells = []
            for i in range(len(SHARES)):
                for name in ("interpolation", "prior without", "prior all"):
                    cells.append(f"{np.mean([x[name][i] for x in r]):.4f}")
            gain = [x["prior without"][1] - x["interpolation"][1] for x in r]
            print(f"| {kind} | {len(seeds)} | {' | '.join(cells)} | {np.mean(gain):+.4f} ({min(gain):+.4f}) |")


if __name__ == "__main__":
    main()
