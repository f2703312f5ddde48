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
