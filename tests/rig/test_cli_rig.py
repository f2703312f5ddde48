"""`btfscan rig` against each simulated controller from the command line, and `btfscan simulate-controller`."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from btfscan.cli import main
from btfscan.exr import read_exr

EXE = str(Path(sys.executable).parent / "btfscan")


@pytest.fixture(params=["shot", "az", "shot --pty", "az --pty"])
def controller(request: pytest.FixtureRequest) -> Iterator[tuple[str, str]]:
    proc = subprocess.Popen(
        [EXE, "simulate-controller", *request.param.split(), "--time-scale", "0.02"],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    url = line.split(" at ")[1].split()[0]
    yield request.param.split()[0], url
    proc.terminate()
    proc.wait(10)
    proc.stdout.close()


def config(tmp_path: Path, kind: str, url: str) -> Path:
    path = tmp_path / "lab.toml"
    parity = "N"
    path.write_text(
        f"""
[[rig]]
name = "bench"
[rig.stage]
kind = "{kind}"
url = "{url}"
parity = "{parity}"
timeout = 0.5
[rig.camera]
kind = "virtual"
material = "stainless-sus2b"
size = 32
"""
    )
    return path


def test_rig_commands_against_a_simulated_controller(
    controller: tuple[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    kind, url = controller
    cfg = ["rig", "--config", str(config(tmp_path, kind, url)), "--rig", "bench"]
    assert main([*cfg, "move", "--light", "30,180", "--view", "20,0"]) == 0
    out = capsys.readouterr().out
    assert "light  theta 30.000 phi 180.000   view  theta 20.000 phi 0.000" in out
    assert main([*cfg, "status"]) == 0  # the controller kept its position between commands
    assert "pan    20.000" in capsys.readouterr().out
    assert main([*cfg, "capture", str(tmp_path / "c.exr"), "--exposures-ms", "1,4,16"]) == 0
    assert read_exr(tmp_path / "c.exr").shape == (32, 32, 3)
    assert main([*cfg, "home"]) == 0
    assert "pan     0.000" in capsys.readouterr().out
    assert main([*cfg, "move", "--axes", "tilt=120"]) == 2
    assert "tilt 120.000 deg is beyond its limit 90 by 30.000 deg" in capsys.readouterr().err


def test_rig_command_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["rig", "--rig", "nope", "status"]) == 2
    assert "no rig 'nope' in the configuration; it has sim" in capsys.readouterr().err
    assert main(["rig", "move", "--axes", "yaw=3"]) == 2
    assert "unknown axis 'yaw'" in capsys.readouterr().err
    assert main(["rig", "move"]) == 2
    assert "give --axes" in capsys.readouterr().err
    broken = config(tmp_path, "shot", "socket://127.0.0.1:9")  # nothing listens on the discard port
    assert main(["rig", "--config", str(broken), "status"]) == 3
    assert "rig error: SHOT-304GS at socket://127.0.0.1:9: cannot open the port" in capsys.readouterr().err


def test_calibrate_end_to_end_on_a_camera_mode_rig(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from btfscan.store.db import make_engine
    from btfscan.store.models import CalibrationRow

    cfg = tmp_path / "cam.toml"
    cfg.write_text(
        "[[rig]]\nname = 'cam'\n[rig.stage]\nkind = 'simulated'\ntime_scale = 0\n"
        "[rig.camera]\nkind = 'virtual'\nmode = 'camera'\nmaterial = 'random:5'\nsize = 64\n"
    )
    archive, url = tmp_path / "archive", f"sqlite:///{tmp_path / 'lab.db'}"
    assert main(["calibrate", "targets", "--config", str(cfg), "--out", str(tmp_path / "print"), "--dpi", "100"]) == 0
    plate, board = (cv2.imread(str(tmp_path / "print" / n), cv2.IMREAD_GRAYSCALE) for n in ("plate.png", "board.png"))
    assert plate.shape == (433, 433)  # 110 mm at 100 dpi
    assert board.shape == (441, 606)  # 112 x 154 mm
    assert main(["rig", "--config", str(cfg), "--archive", str(archive), "status"]) == 0
    assert "camera not calibrated (run `btfscan calibrate all --rig cam`)" in capsys.readouterr().out
    assert main(["db", "--url", url, "upgrade"]) == 0
    assert main(["calibrate", "all", "--config", str(cfg), "--archive", str(archive), "--url", url, "--by", "ana"]) == 0
    out = capsys.readouterr().out
    assert "rig cam: calibration saved in" in out
    assert "recorded in the database" in out
    assert main(["rig", "--config", str(cfg), "--archive", str(archive), "status"]) == 0
    status = capsys.readouterr().out
    for step in ("dark", "flat", "camera", "rig", "colour"):
        assert f"  {step:7s} 20" in status  # each part with when it was made
    assert main(["rig", "--config", str(cfg), "--archive", str(archive), "capture", str(tmp_path / "s.exr")]) == 0
    assert read_exr(tmp_path / "s.exr").shape == (64, 64, 3)  # rectified to the texel grid
    engine = make_engine(url)
    with Session(engine) as s:
        assert [r.by for r in s.scalars(select(CalibrationRow))] == ["ana"]
    engine.dispose()
    plain = tmp_path / "plain.toml"
    plain.write_text(cfg.read_text().replace("mode = 'camera'\n", ""))
    assert main(["calibrate", "all", "--config", str(plain), "--archive", str(archive)]) == 2
    assert "renders texture space itself" in capsys.readouterr().err
