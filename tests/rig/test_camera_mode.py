"""Camera mode on the virtual perspective camera, where the truth is known: calibration recovers the lens and
the camera's pose, registration by markers places texels within a fraction of a texel (better than the pose
alone), rectified images match the texture-space render, and what cannot be registered is refused."""

from __future__ import annotations

import asyncio
import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from btfscan.geometry import Direction
from btfscan.imaging import dissimilarity, luminance, tone_map, white_point, windowed
from btfscan.materials import Material
from btfscan.rig.calibrate import STEPS, CalibrationError, Record, calibrate, latest, load, save
from btfscan.rig.genicam import GenICamCamera, SimulatedDevice
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.optics import Pose, plate_to_camera
from btfscan.rig.perspective import Overlay, PerspectiveCamera, ground_truth, registration_error
from btfscan.rig.rectify import CalibrationMismatch, Rectifier, RegistrationFailed, median_mount, process
from btfscan.rig.rig import Rig
from btfscan.rig.stage import SimulatedStage

KIN = Kinematics()
EXPOSURES = (0.00025, 0.001, 0.004, 0.016, 0.064)
# a material of the random family nobody tuned the pipeline on, at a grid this camera resolves
# (docs/explanation/camera-mode.md)
MATERIAL = "random:4242"
TEXELS = 128


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    w = white_point(luminance(b))
    return 1.0 - dissimilarity(windowed(tone_map(luminance(a), w)), windowed(tone_map(luminance(b), w)))


@pytest.fixture(scope="module")
def rig() -> Rig:
    stage = SimulatedStage(time_scale=0)
    return Rig("cam", stage, PerspectiveCamera(Material(MATERIAL, TEXELS), stage, KIN), KIN, EXPOSURES, raw=True)


@pytest.fixture(scope="module")
def record(rig: Rig) -> Record:
    return asyncio.run(calibrate(rig, STEPS, rig.camera.present))  # type: ignore[attr-defined]


def measure(rig: Rig, record: Record, axes: Axes) -> tuple[object, Axes]:
    async def go() -> tuple[object, Axes]:
        reached = await rig.move_to(axes)
        frames = [await rig.camera.capture(e) for e in EXPOSURES]
        return process(frames, reached, record.calibration, KIN, TEXELS), reached

    return asyncio.run(go())


def test_calibration_recovers_the_lens_and_the_camera_pose(rig: Rig, record: Record) -> None:
    truth = rig.camera.truth  # type: ignore[attr-defined]
    lens = record.calibration.lens
    assert abs(lens.fx / truth.lens.fx - 1) < 0.005
    assert abs(lens.fy / truth.lens.fy - 1) < 0.005
    assert abs(lens.cx - truth.lens.cx) < 1.0
    assert abs(lens.cy - truth.lens.cy) < 1.0
    cam = record.calibration.camera
    assert np.linalg.norm(np.subtract(cam.tvec, truth.camera.tvec)) < 1.0  # mm
    angle = np.degrees(np.arccos((np.trace(cam.rotation.T @ truth.camera.rotation) - 1) / 2))
    assert angle < 0.1
    assert np.linalg.norm(np.subtract(record.calibration.mount.tvec, truth.mount.tvec)) < 0.2
    assert record.parts["colour"]["rms"] < 0.01
    assert record.parts["dark"]["hot_pixels"] > 0  # the sensor's hot pixels are found (and subtracted)
    assert 0.5 < record.parts["flat"]["corner"] < 0.9  # the lens's falloff towards the corners is measured
    assert set(record.parts) == set(STEPS)


IN_PLANE = [Axes(0, 0, 0, -35), Axes(30, 0, 0, -10), Axes(60, 0, 0, -10), Axes(75, 0, 0, -5)]
# a hemisphere set to theta_v 75: (view, light) as (theta, phi) pairs, turned into stage positions
HEMISPHERE = [((15, 45), (40, 200)), ((30, 120), (35, 330)), ((45, 200), (30, 60)), ((60, 300), (45, 150)),
              ((75, 30), (40, 210)), ((75, 250), (20, 90)),
              ((60, 324), (60, 144))]  # fmt: skip  # the last at the mirror direction: the sample glares
POSES = IN_PLANE + [KIN.inverse(Direction(*light), Direction(*view), Axes()) for view, light in HEMISPHERE]


@pytest.mark.parametrize("axes", POSES, ids=lambda a: f"{a.pan:.0f},{a.tilt:.0f},{a.roll:.0f},{a.light:.0f}")
def test_markers_place_texels_within_a_fraction_of_a_texel(rig: Rig, record: Record, axes: Axes) -> None:
    result, reached = measure(rig, record, axes)
    _, view = KIN.forward(reached)
    assert view.theta <= 75.1
    cal = record.calibration
    refined = registration_error(rig.camera, reached, cal.lens, result.pose)  # type: ignore[arg-type, attr-defined]
    alone = plate_to_camera(KIN, cal.camera, reached, cal.mount)
    pose_only = registration_error(rig.camera, reached, cal.lens, alone)  # type: ignore[arg-type]
    assert result.method == "markers"  # type: ignore[attr-defined]
    assert result.markers >= 8  # type: ignore[attr-defined]
    assert refined < 0.3 * TEXELS / 512  # 0.3 texels of a 512 grid (the target), on this coarser grid
    assert refined < pose_only
    # the stored residual estimates the error (1.5 to 3.6 times it measured; the corners' own rms was 10 to 40)
    assert refined / 2 < result.residual < 5 * refined  # type: ignore[attr-defined]


def test_markers_on_one_side_only_leave_the_sample_to_the_pose(
    rig: Rig, record: Record, covered: PerspectiveCamera
) -> None:
    covered.cover(*THREE_SIDES_CLAMPED)  # they would tilt the plate about them: 0.5 to 2.5 texels off
    result, reached = measure(rig, record, Axes(pan=20, light=-30))
    cal = record.calibration
    alone = plate_to_camera(KIN, cal.camera, reached, cal.mount)
    assert (result.method, result.markers >= 3) == ("pose", True)  # type: ignore[attr-defined]
    assert registration_error(rig.camera, reached, cal.lens, result.pose) == pytest.approx(  # type: ignore[arg-type, attr-defined]
        registration_error(rig.camera, reached, cal.lens, alone)  # type: ignore[arg-type]
    )


def test_rectified_images_match_the_texture_render_up_to_60_degrees(rig: Rig, record: Record) -> None:
    scores = {}
    for pan, light in ((0, -35), (30, -10), (45, -10), (60, -10), (75, -5)):
        result, axes = measure(rig, record, Axes(pan=pan, light=light))
        truth = ground_truth(rig.camera, axes)  # type: ignore[arg-type]
        assert result.image.shape == truth.shape  # type: ignore[attr-defined]
        assert abs(result.image.mean() / truth.mean() - 1) < 0.05  # type: ignore[attr-defined]  # reflectance
        scores[pan] = ssim(result.image, truth)  # type: ignore[attr-defined]
    assert min(scores[p] for p in (0, 30, 45, 60)) > 0.98, scores
    assert scores[75] < scores[0]  # at grazing angles the sample covers few camera pixels


def test_what_cannot_be_registered_is_refused_with_why(rig: Rig, record: Record) -> None:
    async def board_frames() -> tuple[list[object], Axes]:
        await rig.camera.present("board")  # type: ignore[attr-defined]
        try:
            reached = await rig.move_to(Axes(pan=10, light=-30))
            return [await rig.camera.capture(e) for e in EXPOSURES], reached
        finally:
            await rig.camera.present("sample")  # type: ignore[attr-defined]

    frames, axes = asyncio.run(board_frames())
    with pytest.raises(RegistrationFailed, match=r"0 of the plate's markers found at view theta 10\.0"):
        process(frames, axes, record.calibration, KIN, TEXELS)  # type: ignore[arg-type]
    with pytest.raises(CalibrationMismatch, match=r"no dark frame for the exposure 2 ms .*: calibrate dark again"):
        process([*frames[:1], type(frames[0])(frames[0].counts, 0.002, 64, 4095, 1.0)], axes, record.calibration, KIN)  # type: ignore[attr-defined]


CLAMP = {"gain": 0.0, "add": 0.03}  # opaque: no marker shows through it
THREE_SIDES_CLAMPED = (
    Overlay((-80, -40.5, -80, 80), **CLAMP),
    Overlay((40.5, 80, -80, 80), **CLAMP),
    Overlay((-80, 80, -80, -40.5), **CLAMP),
)  # the markers of the top side alone are seen


@pytest.fixture
def covered(rig: Rig) -> Iterator[PerspectiveCamera]:
    camera: PerspectiveCamera = rig.camera  # type: ignore[assignment]
    yield camera
    camera.cover()


def white_halves(rig: Rig) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    u0, u1, v0, v1 = rig.camera.plate.white_box(margin=0.0)  # type: ignore[attr-defined]
    middle = (u0 + u1) / 2
    return (u0 - 1, middle, v0 - 1, v1 + 1), (middle, u1 + 1, v0 - 1, v1 + 1)


@pytest.mark.parametrize(
    ("overlay", "said"),
    [
        (lambda left, right: Overlay((left[0], right[1], left[2], left[3]), add=1000.0), "is saturated even at"),
        (lambda left, _: Overlay(left, add=0.1), "is not uniform: its brightest part reads"),  # a glare band
        (lambda left, _: Overlay(left, gain=0.3), "is not uniform: its brightest part reads"),  # half shadowed
        (lambda *_: Overlay((-80, 80, -80, 80), gain=0.001), "the frames are dark: at the longest exposure (64 ms)"),
    ],
    ids=["glare", "glare-band", "half-shadow", "1000x-dark"],
)
def test_a_white_reference_that_cannot_be_trusted_is_refused_with_why(
    rig: Rig, record: Record, covered: PerspectiveCamera, overlay: Any, said: str
) -> None:
    covered.cover(overlay(*white_halves(rig)))  # the scale of every texel would follow it, silently
    with pytest.raises(RegistrationFailed) as refused:
        measure(rig, record, Axes(pan=20, light=-30))
    assert said in str(refused.value)


def test_each_sample_says_how_much_of_it_was_clipped(rig: Rig, record: Record, covered: PerspectiveCamera) -> None:
    clean, _ = measure(rig, record, Axes(pan=20, light=-30))
    assert clean.clipped == 0.0  # type: ignore[attr-defined]
    covered.cover(Overlay((-40, 0, -40, -20), add=1000.0))  # a specular glint on a quarter of the sample's width
    glint, _ = measure(rig, record, Axes(pan=20, light=-30))
    assert glint.clipped == pytest.approx(0.5 * 0.25, abs=0.02)  # type: ignore[attr-defined]


def test_a_plate_mounted_off_its_place_is_carried_forward_to_samples_the_pose_alone_places(
    rig: Rig, record: Record, covered: PerspectiveCamera
) -> None:
    truth, cal = covered.truth, record.calibration
    shifted = Pose(truth.mount.rvec, (truth.mount.tvec[0] + 1.0, truth.mount.tvec[1], truth.mount.tvec[2]))
    covered.truth = dataclasses.replace(truth, mount=shifted)  # remounted 1 mm off (1.6 texels of this grid)
    try:
        rectifier = Rectifier(cal, KIN, TEXELS)
        rectifier.begin([])
        said = []
        for axes in (Axes(pan=10, light=-30), Axes(pan=25, light=-30), Axes(pan=40, light=-20)):
            frames, reached = frames_at(rig, axes)
            said.append(rectifier(frames, reached)[1])
        assert [s["mount"] for s in said] == ["calibrated", "carried from 1 sample", "carried from 2 samples"]
        assert all(s["method"] == "markers" for s in said)
        covered.cover(*THREE_SIDES_CLAMPED)  # the markers of one side only: the pose alone places the sample
        frames, reached = frames_at(rig, Axes(pan=30, light=-30))
        _, placed = rectifier(frames, reached)
        assert (placed["method"], placed["mount"]) == ("pose", "carried from 3 samples")
        carried = process(frames, reached, cal, KIN, TEXELS, median_mount(rectifier.mounts))  # type: ignore[arg-type]
        calibrated = process(frames, reached, cal, KIN, TEXELS)  # type: ignore[arg-type]
        off = registration_error(covered, reached, cal.lens, carried.pose)
        assert off < 0.2 < 1.0 < registration_error(covered, reached, cal.lens, calibrated.pose)
        resumed = Rectifier(cal, KIN, TEXELS)
        resumed.begin([*said, placed, None])  # a resumed scan: from its stored samples' registrations
        assert median_mount(resumed.mounts).tvec == pytest.approx(median_mount(rectifier.mounts).tvec, abs=1e-5)
    finally:
        covered.truth = truth


def frames_at(rig: Rig, axes: Axes) -> tuple[list[object], Axes]:
    async def go() -> tuple[list[object], Axes]:
        reached = await rig.move_to(axes)
        return [await rig.camera.capture(e) for e in EXPOSURES], reached

    return asyncio.run(go())


def test_a_calibration_is_saved_and_loaded_and_a_damaged_one_named(record: Record, tmp_path: Path) -> None:
    folder = save(record, tmp_path)
    assert latest(tmp_path, "cam") == folder
    back = load(folder)
    assert back.calibration.lens == record.calibration.lens
    assert np.array_equal(back.calibration.flat, record.calibration.flat)
    assert sorted(back.calibration.dark) == sorted(record.calibration.dark)
    assert back.parts["camera"]["views"][0]["image"] == "board-00.png"
    assert (folder / "board-00.png").is_file()
    assert (folder / "plate-00.png").is_file()
    doc = json.loads((folder / "calibration.json").read_text())
    doc["colour"] = [[1, 0], [0, 1]]
    (folder / "calibration.json").write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match=r"calibration.json: colour must be a 3 x 3 matrix"):
        load(folder)
    (folder / "flat.npy").unlink()
    with pytest.raises(CalibrationError, match=r"calibration.json: not a readable calibration \(FileNotFoundError"):
        load(folder)


def test_a_step_needs_the_steps_before_it(rig: Rig) -> None:
    with pytest.raises(CalibrationError, match="dark is not calibrated yet"):
        asyncio.run(calibrate(rig, ["camera"], rig.camera.present))  # type: ignore[attr-defined]
    with pytest.raises(CalibrationError, match="unknown calibration step lens"):
        asyncio.run(calibrate(rig, ["lens"], rig.camera.present))  # type: ignore[attr-defined]


@pytest.fixture
def genicam(rig: Rig) -> Iterator[GenICamCamera]:
    device = SimulatedDevice(rig.camera, rig.stage)
    cam = GenICamCamera(acquirer=device, black_level=64)
    yield cam
    asyncio.run(cam.close())


def test_the_genicam_path_takes_raw_bayer_counts_with_gamma_and_gain_off(
    genicam: GenICamCamera, rig: Rig, record: Record
) -> None:
    assert genicam.raw
    assert genicam.settings == {
        "PixelFormat": "BayerRG16",
        "GammaEnable": False,
        "ExposureAuto": "Off",
        "GainAuto": "Off",
        "BalanceWhiteAuto": "Off",
        "Gain": 0.0,
        "BlackLevel": 64.0,
    }
    frame = asyncio.run(genicam.capture(0.004))
    assert frame.counts.shape == (1200, 1920)
    assert frame.white == 65535
    assert frame.counts.max() % 16 == 0  # 12-bit counts in a 16-bit format
    # the same calibration and processing as the virtual camera's own frames: the frames' scale differs
    # (16 counts per 12-bit count), and the dark frames were taken in 12 bits, so process 12-bit frames
    axes = asyncio.run(rig.move_to(Axes(pan=20, light=-20)))
    frames = [asyncio.run(genicam.capture(e)) for e in EXPOSURES]
    twelve = [type(f)((f.counts >> 4).astype(np.uint16), f.exposure, 64, 4095, 1.0) for f in frames]
    result = process(twelve, axes, record.calibration, KIN, TEXELS)
    assert result.method == "markers"
    assert ssim(result.image, ground_truth(rig.camera, axes)) > 0.98  # type: ignore[arg-type]


def test_without_a_raw_format_nothing_is_set_and_an_8_bit_bayer_one_is_refused(rig: Rig) -> None:
    device = SimulatedDevice(rig.camera, rig.stage)
    device.remote_device.node_map.PixelFormat.symbolics = ("Mono8", "BayerRG8")  # no 12 or 16-bit raw format
    with pytest.raises(Exception, match=r"pixel format BayerRG8 is not supported \(BayerRG16, BayerRG12, Mono8"):
        GenICamCamera(acquirer=device)
    device.remote_device.node_map.PixelFormat.value = "Mono8"
    cam = GenICamCamera(acquirer=device)
    assert not cam.raw
    assert cam.settings == {}
    with pytest.raises(Exception, match="counts would not be linear"):
        asyncio.run(cam.capture(0.004))
