"""The command line end to end on a small simulated scan: simulate, plan, evaluate, cylinder, and errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from btfscan.cli import main
from btfscan.dataset import load_dataset
from btfscan.exr import read_exr


@pytest.fixture(scope="module")
def dense(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "resin"
    assert main(["simulate", "green-resin", str(out), "--size", "16"]) == 0
    return out


def test_simulate_writes_the_whole_path(dense: Path) -> None:
    ds = load_dataset(dense)
    assert len(ds.samples) == 159
    assert ds.samples[0].angles() == {"theta_l": 89.0, "phi_l": 180.0, "theta_v": 79.0, "phi_v": 180.0}
    assert ds.image(0).shape == (16, 16, 3)


def test_plan_prints_the_chosen_samples_as_json(dense: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(dense), "--strategy", "uniform", "-n", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["strategy"] == "uniform"
    assert [(s["theta_v"], s["phi_v"], s["theta_l"], s["phi_l"]) for s in out["samples"]] == [
        (79, 180, 89, 180),
        (0, 0, 10, 180),
        (79, 0, 69, 0),
    ]


def test_plan_as_a_table(dense: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(dense), "-n", "30"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("adaptive, n = 30")
    assert len(lines) == 31


def test_evaluate_writes_table_scores_and_plots(
    dense: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ev"
    code = main(["evaluate", str(dense), "--n", "5:7", "--out", str(out), "--placement-n", "6"])
    assert code == 0
    printed = capsys.readouterr().out
    assert printed.startswith("| n | SSIM adaptive | SSIM paper | SSIM uniform |")
    scores = json.loads((out / "scores.json").read_text())["scores"]
    assert {(s["strategy"], s["n"]) for s in scores} == {
        (st, n) for st in ("adaptive", "paper", "uniform") for n in (5, 6, 7)
    }
    assert all(0 < s["ssim"] <= 1 for s in scores)
    for name in ("ssim.png", "ssim.html", "placement.png", "placement.html", "table.md"):
        assert (out / name).stat().st_size > 0, name
    with Image.open(out / "placement.png") as im:
        assert im.size[0] > 100


def test_cylinder_png_and_exr(dense: Path, tmp_path: Path) -> None:
    assert main(["cylinder", str(dense), str(tmp_path / "c.png"), "--width", "64"]) == 0
    with Image.open(tmp_path / "c.png") as im:
        assert im.size == (64, 16)
        assert im.mode == "RGB"
    assert (
        main(["cylinder", str(dense), str(tmp_path / "c.exr"), "--strategy", "paper", "-n", "8", "--width", "64"]) == 0
    )
    assert read_exr(tmp_path / "c.exr").shape == (16, 64, 3)


def test_bad_input_gives_a_one_line_error_and_exit_2(
    dense: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(dense, broken)
    (broken / "images/00007.exr").write_bytes(b"\x76\x2f\x31\x01 truncated")
    assert main(["plan", str(broken), "--strategy", "uniform", "-n", "159"]) == 2
    err = capsys.readouterr().err
    assert "btfscan: error:" in err
    assert "00007.exr" in err
    assert main(["cylinder", str(dense), str(tmp_path / "c.jpg")]) == 2
    assert "must end in .png or .exr" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", str(dense), "--strategies", "best"])
    assert "unknown strategy 'best'; known: adaptive, paper, uniform" in capsys.readouterr().err


def test_the_installed_command_runs() -> None:
    exe = Path(sys.executable).parent / "btfscan"
    result = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=False)
    assert result.returncode == 0
    for verb in ("simulate", "plan", "evaluate", "cylinder", "experiment"):
        assert verb in result.stdout


def test_experiment_reproduces_the_papers_table_on_small_images(tmp_path: Path) -> None:
    args = ["experiment", "--out", str(tmp_path / "a"), "--size", "16", "--n", "29:30", "--no-flip"]
    assert main([*args, "--materials", "green-resin,black-velvet"]) == 0
    summary = (tmp_path / "a/summary.md").read_text()
    assert "| green-resin (green resin) |" in summary
    assert "0.999 | 0.969 |" in summary
    # the margins over every n asked, and FLIP only where it was measured
    margins = next(line for line in summary.splitlines() if line.startswith("| green-resin | "))
    cells = [c.strip() for c in margins.strip("|").split("|")]
    assert [float(c) for c in (cells[1], cells[2], cells[4], cells[5])]  # signed numbers
    assert cells[3] in ("29", "30")
    assert cells[6] in ("29", "30")
    assert cells[7] == "not measured"
    data = json.loads((tmp_path / "a/summary.json").read_text())
    assert set(data) == {"green-resin", "black-velvet"}
    assert np.isfinite([s["ssim"] for s in data["green-resin"]["scores"]]).all()
    assert not (tmp_path / "a/datasets").exists()  # rendered in memory unless asked to keep them


def test_experiment_keeps_and_reuses_its_dense_scans_when_asked(tmp_path: Path) -> None:
    args = ["experiment", "--out", str(tmp_path / "a"), "--size", "16", "--n", "30", "--no-flip"]
    keep = [*args, "--materials", "beige-fleece", "--datasets", str(tmp_path / "ds")]
    assert main(keep) == 0
    manifest = tmp_path / "ds/beige-fleece-16/manifest.json"
    assert len(load_dataset(manifest.parent).samples) == 159
    before = manifest.stat().st_mtime_ns
    assert main(keep) == 0
    assert manifest.stat().st_mtime_ns == before
    in_memory = json.loads((tmp_path / "a/summary.json").read_text())
    assert main([*args, "--materials", "beige-fleece"]) == 0
    assert json.loads((tmp_path / "a/summary.json").read_text()) == in_memory  # same scores either way


def test_a_point_the_dense_scan_lacks_is_named_with_the_nearest(
    dense: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sparse = tmp_path / "sparse"
    shutil.copytree(dense, sparse)
    obj = json.loads((sparse / "manifest.json").read_text())
    obj["samples"] = [s for s in obj["samples"] if s["image"] != "images/00080.exr"]  # t = 1
    (sparse / "manifest.json").write_text(json.dumps(obj))
    assert main(["plan", str(sparse), "--strategy", "uniform", "-n", "159"]) == 2
    assert "no image at t=1; the nearest is t=0" in capsys.readouterr().err


def test_every_argument_of_every_command_says_what_it_is(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from btfscan.cli import build_parser

    def silent(parser: argparse.ArgumentParser, path: str) -> list[str]:
        found = []
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    found += silent(sub, f"{path} {name}")
            elif not action.help:
                found.append(f"{path} {'/'.join(action.option_strings) or action.dest}")
        return found

    assert silent(build_parser(), "btfscan") == []
    with pytest.raises(SystemExit):
        main(["submit", "--help"])
    shown = capsys.readouterr().out
    assert "{adaptive,paper,uniform}" in shown  # the choices are listed
    with pytest.raises(SystemExit):
        main(["jobs", "--help"])
    assert "{queued,running,paused,completed,failed,cancelled}" in capsys.readouterr().out


def test_a_long_command_away_from_a_terminal_says_how_far_it_is(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from btfscan.cli import args

    assert (
        args.progress_line("evaluate", 42, 168, 310) == "evaluate: 42 of 168 (25 %), 5 min 10 s, about 15 min 30 s left"
    )
    assert args.progress_line("evaluate", 168, 168, 4000) == "evaluate: 168 of 168 (100 %), 1 h 6 min"
    assert list(args.bar("fast")(range(5))) == [0, 1, 2, 3, 4]  # quicker than a line's interval: only the end
    assert capsys.readouterr().err.splitlines() == ["fast: 5 of 5 (100 %), 0 s"]
    monkeypatch.setattr(args, "PLAIN_EVERY_S", 0.0)
    assert list(args.bar("each")(iter("abc"))) == ["a", "b", "c"]  # not sized: listed first, for the total
    assert [line.split(" (")[0] for line in capsys.readouterr().err.splitlines()] == [
        "each: 1 of 3",
        "each: 2 of 3",
        "each: 3 of 3",
    ]
    # a whole command, its stderr a pipe (as under nohup or in a script's log)
    done = subprocess.run(
        [sys.executable, "-m", "btfscan.cli", "simulate", "green-resin", str(tmp_path / "d"), "--size", "8"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "simulate green-resin: 159 of 159 (100 %)" in done.stderr
