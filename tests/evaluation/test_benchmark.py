"""The benchmark's scorer and oracle, and the command that runs them.

The column-wise SSIM must be the evaluation protocol's score
(docs/explanation/evaluation.md: scikit-image on the rendered cylinder), and the oracle
must be greedy in that score: each sample it adds is the best single addition there is.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sized
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from btfscan.cli import main
from btfscan.cli.args import bar as _bar
from btfscan.evaluation.benchmark import (
    PATH,
    Cylinder,
    MaterialResult,
    dense_luminance,
    run_benchmark,
    run_hemisphere_benchmark,
    summary,
)
from btfscan.evaluation.cylinder import render_cylinder
from btfscan.evaluation.metrics import ssim


@cache
def cylinder(material: str, width: int = 96) -> Cylinder:
    return Cylinder(PATH, dense_luminance(material, 24, None), width)


@pytest.mark.parametrize("material", ["green-resin", "random:1003"])
def test_the_column_wise_ssim_is_scikit_images(material: str) -> None:
    y = dense_luminance(material, 24, None)
    c = cylinder(material)
    rng = np.random.default_rng(4)
    for n in (1, 2, 7, 30, 159):
        chosen = sorted(rng.choice(159, size=n, replace=False).tolist())
        grey = {PATH.axis.value(k): np.repeat(y[k][..., None], 3, axis=2) for k in chosen}
        everything = {PATH.axis.value(k): np.repeat(y[k][..., None], 3, axis=2) for k in range(159)}
        expected = ssim(render_cylinder(PATH, everything, 96), render_cylinder(PATH, grey, 96))
        assert c.ssim(chosen) == pytest.approx(expected, abs=1e-5)  # float32 rendering against float64


def test_the_oracle_adds_the_best_single_sample_each_step() -> None:
    c = cylinder("random:1003")
    order = c.oracle(4)
    for step in range(4):
        before = order[:step]
        best = max((k for k in range(159) if k not in before), key=lambda k: (c.ssim([*before, k]), -k))
        assert c.ssim([*before, order[step]]) == pytest.approx(c.ssim([*before, best]), abs=1e-9)


def test_the_oracle_beats_uniform_sampling_where_it_is_scored() -> None:
    c = cylinder("stainless-sus2b")
    uniform = [round(i * 158 / 9) for i in range(10)]
    assert c.ssim(c.oracle(10)) > c.ssim(uniform)


def test_the_summary_counts_who_falls_behind_the_better_baseline() -> None:
    # margins against max(uniform, paper) at n = 10 and 20: a: -0.003 / +0.01, b: +0.02 / -0.0019 (within)
    a = MaterialResult("a", (10, 20), {"uniform": (0.90, 0.95), "paper": (0.92, 0.94), "adaptive": (0.917, 0.96),
                                       "oracle": (0.95, 0.9469)})  # fmt: skip
    b = MaterialResult("b", (10, 20), {"uniform": (0.80, 0.97), "paper": (0.70, 0.99), "adaptive": (0.82, 0.9881),
                                       "oracle": (0.85, 0.99)})  # fmt: skip
    text, data = summary([a, b])
    rows = data["rows"]
    assert isinstance(rows, list)
    assert [r["losses"] for r in rows] == [["a"], []]
    assert [r["oracle_losses"] for r in rows] == [0, 1]  # a's oracle at n = 20: 0.9469 < 0.95 - 0.002
    assert rows[0]["worst_margin"] == pytest.approx(-0.003)
    assert rows[0]["mean_gap_share"] == pytest.approx(((0.917 - 0.90) / 0.05 + (0.82 - 0.80) / 0.05) / 2)
    assert "1 of 4 (material, n) pairs below the baselines" in text
    assert "(the greedy oracle, which knows the dense scan: 1)" in text


def test_benchmark_strategies_prints_and_writes_its_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench"
    args = ["benchmark-strategies", "--seeds", "1000,1001", "--n", "10,12", "--size", "16", "--jobs", "1"]
    assert main([*args, "--width", "64", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| 10 |" in text
    assert "| 12 |" in text
    assert "mean gap share" in text
    assert (out / "table.md").read_text(encoding="utf-8") in text
    data = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert [m["material"] for m in data["materials"]] == ["random:1000", "random:1001"]
    assert {"uniform", "paper", "adaptive", "oracle"} == set(data["materials"][0]["scores"])
    assert (out / "margin.png").exists()
    assert (out / "gap-share.html").exists()
    cached = sorted(p.name for p in (out / "dense").iterdir())
    assert cached == ["random-1000-16.npy", "random-1001-16.npy"]
    (out / "dense" / "random-1000-16.npy").write_bytes(b"not a numpy file")  # a damaged cache is rendered again
    assert main([*args, "--width", "64", "--out", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[4] == text.splitlines()[4]


def test_the_progress_bar_sees_each_material_as_it_is_scored(tmp_path: Path) -> None:
    materials = ["random:1000", "random:1001", "random:1002"]
    seen: list[tuple[str, int]] = []

    def progress(results: Iterable[MaterialResult]) -> Iterator[MaterialResult]:
        assert isinstance(results, Sized)
        assert len(results) == 3  # the total, before any result is in
        for r in _bar("materials")(results):
            seen.append((r.material, len(list(tmp_path.iterdir()))))  # each scored material leaves its cache
            yield r

    found = run_benchmark(materials, (10,), size=16, cache=tmp_path, width=64, progress=progress)
    assert [r.material for r in found] == materials
    assert seen == [("random:1000", 1), ("random:1001", 2), ("random:1002", 3)]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--n", "1"], "sample counts must be in 2..159"),
        (["--size", "4"], "images must be at least 8 pixels"),
        (["--jobs", "0"], "--jobs: at least one process"),
        (["--width", "5", "--size", "16"], "the cylinder needs at least 7 rows and columns"),
    ],
)
def test_benchmark_strategies_refuses_bad_arguments(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["benchmark-strategies", "--seeds", "3", "--out", str(tmp_path), *args]) == 2
    assert message in capsys.readouterr().err


def test_benchmark_strategies_names_a_bad_seed_list(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["benchmark-strategies", "--seeds", "a:b"])
    assert "--seeds 'a:b': expected A:B or S,T" in capsys.readouterr().err


def test_benchmark_strategies_on_a_hemisphere_plan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "hemi"
    args = ["benchmark-strategies", "--plan", "rings:40,80", "--seeds", "1000,1001", "--size", "16", "--jobs", "1"]
    assert main([*args, "--n", "10,40", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "plan rings:40,80 x rings:40,80 (256 pairs)" in text
    assert "| 10 | 3.9% |" in text
    assert "| 40 | 15.6% |" in text
    data = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert [m["material"] for m in data["materials"]] == ["random:1000", "random:1001"]
    for m in data["materials"]:
        assert set(m["scores"]) == {"uniform interpolation", "paper interpolation", "adaptive interpolation"}
        assert all(-1.0 <= v <= 1.0 for v in m["scores"]["adaptive interpolation"])
        assert m["peak_width"] > 0
    kept = [json.loads(line)["result"]["material"] for line in (out / "materials.jsonl").read_text().splitlines()]
    assert sorted(kept) == ["random:1000", "random:1001"]  # kept as made, for a run that stops to go on
    assert main([*args, "--n", "10", "--methods", "prior", "--out", str(out)]) == 2  # the prior is ubo81's
    assert "covers 6561 pairs of ubo81 x ubo81" in capsys.readouterr().err
    assert main([*args, "--n", "2"]) == 2
    assert "sample counts must be in 3..256 on rings:40,80" in capsys.readouterr().err
    assert main(["benchmark-strategies", "--plan", "rings:40", "--seeds", "1000"]) == 2
    assert "'rings:40' is not rings:THETA_STEP,THETA_MAX" in capsys.readouterr().err


def test_the_benchmark_scores_autos_own_estimate_and_scans_that_stop_when_good_enough() -> None:
    from btfscan.evaluation.benchmark import BATCH, UNTIL_TARGETS, score_hemisphere
    from btfscan.rig.travel import BATCH as WORKER_BATCH

    assert BATCH == WORKER_BATCH  # the benchmark stops where the worker would
    result = score_hemisphere("random:1000", "rings:40,80", (10, 40), 16, ("interpolation", "auto"))
    assert set(result.estimates) == {"uniform", "paper", "adaptive"}
    for per_n in result.estimates.values():
        assert np.isnan(per_n[0])  # 10 samples: too few to estimate from
        assert 0.0 < per_n[1] <= 1.0
    assert set(result.until) == {f"{t:g}" for t in UNTIL_TARGETS}
    for target, (taken, estimate, true) in result.until.items():
        assert taken in (32, 40)  # the first batch end with an estimate (from 31 samples), or the ceiling
        assert 0.0 < estimate <= 1.0
        assert -1.0 <= true <= 1.0
        assert estimate >= float(target) or taken == 40  # stopped because reached, or at the ceiling


def test_a_hemisphere_benchmark_goes_on_from_the_results_it_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from btfscan.evaluation import benchmark

    kept = tmp_path / "materials.jsonl"
    materials = ["random:1000", "random:1001"]
    first = run_hemisphere_benchmark(materials[:1], "rings:40,80", (10, 40), 16, methods=("interpolation",), kept=kept)
    with kept.open("a", encoding="utf-8") as f:
        f.write('{"key": {"plan": "rings:40,80"}, "result": {"material": "random:1001"')  # a run killed mid-line
    scored: list[str] = []
    score = benchmark._score_hemisphere

    def counting(args: tuple[str, str, tuple[int, ...], int, tuple[str, ...]]) -> benchmark.HemisphereResult:
        scored.append(args[0])
        return score(args)

    monkeypatch.setattr(benchmark, "_score_hemisphere", counting)
    both = run_hemisphere_benchmark(materials, "rings:40,80", (10, 40), 16, methods=("interpolation",), kept=kept)
    assert scored == ["random:1001"]  # the kept one is not scored again, the one cut short is
    assert [r.material for r in both] == materials
    assert both[0] == first[0]  # read back as made
    lines = kept.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 3
    assert json.loads(lines[2])["result"]["material"] == "random:1001"  # on a line of its own, after the cut one
    scored.clear()
    run_hemisphere_benchmark(materials[:1], "rings:40,80", (10,), 16, methods=("interpolation",), kept=kept)
    assert scored == ["random:1000"]  # other settings: made afresh
    monkeypatch.setattr(benchmark, "scoring_code", lambda: "other code")
    scored.clear()
    run_hemisphere_benchmark(materials, "rings:40,80", (10, 40), 16, methods=("interpolation",), kept=kept)
    assert scored == materials  # made by other code: made afresh
