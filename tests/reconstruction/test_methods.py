"""The reconstruction contract: every method gives every pair, the measured ones as measured; the prior's fit,
its file and its refusals; the choice by cross-validation; `btfscan reconstruct` and `train-prior`."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from btfscan.cli import main
from btfscan.dataset import load_dataset, write_dataset
from btfscan.hemisphere import HemispherePlan
from btfscan.reconstruction.base import Interpolation, ReconstructionError
from btfscan.reconstruction.interpolate import BTFInterpolator
from btfscan.reconstruction.methods import METHODS, Auto, cross_validate, reconstruct
from btfscan.reconstruction.output import describe
from btfscan.reconstruction.prior import Prior, PriorError, PriorFit, shipped, shipped_path
from btfscan.reconstruction.train import provenance, train

PLAN = HemispherePlan.of("rings:30,60")  # 1 + 6 + 10 directions: 289 pairs


@pytest.fixture(scope="module")
def prior() -> Prior:
    return train(range(3), "rings:30,60", size=8, texels=16, k=6)


def stack(seed: int, size: int = 8) -> np.ndarray:
    from btfscan.materials import Material

    m = Material(f"random:{seed}", size)
    return np.stack([m.render(light, view) for light, view in PLAN.pairs]).astype(np.float32)


@pytest.fixture(scope="module")
def truth() -> np.ndarray:
    return stack(50)


def some(count: int, seed: int = 0) -> list[int]:
    return sorted(np.random.default_rng(seed).choice(len(PLAN.pairs), size=count, replace=False).tolist())


@pytest.mark.parametrize("method", ["interpolation", "prior"])
def test_every_pair_is_made_and_the_measured_ones_are_as_measured(method: str, prior: Prior, truth: np.ndarray) -> None:
    measured = some(60)
    rec = (
        PriorFit(PLAN, measured, truth[measured], prior)
        if method == "prior"
        else Interpolation(PLAN, measured, truth[measured])
    )
    dense = rec.dense()
    assert dense.shape == truth.shape
    assert np.all(np.isfinite(dense))
    assert dense.min() >= 0.0
    assert np.array_equal(dense[measured], truth[measured])
    rest = [k for k in range(len(PLAN.pairs)) if k not in set(measured)]
    assert np.allclose(rec.at(rest[:7]), dense[rest[:7]], rtol=1e-5, atol=1e-7)  # a few, as every pair's
    u = rec.uncertainty()
    assert u.shape == (len(PLAN.pairs),)
    assert np.all(u[measured] == 0.0)
    assert np.all(u[rest] > 0.0)


def test_the_interpolation_is_the_renderers_blend(truth: np.ndarray) -> None:
    measured = some(40, seed=1)
    rec = Interpolation(PLAN, measured, truth[measured])
    sparse = BTFInterpolator([PLAN.pairs[k] for k in measured], truth[measured])
    for k in (0, 100, 288):
        assert np.allclose(rec.dense()[k], sparse.image(*PLAN.pairs[k]), atol=1e-6)
    assert rec.btf() is rec.sparse  # a renderer blends the measured pairs themselves


@pytest.mark.parametrize("seed", [0, 2])
def test_the_prior_knows_the_reflectance_it_learned(prior: Prior, seed: int) -> None:
    """A material the prior was trained on comes back from a sixth of its pairs with less than half the
    interpolation's error."""
    t = stack(seed)
    measured = some(48, seed=2)
    error = np.abs(PriorFit(PLAN, measured, t[measured], prior).dense() - t).mean()
    assert error < 0.5 * np.abs(Interpolation(PLAN, measured, t[measured]).dense() - t).mean()


def test_a_grey_scan_is_reconstructed_once_and_broadcast(prior: Prior, truth: np.ndarray) -> None:
    y = truth.mean(axis=-1)
    grey = np.broadcast_to(y[..., None], truth.shape)
    measured = some(50, seed=3)
    rec = PriorFit(PLAN, measured, grey[measured], prior)
    assert rec.grey
    assert rec.dense().strides[-1] == 0
    colour = PriorFit(PLAN, measured, np.ascontiguousarray(grey[measured]), prior).dense()
    assert np.allclose(rec.dense(), colour, rtol=1e-4, atol=1e-7)


def test_bad_measurements_are_refused(truth: np.ndarray) -> None:
    with pytest.raises(ReconstructionError, match="no measured pairs"):
        Interpolation(PLAN, [], truth[:0])
    with pytest.raises(ReconstructionError, match="measured twice"):
        Interpolation(PLAN, [3, 3], truth[:2])
    with pytest.raises(ReconstructionError, match=r"in 0\.\.288"):
        Interpolation(PLAN, [3, 289], truth[:2])
    with pytest.raises(ReconstructionError, match="as many images"):
        Interpolation(PLAN, [1, 2, 3], truth[:2])
    with pytest.raises(ReconstructionError, match="unknown reconstruction method 'magic'; known: auto"):
        reconstruct("magic", PLAN, [1, 2], truth[:2])


def test_a_prior_of_another_plan_is_refused_by_name(prior: Prior, truth: np.ndarray) -> None:
    other = HemispherePlan.of("rings:45,45")
    with pytest.raises(PriorError, match=r"covers 289 pairs of .*this plan's pair light 45/"):
        PriorFit(other, [0, 1], np.zeros((2, 4, 4, 3), np.float32), prior)


def test_the_prior_file_round_trips_and_foreign_files_are_refused(prior: Prior, tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    prior.save(path, provenance("btfscan train-prior ...", list(range(3)), "rings:30,60", 8, 16, 6))
    back = Prior.load(path)
    assert np.array_equal(back.basis, prior.basis)
    assert np.array_equal(back.mean, prior.mean)
    meta = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
    assert meta["seeds"] == "0:2"
    assert meta["checksum"] == back.meta["checksum"]
    assert {"numpy", "scipy", "btfscan"} <= set(meta["libraries"])
    assert back.version.startswith("prior-rings:30,60@")

    data = path.read_bytes()
    path.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))  # one bit changed
    with pytest.raises(PriorError, match=r"checksum \w+ is not the \w+ recorded"):
        Prior.load(path)
    path.with_suffix(".json").write_text('{"format": "something else"}', encoding="utf-8")
    with pytest.raises(PriorError, match="not a btfscan-prior version 1 provenance file"):
        Prior.load(path)
    path.with_suffix(".json").unlink()
    with pytest.raises(PriorError, match="provenance file cannot be read"):
        Prior.load(path)
    stray = tmp_path / "stray.npz"
    stray.write_bytes(b"not a zip")
    record = {
        "format": "btfscan-prior",
        "version": 1,
        "checksum": __import__("hashlib").sha256(b"not a zip").hexdigest(),
    }
    stray.with_suffix(".json").write_text(json.dumps(record), encoding="utf-8")
    with pytest.raises(PriorError, match="not a prior"):
        Prior.load(stray)


def test_training_is_reproducible(prior: Prior) -> None:
    again = train(range(3), "rings:30,60", size=8, texels=16, k=6)
    assert np.allclose(again.basis, prior.basis, atol=1e-5)
    assert np.allclose(again.variance, prior.variance, rtol=1e-4)


def test_the_shipped_prior_covers_ubo81_and_loads_quickly() -> None:
    start = time.perf_counter()
    loaded = Prior.load(shipped_path())
    took = time.perf_counter() - start
    assert loaded.pairs.shape == (6561, 4)
    assert loaded.rows_for(HemispherePlan.of("ubo81")).tolist() == list(range(6561))
    assert loaded.meta["seeds"] == "0:199"  # design seeds only: the report's are 1000-1199
    assert shipped() is shipped()
    print(f"shipped prior loaded in {took * 1000:.0f} ms")  # bench/reconstruction.py measures it


def test_auto_takes_the_better_by_cross_validation(
    prior: Prior, truth: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    import btfscan.reconstruction.methods as methods

    monkeypatch.setitem(methods.CANDIDATES, "prior", lambda p, m, i: PriorFit(p, m, i, prior))
    measured = some(60, seed=5)
    rec = Auto(PLAN, measured, truth[measured])
    assert set(rec.estimates) == {"interpolation", "prior"}
    best = max(rec.estimates, key=rec.estimates.__getitem__)
    assert rec.chosen.method == best
    assert np.array_equal(rec.dense(), rec.chosen.dense())
    value = cross_validate(Interpolation, PLAN, measured, truth[measured])
    assert value == rec.estimates["interpolation"]
    assert -1.0 <= value <= 1.0


def test_auto_falls_back_to_the_interpolation_where_the_prior_does_not_reach() -> None:
    plan = HemispherePlan.of("rings:40,80")  # not within ubo81 (rings:30,60 is: the shipped prior covers it)
    measured = list(range(0, 256, 9))
    images = np.random.default_rng(0).random((len(measured), 4, 4, 3)).astype(np.float32)
    rec = Auto(plan, measured, images)
    assert rec.chosen.method == "interpolation"
    assert rec.estimates == {}
    assert "prior" in rec.skipped
    assert "covers 6561 pairs" in rec.skipped["prior"]
    assert describe(rec)["skipped"] == rec.skipped  # the manifest says why the prior was not a candidate


def test_every_method_has_a_name() -> None:
    assert list(METHODS) == ["auto", "interpolation", "prior"]


@pytest.fixture(scope="module")
def sparse_folder(tmp_path_factory: pytest.TempPathFactory, truth: np.ndarray) -> Path:
    root = tmp_path_factory.mktemp("sparse") / "scan"
    measured = some(45, seed=7)
    write_dataset(root, "random:50", [(*PLAN.pairs[k], truth[k]) for k in measured], PLAN, {"operator": "kim"})
    return root


def test_reconstruct_writes_every_pair_as_a_dense_dataset(
    sparse_folder: Path, tmp_path: Path, truth: np.ndarray, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "dense"
    assert main(["reconstruct", str(sparse_folder), str(out), "--method", "interpolation"]) == 0
    assert "wrote 289 pairs (45 measured, the rest by interpolation)" in capsys.readouterr().out
    dense = load_dataset(out)
    assert len(dense.samples) == 289
    assert dense.path == PLAN
    record = dense.extra["reconstruction"]
    assert record["method"] == "interpolation"
    assert record["made_by"] == "interpolation"
    measured = record["measured"]
    assert sorted(measured) == some(45, seed=7)
    assert [s.extra["measured"] for s in dense.samples] == [k in set(measured) for k in range(289)]
    assert dense.extra["operator"] == "kim"  # the source's own records are kept
    for k in measured[:5]:
        assert np.array_equal(dense.image(k), truth[k])
    # the output is itself a dense scan: `evaluate` and `render` take it
    assert main(["render", str(out), str(tmp_path / "s.exr"), "--size", "16"]) == 0


def test_reconstruct_loses_nothing_and_names_bad_input(
    sparse_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine", encoding="utf-8")
    assert main(["reconstruct", str(sparse_folder), str(taken)]) == 2
    assert "exists and is not an empty folder; nothing was written" in capsys.readouterr().err
    assert (taken / "keep.txt").read_text(encoding="utf-8") == "mine"
    assert main(["reconstruct", str(sparse_folder), str(sparse_folder)]) == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err

    flat = tmp_path / "flat"
    assert main(["simulate", "random:3", str(flat), "--size", "8"]) == 0
    capsys.readouterr()
    assert main(["reconstruct", str(flat), str(tmp_path / "o1")]) == 2
    assert "not a hemisphere scan" in capsys.readouterr().err

    twice = tmp_path / "twice"
    pairs = [PLAN.pairs[0], PLAN.pairs[0]]
    write_dataset(twice, "x", [(*p, np.zeros((4, 4, 3), np.float32)) for p in pairs], PLAN)
    assert main(["reconstruct", str(twice), str(tmp_path / "o2")]) == 2
    assert "samples 0 and 1 are the same pair of the plan" in capsys.readouterr().err

    with pytest.raises(SystemExit):
        main(["reconstruct", str(sparse_folder), str(tmp_path / "o3"), "--method", "magic"])
    assert "invalid choice: 'magic'" in capsys.readouterr().err


def test_train_prior_refuses_report_seeds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train-prior", "--seeds", "990:1005", "--out", str(tmp_path / "p.npz")]) == 2
    assert "design seeds (below 1000)" in capsys.readouterr().err
    assert not (tmp_path / "p.npz").exists()


@pytest.mark.parametrize("grey", [False, True])
def test_a_sphere_from_the_prior_looks_up_only_the_texels_it_shows(prior: Prior, truth: np.ndarray, grey: bool) -> None:
    from btfscan.evaluation.sphere import render_from, render_sphere

    images = np.repeat(truth.mean(axis=-1, keepdims=True), 3, axis=-1) if grey else truth
    measured = some(70, seed=8)
    for light in ((0.0, 0.0), (45.0, 30.0), (70.0, 180.0)):
        fit = PriorFit(PLAN, measured, images[measured], prior)
        looked_up = render_from(fit, light, 24)
        assert "_dense" not in fit.__dict__  # no pair's whole image was made
        whole = render_sphere(fit.btf(), light, 24)
        assert np.allclose(looked_up, whole, rtol=2e-4, atol=1e-6)
        assert looked_up.max() > 0
