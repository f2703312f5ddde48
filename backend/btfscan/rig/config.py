"""Rig configuration: one or many rigs in a TOML file, checked key by key, and built into `Rig` objects.

Contract: `load_config(path)` returns the rig specs or raises `ConfigError` naming the file, the key and the
problem; `build_rig(spec)` opens the stage and camera a spec describes. `DEFAULT_CONFIG` is the embedded rig.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from btfscan.dataset import DenseScan, load_dataset
from btfscan.materials import Material, check_material, material_names
from btfscan.rig.az import AzStage
from btfscan.rig.camera import ReplayCamera, VirtualCamera
from btfscan.rig.kinematics import AXIS_NAMES, AxisLimit, Kinematics
from btfscan.rig.motion import Profile
from btfscan.rig.perspective import PerspectiveCamera
from btfscan.rig.rig import Rig
from btfscan.rig.shot import ShotStage
from btfscan.rig.stage import AxisConfig, SimulatedStage, Stage, default_axes

DEFAULT_CONFIG = """
# The embedded default: one simulated rig, the virtual camera on green resin, motion at a tenth of real time.
[[rig]]
name = "sim"
exposures_ms = [0.25, 1, 4, 16, 64]

[rig.stage]
kind = "simulated"
time_scale = 0.1

[rig.camera]
kind = "virtual"
material = "green-resin"
size = 512
"""

STAGE_KINDS = ("simulated", "shot", "az")
CAMERA_KINDS = ("virtual", "replay", "genicam")
CAMERA_MODES = ("texture", "camera")  # the virtual camera renders texture space, or what a real camera sees


# Every key a rig file may hold, table by table, with what it means and its default. The parser accepts exactly
# these (any other key is an error naming it) and the documentation's reference lists them from here.
KEYS: dict[str, dict[str, str]] = {
    "rig": {
        "name": "the rig's name (unique in the file): what jobs, workers and the dashboard call it",
        "exposures_ms": "the HDR bracket in milliseconds, merged per sample (default [0.25, 1, 4, 16, 64])",
        "min_light_to_camera": "degrees the light arm must stay from the camera (default 5.0)",
        "stage": "the stage controller (table below)",
        "camera": "the camera (table below)",
    },
    "rig.stage": {
        "kind": "simulated | shot (Sigma Koki SHOT-304GS) | az (Oriental Motor AZ drivers over Modbus)",
        "url": "shot, az: the controller's port: /dev/ttyUSB0, socket://host:port; az also modbus-tcp://host:port",
        "baudrate": "shot, az: serial speed (default 9600 for shot, 115200 for az)",
        "parity": "shot, az: N | E | O (default N for shot, E for az, the drivers' factory setting)",
        "rtscts": "shot: RTS/CTS hardware flow control (default true)",
        "timeout": "shot, az: seconds to wait for a reply (default 1.0 for shot, 0.5 for az)",
        "retries": "shot, az: times a command that is safe to repeat is sent again after a timeout (default 2)",
        "device_ids": "az: the Modbus device id of each axis, e.g. {pan = 1, tilt = 2, roll = 3, light = 4}",
        "time_scale": "simulated: motion time relative to real time (1 real, 0 instant; default 1.0)",
        "axes": "per axis (pan, tilt, roll, light) a table of the keys below; missing ones keep the paper's stage",
    },
    "rig.stage.axes.AXIS": {
        "low": "soft limit, degrees (pan -90, tilt 0; roll and light are endless unless given)",
        "high": "soft limit, degrees (pan 90, tilt 90)",
        "pulses_per_degree": "controller pulses per degree (500; tilt 1000)",
        "speed": "top speed, degrees per second (pan 20, tilt 10, roll 30, light 20)",
        "accel": "acceleration, degrees per second squared (pan 40, tilt 20, roll 60, light 40)",
    },
    "rig.camera": {
        "kind": "virtual | replay | genicam",
        "material": "virtual: what it renders for jobs that name no simulated material (a library name or random:SEED)",
        "mode": "virtual: texture (images in texture space, default) | camera (what a real camera sees: camera mode)",
        "size": "virtual, genicam: the texel grid's side, 8..4096 (default 512); camera mode rectifies to it",
        "seed": "virtual: the seed of the material's maps and the sensor noise (default 0)",
        "dataset": "replay: the dense dataset folder whose images it serves",
        "cti": "genicam: the GenTL producer file (.cti) of the camera's SDK",
        "device": "genicam: which device of the producer, from 0 (default 0)",
        "fetch_timeout": "genicam: seconds to wait for a frame (default 2.0)",
        "black_level": "genicam: the BlackLevel node's value in counts, set on raw Bayer cameras",
    },
}


class ConfigError(ValueError):
    """A configuration that cannot describe a rig; names the file, the key and the problem."""


@dataclass(frozen=True)
class RigSpec:
    name: str
    stage: dict[str, Any]
    camera: dict[str, Any]
    axes: dict[str, AxisConfig]
    kinematics: Kinematics
    exposures: tuple[float, ...]
    source: str = field(default="", compare=False)


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.source}: {key}: {problem}")

    def table(self, obj: Any, key: str) -> dict[str, Any]:
        if not isinstance(obj, dict):
            raise self.fail(key, f"must be a table, got {type(obj).__name__}")
        return obj

    def number(
        self, obj: dict[str, Any], key: str, where: str, default: float | None = None, positive: bool = False
    ) -> float:
        v = obj.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(f"{where}.{key}", f"must be a number, got {v!r}")
        if positive and v <= 0:
            raise self.fail(f"{where}.{key}", f"must be positive, got {v!r}")
        return float(v)

    def choice(self, obj: dict[str, Any], key: str, where: str, options: tuple[str, ...]) -> str:
        v = obj.get(key)
        if v not in options:
            raise self.fail(f"{where}.{key}", f"{v!r} is not one of {', '.join(options)}")
        return str(v)

    def unknown(self, obj: dict[str, Any], where: str, known: set[str]) -> None:
        extra = sorted(set(obj) - known)
        if extra:
            raise self.fail(where, f"unknown key{'s' if len(extra) > 1 else ''} {', '.join(extra)}")


def parse_config(text: str, source: str = "<config>") -> list[RigSpec]:
    r = _Reader(source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML ({e})") from e
    r.unknown(doc, "(top level)", {"rig"})
    rigs = doc.get("rig")
    if not isinstance(rigs, list) or not rigs:
        raise r.fail("rig", "at least one [[rig]] table is needed")
    specs = [_rig(r, r.table(obj, f"rig[{i}]"), f"rig[{i}]") for i, obj in enumerate(rigs)]
    names = [s.name for s in specs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise r.fail("rig", f"rig names must be unique; repeated: {', '.join(dupes)}")
    return specs


def load_config(path: Path | None) -> list[RigSpec]:
    """The rigs of a TOML file, or the embedded default rig when `path` is None."""
    if path is None:
        return parse_config(DEFAULT_CONFIG, "<embedded default>")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the configuration ({e.strerror})") from e
    return parse_config(text, str(path))


def _rig(r: _Reader, obj: dict[str, Any], where: str) -> RigSpec:
    r.unknown(obj, where, set(KEYS["rig"]))
    name = obj.get("name")
    if not isinstance(name, str) or not name.strip():
        raise r.fail(f"{where}.name", f"must be a non-empty string, got {name!r}")
    stage = r.table(obj.get("stage"), f"{where}.stage")
    camera = r.table(obj.get("camera"), f"{where}.camera")
    kind = r.choice(stage, "kind", f"{where}.stage", STAGE_KINDS)
    r.unknown(stage, f"{where}.stage", set(KEYS["rig.stage"]))
    if kind != "simulated" and not isinstance(stage.get("url"), str):
        raise r.fail(f"{where}.stage.url", f"a {kind} stage needs the controller's port URL")
    if "time_scale" in stage:
        scale = r.number(stage, "time_scale", f"{where}.stage")
        if scale < 0:
            raise r.fail(f"{where}.stage.time_scale", f"must be >= 0, got {scale:g}")
    if "parity" in stage and stage["parity"] not in ("N", "E", "O"):
        raise r.fail(f"{where}.stage.parity", f"must be N, E or O, got {stage['parity']!r}")
    axes = _axes(r, stage.get("axes", {}), f"{where}.stage.axes")
    ckind = r.choice(camera, "kind", f"{where}.camera", CAMERA_KINDS)
    r.unknown(camera, f"{where}.camera", set(KEYS["rig.camera"]))
    if "mode" in camera and (ckind != "virtual" or camera["mode"] not in CAMERA_MODES):
        problem = "only a virtual camera has a mode" if ckind != "virtual" else "must be one of texture, camera"
        raise r.fail(f"{where}.camera.mode", f"{problem}, got {camera['mode']!r}")
    if "size" in camera and (
        isinstance(camera["size"], bool) or not isinstance(camera["size"], int) or not 8 <= camera["size"] <= 4096
    ):
        raise r.fail(f"{where}.camera.size", f"must be a whole number of texels from 8 to 4096, got {camera['size']!r}")
    if "black_level" in camera and (ckind != "genicam" or not isinstance(camera["black_level"], int | float)):
        raise r.fail(
            f"{where}.camera.black_level", f"a GenICam camera's black level in counts, got {camera['black_level']!r}"
        )
    if ckind == "virtual" and not _is_material(camera.get("material")):
        raise r.fail(
            f"{where}.camera.material",
            f"{camera.get('material')!r} is not one of {', '.join(material_names())}, or random:SEED",
        )
    if ckind == "replay" and not isinstance(camera.get("dataset"), str):
        raise r.fail(f"{where}.camera.dataset", "a replay camera needs the path of a dense dataset folder")
    exposures_ms = obj.get("exposures_ms", [0.25, 1, 4, 16, 64])
    if (
        not isinstance(exposures_ms, list)
        or not exposures_ms
        or not all(isinstance(e, int | float) and not isinstance(e, bool) and e > 0 for e in exposures_ms)
    ):
        raise r.fail(f"{where}.exposures_ms", f"must be a list of positive milliseconds, got {exposures_ms!r}")
    gap = r.number(obj, "min_light_to_camera", where, default=5.0)
    kin = Kinematics(
        pan=_limit(axes["pan"]),
        tilt=_limit(axes["tilt"]),
        roll=_limit(axes["roll"]),
        light=_limit(axes["light"]),
        min_light_to_camera=gap,
    )
    return RigSpec(name, stage, camera, axes, kin, tuple(e / 1000.0 for e in exposures_ms), r.source)


def _limit(c: AxisConfig) -> AxisLimit:
    """The kinematic limit of a stage axis: its soft limits, and one pulse as its resolution."""
    return AxisLimit(c.low, c.high, 1.0 / c.pulses_per_degree)


def _axes(r: _Reader, obj: Any, where: str) -> dict[str, AxisConfig]:
    obj = r.table(obj, where)
    r.unknown(obj, where, set(AXIS_NAMES))
    out = default_axes()
    for name, raw in obj.items():
        t = r.table(raw, f"{where}.{name}")
        w = f"{where}.{name}"
        r.unknown(t, w, set(KEYS["rig.stage.axes.AXIS"]))
        base = out[name]
        low = r.number(t, "low", w, base.low) if ("low" in t or base.low is not None) else None
        high = r.number(t, "high", w, base.high) if ("high" in t or base.high is not None) else None
        try:
            out[name] = replace(
                base,
                low=low,
                high=high,
                pulses_per_degree=r.number(t, "pulses_per_degree", w, base.pulses_per_degree, positive=True),
                profile=Profile(
                    r.number(t, "speed", w, base.profile.speed, positive=True),
                    r.number(t, "accel", w, base.profile.accel, positive=True),
                ),
            )
        except ValueError as e:
            raise r.fail(w, str(e)) from e
    return out


def select_rig(specs: list[RigSpec], name: str | None) -> RigSpec:
    """The spec called `name` (the first when None), or an error listing the rigs there are."""
    for spec in specs:
        if name is None or spec.name == name:
            return spec
    raise ConfigError(f"no rig {name!r} in the configuration; it has {', '.join(s.name for s in specs)}")


def build_rig(spec: RigSpec) -> Rig:
    """Open the stage and camera a spec describes (the controllers must be reachable)."""
    s = spec.stage
    stage: Stage
    if s["kind"] == "simulated":
        stage = SimulatedStage(spec.axes, time_scale=float(s.get("time_scale", 1.0)))
    elif s["kind"] == "shot":
        stage = ShotStage(
            s["url"],
            spec.axes,
            baudrate=int(s.get("baudrate", 9600)),
            parity=s.get("parity", "N"),
            rtscts=bool(s.get("rtscts", True)),
            timeout=float(s.get("timeout", 1.0)),
            retries=int(s.get("retries", 2)),
        )
    else:
        stage = AzStage(
            s["url"],
            spec.axes,
            s.get("device_ids"),
            baudrate=int(s.get("baudrate", 115200)),
            parity=s.get("parity", "E"),
            timeout=float(s.get("timeout", 0.5)),
            retries=int(s.get("retries", 2)),
        )
    c = spec.camera
    raw = False  # frames a calibration must turn into images
    if c["kind"] == "virtual":
        material = Material(c["material"], int(c.get("size", 512)), int(c.get("seed", 0)))
        camera: Any
        if c.get("mode", "texture") == "camera":
            camera, raw = PerspectiveCamera(material, stage, spec.kinematics, seed=int(c.get("seed", 0))), True
        else:
            camera = VirtualCamera(material, stage, spec.kinematics, seed=int(c.get("seed", 0)))
    elif c["kind"] == "replay":
        scan = DenseScan.from_dataset(load_dataset(Path(c["dataset"])))
        camera = ReplayCamera(scan, stage, spec.kinematics)
    else:
        from btfscan.rig.genicam import GenICamCamera  # needs the genicam extra (harvesters)

        camera = GenICamCamera(
            c.get("cti"), int(c.get("device", 0)), float(c.get("fetch_timeout", 2.0)), black_level=c.get("black_level")
        )
        raw = camera.raw
    return Rig(spec.name, stage, camera, spec.kinematics, spec.exposures, raw=raw, texels=int(c.get("size", 512)))


def _is_material(name: object) -> bool:
    try:
        return isinstance(name, str) and check_material(name) == name
    except ValueError:
        return False
