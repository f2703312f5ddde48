"""`btfscan rig ...` for commissioning a rig by hand, `btfscan calibrate ...` for its camera, and
`btfscan simulate-controller ...` to stand in for a controller.

Thin shells over `btfscan.rig`; every rig fault ends the command with a one-line message naming the axis.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import sessionmaker

from btfscan.cli.db import database_url
from btfscan.exr import write_exr
from btfscan.geometry import Direction
from btfscan.rig.calibrate import STEPS, CalibrationError, Record, calibrate, latest, load, save
from btfscan.rig.config import build_rig, load_config, select_rig
from btfscan.rig.kinematics import AXIS_NAMES, Axes
from btfscan.rig.optics import Board, Plate
from btfscan.rig.rectify import Rectifier
from btfscan.rig.rig import Rig
from btfscan.rig.sim_az import AzSimulator
from btfscan.rig.sim_shot import ShotSimulator
from btfscan.service.calibration import record
from btfscan.store.db import SchemaOutdated, check_schema, make_engine


def _axes_text(axes: Axes) -> str:
    return "  ".join(f"{n} {getattr(axes, n):9.3f}" for n in AXIS_NAMES)


def _direction(text: str, what: str) -> Direction:
    try:
        theta, phi = (float(v) for v in text.split(","))
        return Direction(theta, phi % 360.0)
    except ValueError as e:
        raise ValueError(f"--{what} {text!r}: expected THETA,PHI in degrees ({e})") from None


def _parse_axes(text: str) -> Axes:
    values: dict[str, float] = {}
    for part in text.split(","):
        name, _, value = part.partition("=")
        if name.strip() not in AXIS_NAMES:
            raise ValueError(f"--axes: unknown axis {name.strip()!r}; the axes are {', '.join(AXIS_NAMES)}")
        try:
            values[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--axes: {name.strip()} needs a number of degrees, got {value!r}") from None
    return Axes(**values)


async def _status(rig: Rig, a: argparse.Namespace) -> None:
    if rig.raw:
        folder = latest(a.archive, rig.name)
        if folder is None:
            print(f"rig {rig.name}: camera not calibrated (run `btfscan calibrate all --rig {rig.name}`)")
        else:
            print(f"rig {rig.name}: calibration {folder}\n{load(folder).summary()}")
    s = await rig.stage.status()
    axes = s.position
    print(f"rig {rig.name}: {'busy' if s.busy else 'idle'}")
    print(f"  axes   {_axes_text(axes)}")
    try:
        light, view = rig.kinematics.forward(axes)
        print(f"  light  theta {light.theta:.3f} phi {light.phi:.3f}   view  theta {view.theta:.3f} phi {view.phi:.3f}")
    except ValueError as e:
        print(f"  pose   {e}")
    if s.limits:
        print(f"  limit sensors: {', '.join(s.limits)}")
    if s.alarm:
        print(f"  alarm: {s.alarm}")


async def _home(rig: Rig, a: argparse.Namespace) -> None:
    await rig.stage.home()
    print(f"homed: {_axes_text(await rig.stage.wait_idle(120))}")


async def _move(rig: Rig, a: argparse.Namespace) -> None:
    if a.axes:
        if a.light or a.view:
            raise ValueError("give either --axes or --light and --view, not both")
        reached = await rig.move_to(_parse_axes(a.axes))
    elif a.light and a.view:
        reached = await rig.point(_direction(a.light, "light"), _direction(a.view, "view"))
    else:
        raise ValueError("give --axes pan=..,tilt=..,roll=..,light=.. or both --light THETA,PHI and --view THETA,PHI")
    light, view = rig.kinematics.forward(reached)
    print(f"at     {_axes_text(reached)}")
    print(f"light  theta {light.theta:.3f} phi {light.phi:.3f}   view  theta {view.theta:.3f} phi {view.phi:.3f}")


async def _capture(rig: Rig, a: argparse.Namespace) -> None:
    if rig.raw:  # raw frames: the newest calibration makes the texture-space image
        folder = latest(a.archive, rig.name)
        if folder is None:
            raise CalibrationError(
                f"rig {rig.name} is not calibrated: run `btfscan calibrate all --rig {rig.name}` first"
            )
        rig.processor = Rectifier(load(folder).calibration, rig.kinematics, rig.texels)
    exposures = tuple(float(e) / 1000.0 for e in a.exposures_ms.split(",")) if a.exposures_ms else None
    image, used = await rig.capture_hdr(exposures)
    write_exr(a.out, image)
    bracket = ", ".join(f"{e * 1000:g}" for e in used) or "n/a"
    print(f"wrote {a.out} ({image.shape[1]}x{image.shape[0]}, exposures {bracket} ms)")


def cmd_rig(a: argparse.Namespace) -> None:
    rig = build_rig(select_rig(load_config(a.config), a.rig))
    action = {"status": _status, "home": _home, "move": _move, "capture": _capture}[a.rig_command]

    async def go() -> None:
        try:
            await rig.prepare()
            await action(rig, a)
        finally:
            await rig.stage.close()

    asyncio.run(go())


PROMPTS = {
    "dark": "Cap the lens (light off, enclosure closed)",
    "flat": "Put the diffuser over the lens, evenly lit",
    "board": "Mount the ChArUco board (11 x 8 squares of 14 mm, markers 10.5 mm, DICT_5X5_100) where the plate goes",
    "chart": "Mount the colour chart (4 x 6 patches of 14 mm) where the plate goes",
    "sample": "Mount the sample plate (its marker frame and white reference) on the stage",
}


def operator() -> Callable[[str], Awaitable[None]]:
    """`present` for a real rig: ask the operator to put the target in front of the camera."""

    async def present(target: str) -> None:
        text = f"{PROMPTS[target]}, then press Enter: "
        await asyncio.to_thread(input, text)

    return present


def write_targets(out: Path, texels: int, dpi: int = 600) -> list[Path]:
    """Printable targets at `dpi`: the plate's marker frame (the sample's place grey), the ChArUco board."""
    out.mkdir(parents=True, exist_ok=True)
    plate, board = Plate(texels=texels), Board()
    per_mm = dpi / 25.4
    side = round(plate.side_texels * plate.pitch * per_mm)
    frame = cv2.resize(plate.albedo, (side, side), interpolation=cv2.INTER_NEAREST)
    picture = np.where(frame >= plate.paper, 255, 0).astype(np.uint8)
    lo, hi = round(side * (0.5 - plate.sample_mm / 2 / (plate.side_texels * plate.pitch))), 0
    hi = side - lo
    picture[lo:hi, lo:hi] = 128  # where the sample goes
    r, c = (round(x * plate.pitch * per_mm) for x in plate.white_slot)
    m = round(plate.marker_texels * plate.pitch * per_mm)
    cv2.rectangle(picture, (c, r), (c + m - 1, r + m - 1), 128, max(1, round(per_mm / 4)))  # the white standard
    w, h = (round(s * per_mm) for s in board.size_mm)
    written = [out / "plate.png", out / "board.png"]
    cv2.imwrite(str(written[0]), picture, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    cv2.imwrite(str(written[1]), board.charuco.generateImage((w, h), marginSize=0, borderBits=1))
    return written


def cmd_calibrate(a: argparse.Namespace) -> None:
    if a.step == "targets":
        spec = select_rig(load_config(a.config), a.rig)
        for path in write_targets(a.out, int(spec.camera.get("size", 512)), a.dpi):
            print(f"wrote {path} ({a.dpi} dpi: print at 100 %)")
        return
    spec = select_rig(load_config(a.config), a.rig)
    rig = build_rig(spec)
    if not rig.raw:
        raise ValueError(
            f"rig {spec.name}'s camera renders texture space itself (a virtual camera in texture mode): nothing to "
            'calibrate; give it [rig.camera] mode = "camera", or use a real camera'
        )
    steps = STEPS if a.step == "all" else (a.step,)
    present = getattr(rig.camera, "present", None) or operator()
    previous_folder = latest(a.archive, rig.name)
    previous = load(previous_folder) if previous_folder is not None else None

    async def go() -> Record:
        try:
            await rig.prepare()
            return await calibrate(rig, steps, present, previous)
        finally:
            await rig.stage.close()

    made = asyncio.run(go())
    folder = save(made, a.archive)
    print(f"rig {rig.name}: calibration saved in {folder}\n{made.summary()}")
    url = database_url(a)
    try:
        engine = make_engine(url)
        check_schema(engine)
        record(sessionmaker(engine, expire_on_commit=False), made, folder, a.archive, a.by)
        print(f"recorded in the database {engine.url.render_as_string(hide_password=True)}")
        engine.dispose()
    except (SchemaOutdated, OperationalError) as e:
        print(f"not recorded in a database ({e}); the server records it when it next uses the rig")


def cmd_simulate_controller(a: argparse.Namespace) -> None:
    device: Any
    if a.controller == "shot":
        device = ShotSimulator(time_scale=a.time_scale)
        url = device.serve_pty() if a.pty else f"socket://{a.host}:{device.serve_tcp(a.host, a.port)}"
    else:
        device = AzSimulator(time_scale=a.time_scale)
        url = device.serve_pty() if a.pty else f"socket://{a.host}:{device.start(a.host, a.port)}"
    print(f"simulated {a.controller} controller at {url}  (Ctrl-C ends it)", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        device.close()


ARCHIVE = os.environ.get("BTFSCAN_ARCHIVE", "archive")


def archive_folder(text: str) -> Path:
    """An archive folder for calibrations; object storage is refused by name (never made a folder `s3:`)."""
    if "://" in text:
        raise argparse.ArgumentTypeError(
            f"{text} is not a folder: `btfscan rig` and `btfscan calibrate` keep calibrations in an archive folder "
            "(give --archive FOLDER, then `btfscan archive migrate FOLDER ...` it into the bucket)"
        )
    return Path(text)


def add_commands(sub: Any) -> None:
    r = sub.add_parser("rig", help="commission a rig by hand: status, home, move, capture")
    r.add_argument("--config", type=Path, help="rig configuration (TOML); default: the embedded simulated rig")
    r.add_argument("--rig", help="which rig of the configuration (default: the first)")
    r.add_argument(
        "--archive", type=archive_folder, default=ARCHIVE, help="archive folder, where calibrations are kept"
    )
    verbs = r.add_subparsers(dest="rig_command", required=True)
    verbs.add_parser("status", help="position, pose, busy, limit sensors and alarms")
    verbs.add_parser("home", help="send every axis home and wait")
    m = verbs.add_parser("move", help="move to axis positions or to light and view directions")
    m.add_argument("--axes", help="pan=..,tilt=..,roll=..,light=.. in degrees (omitted axes go to 0)")
    m.add_argument("--light", help="THETA,PHI of the light in the sample frame")
    m.add_argument("--view", help="THETA,PHI of the view in the sample frame")
    c = verbs.add_parser("capture", help="an HDR capture at the current pose, as an EXR")
    c.add_argument("out", type=Path, help="OUT.exr (linear radiance)")
    c.add_argument("--exposures-ms", help="comma-separated exposures (default: the rig's bracket)")
    r.set_defaults(func=cmd_rig)

    k = sub.add_parser("calibrate", help="calibrate a rig's camera: dark, flat, camera (lens), rig (pose), colour")
    k.add_argument("step", choices=["all", *STEPS, "targets"], help="one step, all in order, or targets to print")
    k.add_argument("--out", type=Path, default=Path("targets"), help="targets: where the PNGs go")
    k.add_argument("--dpi", type=int, default=600, help="targets: the printer's resolution")
    k.add_argument(
        "--config",
        type=Path,
        default=os.environ.get("BTFSCAN_CONFIG") or None,
        help="rig configuration (TOML; default: $BTFSCAN_CONFIG, else the embedded simulated rig)",
    )
    k.add_argument("--rig", help="which rig of the configuration (default: the first)")
    k.add_argument(
        "--archive",
        type=archive_folder,
        default=ARCHIVE,
        help="archive folder (default: $BTFSCAN_ARCHIVE, else ./archive)",
    )
    k.add_argument(
        "--url", help="database URL to record it in (default: $BTFSCAN_DATABASE_URL, else sqlite:///btfscan.db)"
    )
    k.add_argument("--by", default=os.environ.get("USER", ""), help="who calibrated (recorded)")
    k.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("simulate-controller", help="a simulated SHOT-304GS or AZ controller on a pty or TCP port")
    s.add_argument("controller", choices=["shot", "az"], help="shot: SHOT-304GS (ASCII); az: AZ drivers (Modbus)")
    s.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal (no parity: use N)")
    s.add_argument("--host", default="127.0.0.1", help="TCP address (default 127.0.0.1)")
    s.add_argument("--port", type=int, default=0, help="TCP port (0: any free one)")
    s.add_argument("--time-scale", type=float, default=1.0, help="1: real motion timing, 0: instant")
    s.set_defaults(func=cmd_simulate_controller)
