"""How far a sphere score of 0.99 is from 5 % of a hemisphere plan: uniform sets of 5 to 50 % of the plan, and
V views with every light (perfect light interpolation: what is left is the views' error).

Issue 11 asks that, at 5 % of ubo81 x ubo81, each strategy's sphere score be within 0.01 of the dense scan's on
at least the non-glossy half of the family. This prints, for the non-glossy half of the seeds given, how many
reach 0.99 with each of these much larger sets. Prints numbers (bench/results/hemisphere-reach.txt, with --method prior
hemisphere-reach-prior.txt); nothing asserted.

.venv/bin/python bench/hemisphere_reach.py [--seeds 1000:1040] [--size 64] [--jobs 2] [--method interpolation]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from btfscan.evaluation.benchmark import PATH, dense_luminance
from btfscan.evaluation.sphere import DenseHemisphere, SphereReference, score_samples
from btfscan.hemisphere import HemispherePlan
from btfscan.imaging import luminance
from btfscan.materials import Material
from btfscan.materials.family import peak_width
from btfscan.sampling.hemisphere import farthest_first
from record import recorded  # bench/record.py: the script's own folder is on sys.path

SHARES = (0.05, 0.10, 0.20, 0.50)
VIEWS = (18, 26, 40, 60)
NEAR_DENSE = 0.99


def sets(plan: HemispherePlan) -> dict[str, list[int]]:
    """The sets scored besides the strategies: each V views (farthest-first from the normal) with every light."""
    views = list(dict.fromkeys(v for _, v in plan.pairs))
    lights = list(dict.fromkeys(light for light, _ in plan.pairs))
    order = farthest_first(np.array([v.vector() for v in views]))
    return {
        f"{v} views x all lights ({v * len(lights) / len(plan.pairs):.0%})": [
            int(plan.t_of(light, views[i])) for i in order[:v] for light in lights
        ]
        for v in VIEWS
    }


def reach(args: tuple[str, int, str]) -> tuple[str, float, dict[str, float]]:
    material, size, method = args
    plan = HemispherePlan.of("ubo81")
    m = Material(material, size)
    y = np.stack([luminance(m.render(light, view)) for light, view in plan.pairs])
    dense = DenseHemisphere(material, plan, np.broadcast_to(y[..., None], (*y.shape, 3)))
    reference = SphereReference.of(dense)

    def score(chosen: list[int]) -> float:
        return score_samples(dense, chosen, reference=reference, unsampled=False, method=method).sphere

    n5 = round(0.05 * len(plan.pairs))
    out = {"best of the three at 5%": max(score(dense.replay(s, n5)) for s in ("uniform", "paper", "adaptive"))}
    for share in SHARES:
        out[f"uniform {share:.0%}"] = score(dense.replay("uniform", round(share * len(plan.pairs))))
    out.update({name: score(chosen) for name, chosen in sets(plan).items()})
    line = dense_luminance(material, size, None).mean(axis=(1, 2))
    ts = np.array([PATH.axis.value(k) for k in range(PATH.axis.steps + 1)])
    return material, peak_width(ts, line), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1000:1040", help="FIRST:END of the family seeds (END excluded)")
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--method", default="interpolation", help="the reconstructor (interpolation, prior, auto)")
    args = parser.parse_args()
    first, end = (int(p) for p in args.seeds.split(":"))
    tasks = [(f"random:{seed}", args.size, args.method) for seed in range(first, end)]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(reach, tasks, chunksize=1))
    with recorded("hemisphere-reach" if args.method == "interpolation" else f"hemisphere-reach-{args.method}"):
        report(args, first, end, results)


def report(args: argparse.Namespace, first: int, end: int, results: list[tuple[str, float, dict[str, float]]]) -> None:
    widths = np.array([w for _, w, _ in results])
    matte = [r for r in results if r[1] >= np.median(widths)]
    print(
        f"random:{first}..{end - 1} at {args.size} px, ubo81 x ubo81, reconstructed by {args.method}: the "
        f"{len(matte)} non-glossy (wider in-plane "
        f"peak); issue 11 asks for >= {NEAR_DENSE} on at least half of them ({(len(matte) + 1) // 2}) at 5%"
    )
    for name in results[0][2]:
        scores = np.array([r[2][name] for r in matte])
        print(
            f"  {name:34} reach {NEAR_DENSE}: {int((scores >= NEAR_DENSE).sum()):3} of {len(matte)}   "
            f"median {np.median(scores):.3f}   mean {scores.mean():.3f}"
        )


if __name__ == "__main__":
    main()
