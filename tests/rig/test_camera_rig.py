"""Cameras, the HDR merge and the assembled rig, driven through the real kinematics."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from btfscan.geometry import Direction, InPlanePath
from btfscan.imaging import mean_luminance
from btfscan.materials import Material
from btfscan.rig.camera import DEFAULT_EXPOSURES, ReplayCamera, Sensor, VirtualCamera, merge_hdr
from btfscan.rig.config import ConfigError, build_rig, load_config, parse_config
from btfscan.rig.errors import DeviceError
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.rig import Rig
from btfscan.rig.stage import SimulatedStage
from btfscan.simulation import simulate_scan

PATH = InPlanePath()


def test_hdr_merge_is_within_a_few_percent_wherever_an_exposure_was_good() -> None:
    rng = np.random.default_rng(0)
    truth = np.geomspace(1e-4, 50, 128 * 128 * 3).astype(np.float32).reshape(128, 128, 3)
    sensor = Sensor()
    frames = [sensor.expose(truth, e, rng) for e in DEFAULT_EXPOSURES]
    merged = merge_hdr(frames)
    good = np.zeros(truth.shape, bool)
    for f in frames:
        x = (f.counts.astype(float) - f.black) / (f.white - f.black)
        good |= (x > 0.1) & (x < 0.9)
    rel = np.abs(merged - truth) / truth
    assert good.mean() > 0.5
    assert np.median(rel[good]) < 0.02
    assert np.percentile(rel[good], 99) < 0.05
    # saturated in every frame: the shortest exposure's (clipped) value, never garbage
    assert np.isfinite(merged).all()
    assert merged.dtype == np.float32


def test_one_exposure_saturates_and_clips() -> None:
    frame = Sensor().expose(np.full((4, 4, 3), 100.0, np.float32), 0.064, np.random.default_rng(1))
    assert (frame.counts == 4095).all()
    with pytest.raises(ValueError, match="at least one frame"):
        merge_hdr([])


def test_the_virtual_camera_shows_the_highlight_at_the_mirror_direction_through_the_kinematics() -> None:
    kin = Kinematics()
    stage = SimulatedStage(time_scale=0)
    rig = Rig("t", stage, VirtualCamera(Material("green-resin", 64), stage, kin), kin)

    async def scan() -> dict[float, float]:
        out = {}
        for t in (-30.0, -10.0, 0.0, 5.0, 10.0, 20.0, 40.0):
            m = await rig.measure(*PATH.directions(t))
            assert m.axes.pan == pytest.approx(t)  # the paper's setup: pan = t, the light fixed
            assert m.axes.light == pytest.approx(10.0)
            assert PATH.t_of(m.light, m.view) == pytest.approx(t, abs=1e-3)
            out[t] = mean_luminance(m.image)
        return out

    lum = asyncio.run(scan())
    assert max(lum, key=lum.__getitem__) == 5.0
    assert lum[5.0] > 3 * lum[-30.0]


class StartsThenFails(SimulatedStage):
    """A stage whose controller starts the move and then answers something the driver cannot take."""

    async def move_to(self, axes: Axes) -> None:
        await super().move_to(axes)
        raise DeviceError("garbled reply after the move started")


def test_a_fault_after_the_move_started_leaves_the_rig_stopped_whatever_the_stage() -> None:
    kin = Kinematics()
    stage = StartsThenFails(time_scale=0.1)
    rig = Rig("t", stage, VirtualCamera(Material("green-resin", 8), stage, kin), kin)

    async def go() -> bool:
        with pytest.raises(DeviceError, match="garbled reply after the move started"):
            await rig.move_to(Axes(pan=80, light=30))
        await asyncio.sleep(0.2)
        return (await stage.status()).busy

    assert asyncio.run(go()) is False
    assert stage.motion.now().pan < 10


def test_a_wrong_kinematics_shows_up_in_the_pictures() -> None:
    true_kin = Kinematics()
    stage = SimulatedStage(time_scale=0)
    camera = VirtualCamera(Material("green-resin", 32), stage, true_kin)
    asyncio.run(stage.move_to(Axes(pan=5, light=10)))
    at_mirror = mean_luminance(asyncio.run(camera.radiance()))
    asyncio.run(stage.move_to(Axes(pan=5, light=30)))  # a light arm 20 degrees off
    assert mean_luminance(asyncio.run(camera.radiance())) < 0.5 * at_mirror


def test_the_replay_camera_serves_the_dataset_and_names_the_nearest_pose(tmp_path: Path) -> None:
    from btfscan.dataset import DenseScan, load_dataset

    simulate_scan("beige-fleece", tmp_path / "ds", 16, path=InPlanePath(-20, 20, 2, -10))
    scan = DenseScan.from_dataset(load_dataset(tmp_path / "ds"))
    kin, stage = Kinematics(), SimulatedStage(time_scale=0)
    camera = ReplayCamera(scan, stage, kin)
    asyncio.run(stage.move_to(kin.inverse(*scan.path.directions(4.0))))
    np.testing.assert_array_equal(asyncio.run(camera.capture_radiance()), scan.images[4.0])
    asyncio.run(stage.move_to(kin.inverse(*scan.path.directions(4.0))._replace() if False else Axes(pan=5, light=10)))
    with pytest.raises(DeviceError, match=r"no image for light .*; the nearest is t = 4"):
        asyncio.run(camera.capture_radiance())


def test_the_embedded_rig_measures_a_sample() -> None:
    (spec,) = load_config(None)
    assert spec.name == "sim"
    rig = build_rig(spec)
    m = asyncio.run(rig.measure(Direction(5, 180), Direction(5, 0)))
    assert m.image.shape == (512, 512, 3)
    assert m.exposures == DEFAULT_EXPOSURES


def toml(
    top: str = "", stage: str = "kind = 'simulated'", camera: str = "kind = 'virtual'\nmaterial = 'green-resin'"
) -> str:
    return f"[[rig]]\nname = 'a'\n{top}\n[rig.stage]\n{stage}\n[rig.camera]\n{camera}\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("rig = 3", r"rig: at least one \[\[rig\]\] table"),
        (toml(stage="kind = 'magic'"), r"rig\[0\]\.stage\.kind: 'magic' is not one of simulated, shot, az"),
        (toml(stage="kind = 'shot'"), r"rig\[0\]\.stage\.url: a shot stage needs"),
        (toml(stage="kind = 'simulated'\ntime_scale = -1"), r"time_scale: must be >= 0"),
        (toml(stage="kind = 'az'\nurl = 'socket://x:1'\nparity = 'Q'"), r"stage\.parity: must be N, E or O"),
        (
            toml(stage="kind = 'simulated'\n[rig.stage.axes.pan]\nlow = 10\nhigh = 5"),
            r"axes\.pan: soft limits 10.0\.\.5.0",
        ),
        (toml(stage="kind = 'simulated'\n[rig.stage.axes.pan]\nspeed = 0"), r"axes\.pan\.speed: must be positive"),
        (toml(top="colour = 1"), r"rig\[0\]: unknown key colour"),
        (toml(top="exposures_ms = [1, -2]"), r"exposures_ms: must be a list of positive milliseconds"),
        (toml(camera="kind = 'virtual'\nmaterial = 'wood'"), r"camera\.material: 'wood' is not one of"),
        (
            toml(camera="kind = 'virtual'\nmaterial = 'random:x'"),
            r"camera\.material: 'random:x' is not one of .*random:SEED",
        ),
        (toml(camera="kind = 'replay'"), r"camera\.dataset: a replay camera needs"),
        (
            toml(camera="kind = 'virtual'\nmaterial = 'green-resin'\nmode = 'photo'"),
            r"camera\.mode: must be one of texture, camera",
        ),
        (
            toml(camera="kind = 'replay'\ndataset = 'x'\nmode = 'camera'"),
            r"camera\.mode: only a virtual camera has a mode",
        ),
        (
            toml(camera="kind = 'virtual'\nmaterial = 'green-resin'\nsize = 4"),
            r"camera\.size: must be a whole number of texels",
        ),
        (
            toml(camera="kind = 'virtual'\nmaterial = 'green-resin'\nblack_level = 64"),
            r"camera\.black_level: a GenICam",
        ),
        (toml() + toml(), "repeated: a"),
        ("[[rig", "not valid TOML"),
    ],
)
def test_bad_configurations_name_the_key(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_config(text, "lab.toml")


def test_a_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read the configuration"):
        load_config(tmp_path / "none.toml")


def test_camera_mode_builds_a_perspective_camera_whose_frames_need_a_calibration() -> None:
    from btfscan.rig.perspective import PerspectiveCamera

    (spec,) = parse_config(toml(camera="kind = 'virtual'\nmaterial = 'green-resin'\nmode = 'camera'\nsize = 64"))
    rig = build_rig(spec)
    assert isinstance(rig.camera, PerspectiveCamera)
    assert rig.raw
    assert rig.texels == 64
    assert rig.processor is None  # until a calibration gives it one
    (texture,) = parse_config(toml())
    assert not build_rig(texture).raw


def test_a_virtual_camera_can_show_a_material_of_the_family() -> None:
    (spec,) = parse_config(toml(camera="kind = 'virtual'\nmaterial = 'random:1042'\nsize = 16"), "lab.toml")
    assert spec.camera["material"] == "random:1042"
