"""The sphere: its geometry, its score, and `evaluate` / `render` on a small dense hemisphere scan."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from btfscan.cli import main
from btfscan.dataset import DatasetError, load_dataset
from btfscan.evaluation import sphere
from btfscan.evaluation.sphere import DenseHemisphere, render_sphere, score_samples, sphere_pixels
from btfscan.exr import read_exr


def local_at_centre(light: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    px = sphere_pixels(64, light, (16, 16))
    centre = int(np.argmin((px.rows - 31.5) ** 2 + (px.cols - 31.5) ** 2))
    return px.lights[centre], px.views[centre]


def test_at_the_centre_the_local_frame_is_the_cameras() -> None:
    light, view = local_at_centre((0.0, 0.0))
    assert np.allclose(view, [0, 0, 1], atol=0.03)
    assert np.allclose(light, view)  # frontal: light from the camera
    light, _ = local_at_centre((45.0, 0.0))
    assert np.allclose(light, [np.sin(np.pi / 4), 0, np.cos(np.pi / 4)], atol=0.03)  # local phi = 0
    light, _ = local_at_centre((45.0, 90.0))
    assert np.allclose(light, [0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=0.03)


def test_shadow_disk_and_texels() -> None:
    front = sphere_pixels(32, (0.0, 0.0), (16, 16))
    grazing = sphere_pixels(32, (70.0, 0.0), (16, 16))
    assert len(front.rows) == front.disk.sum()  # a frontal light reaches every pixel it sees
    assert len(grazing.rows) < 0.75 * front.disk.sum()  # a grazing one leaves the far side in shadow
    assert grazing.cols.mean() > front.cols.mean()  # ... lit on the side it comes from
    assert np.all(front.lights[:, 2] >= 0)
    assert np.all(front.views[:, 2] >= 0)
    assert front.texel_rows.min() == 0
    assert front.texel_rows.max() == 15
    assert front.texel_cols.min() == 0
    assert front.texel_cols.max() == 15
    with pytest.raises(ValueError, match="at least 8 pixels"):
        sphere_pixels(4, (0.0, 0.0), (16, 16))


@pytest.fixture(scope="module")
def dense(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hemi") / "dense"
    assert main(["simulate", "random:1002", str(out), "--plan", "rings:40,80", "--size", "16"]) == 0
    return out


def test_a_render_made_in_chunks_is_the_render_made_at_once_and_stops_when_cancelled(
    dense: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scan = DenseHemisphere.from_dataset(load_dataset(dense))
    btf = scan.interpolator(scan.replay("uniform", 40))
    whole = render_sphere(btf, (30.0, 45.0), 64)
    monkeypatch.setattr(sphere, "CHUNK", 97)  # thousands of lit pixels: many chunks, the last one short
    assert np.array_equal(render_sphere(btf, (30.0, 45.0), 64), whole)
    checks = []

    def cancelled() -> bool:
        checks.append(1)
        return len(checks) == 5

    with pytest.raises(sphere.RenderCancelled):
        render_sphere(btf, (30.0, 45.0), 64, cancelled=cancelled)
    assert len(checks) == 5  # stopped at the check that said so


def test_the_score_is_one_for_the_whole_scan_and_lower_for_a_few(dense: Path) -> None:
    scan = DenseHemisphere.from_dataset(load_dataset(dense))
    assert len(scan.plan.pairs) == 256  # 16 directions x 16
    whole = score_samples(scan, list(range(256)))
    assert whole.sphere == pytest.approx(1.0)
    assert whole.unsampled == 0.0
    few = score_samples(scan, scan.replay("uniform", 20))
    assert -1.0 <= few.sphere < 0.999
    assert 0.0 < few.unsampled <= 2.0
    more = score_samples(scan, scan.replay("uniform", 120))
    assert more.unsampled < few.unsampled


def test_evaluate_and_render_work_on_a_hemisphere_scan(
    dense: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    out = tmp_path / "eval"
    assert main(["evaluate", str(dense), "--n", "20,60", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| 20 | 7.8% |" in text
    assert "sphere adaptive" in text
    data = json.loads((out / "scores.json").read_text(encoding="utf-8"))
    assert {(r["strategy"], r["n"]) for r in data["scores"]} == {
        (s, n) for s in ("adaptive", "paper", "uniform") for n in (20, 60)
    }
    assert all(len(r["samples"]) == r["n"] and len(r["per_light"]) == 3 for r in data["scores"])

    png, exr = tmp_path / "s.png", tmp_path / "s.exr"
    assert main(["render", str(dense), str(png), "--light", "45,0", "--size", "48"]) == 0
    assert "from 256 samples" in capsys.readouterr().out
    assert main(["render", str(dense), str(exr), "--light", "70,180", "--strategy", "adaptive", "-n", "30"]) == 0
    assert "from 30 samples" in capsys.readouterr().out
    image = read_exr(exr)
    assert image.shape == (16, 16, 3)
    assert image[:, :4].max() > 0
    assert image[:, -3:].max() == 0
    assert png.stat().st_size > 0

    with pytest.raises(SystemExit):
        main(["render", str(dense), str(png), "--light", "95,0"])
    assert "argument --light: '95,0' is not THETA,PHI" in capsys.readouterr().err
    assert main(["render", str(dense), str(tmp_path / "s.jpg")]) == 2
    assert "must end in .png or .exr" in capsys.readouterr().err
    assert main(["evaluate", str(dense), "--n", "300"]) == 2
    assert "at most the plan's 256 pairs" in capsys.readouterr().err


@pytest.fixture(scope="module")
def on_rig(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rig") / "dense"
    assert main(["simulate", "random:1003", str(out), "--plan", "ubo81", "--size", "8", "--on-rig"]) == 0
    return out


def test_a_dense_scan_is_every_pair_its_rig_reaches(on_rig: Path, capsys: pytest.CaptureFixture[str]) -> None:
    manifest = json.loads((on_rig / "manifest.json").read_text(encoding="utf-8"))
    assert len(manifest["samples"]) == 6480
    assert len(manifest["left_out"]) == 81  # light = view: the light arm would block the camera
    assert all(e["theta_l"] == e["theta_v"] and e["phi_l"] == e["phi_v"] for e in manifest["left_out"])
    assert all("camera" in e["reason"] for e in manifest["left_out"])
    scan = DenseHemisphere.from_dataset(load_dataset(on_rig))
    assert len(scan.plan.pairs) == 6480
    assert scan.plan.size == 6561
    capsys.readouterr()
    assert main(["plan", str(on_rig), "--strategy", "adaptive", "-n", "40", "--json"]) == 0
    planned = json.loads(capsys.readouterr().out)["samples"]
    assert len(planned) == 40
    assert not any((s["theta_l"], s["phi_l"]) == (s["theta_v"], s["phi_v"]) for s in planned)
    score = score_samples(scan, scan.replay("uniform", 131), method="interpolation", unsampled=False)
    assert 0.0 < score.sphere < 1.0


def test_left_out_pairs_that_are_not_the_plans_are_refused(on_rig: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(on_rig, copy)
    manifest = json.loads((copy / "manifest.json").read_text(encoding="utf-8"))
    manifest["left_out"][3] = {"theta_l": 10, "phi_l": 0, "theta_v": 0, "phi_v": 0, "reason": "x"}
    (copy / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    with pytest.raises(DatasetError, match=r"left_out\[3\]: light .* are not a pair of the plan"):
        load_dataset(copy)
    manifest["left_out"][3] = {"theta_l": 0, "phi_l": 0, "theta_v": 0, "phi_v": 0}
    (copy / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    with pytest.raises(DatasetError, match=r"left_out\[3\]: reason must be a non-empty string"):
        load_dataset(copy)
    del manifest["left_out"]  # without it the 81 pairs are missing: not dense, and said so
    (copy / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    with pytest.raises(DatasetError, match="81 of the plan's 6561 pairs have no image"):
        DenseHemisphere.from_dataset(load_dataset(copy))
