"""Benchmarks of camera mode on the virtual perspective camera: per-sample processing time at 1920 x 1200
(stage by stage), what calibration recovers, and registration and rectification accuracy against the truth
over the in-plane path and a hemisphere set to theta 75, for several materials and texel grids.

Prints numbers (kept in bench/results/camera.txt; the docs: explanation/camera-mode.md); nothing is asserted.
`--json PATH` also writes them.

.venv/bin/python bench/camera.py [--repeat 10] [--materials green-resin,random:101,...] [--grids 512,256,128]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from btfscan.geometry import Direction
from btfscan.imaging import dissimilarity, luminance, tone_map, white_point, windowed
from btfscan.materials import Material
from btfscan.rig import rectify as R
from btfscan.rig.calibrate import STEPS, Record, calibrate
from btfscan.rig.camera import RawFrame, merge_hdr
from btfscan.rig.kinematics import Axes, Kinematics
from btfscan.rig.optics import plate_to_camera
from btfscan.rig.perspective import PerspectiveCamera, ground_truth, registration_error
from btfscan.rig.rig import Rig
from btfscan.rig.stage import SimulatedStage
from record import recorded  # bench/record.py: the script's own folder is on sys.path

KIN = Kinematics()
EXPOSURES = (0.00025, 0.001, 0.004, 0.016, 0.064)
IN_PLANE = [(0, 0, 0, -35), (30, 0, 0, -10), (45, 0, 0, -10), (60, 0, 0, -10), (75, 0, 0, -5)]
# a hemisphere set to theta_v 75, as (view, light) (theta, phi) pairs
HEMISPHERE = [((15, 45), (40, 200)), ((30, 120), (35, 330)), ((45, 200), (30, 60)), ((60, 300), (45, 150)),
              ((75, 30), (40, 210)), ((75, 250), (20, 90))]  # fmt: skip


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    w = white_point(luminance(b))
    return 1.0 - dissimilarity(windowed(tone_map(luminance(a), w)), windowed(tone_map(luminance(b), w)))


def rig_of(material: str, texels: int) -> Rig:
    stage = SimulatedStage(time_scale=0)
    return Rig("cam", stage, PerspectiveCamera(Material(material, texels), stage, KIN), KIN, EXPOSURES, raw=True)


async def frames_at(rig: Rig, axes: Axes) -> tuple[list[RawFrame], Axes]:
    reached = await rig.move_to(axes)
    return [await rig.camera.capture(e) for e in EXPOSURES], reached


def bench_time(record: Record, repeat: int) -> dict[str, float]:
    """Median milliseconds of each processing stage for one sample of five 1920 x 1200 frames."""
    rig = rig_of("green-resin", 512)
    frames, axes = asyncio.run(frames_at(rig, Axes(pan=30, light=-10)))
    cal = record.calibration
    box = R.plate_box(cal.lens, plate_to_camera(KIN, cal.camera, axes, cal.mount), cal.plate)
    assert box is not None
    x0, y0, x1, y1 = box
    lens = cal.lens.cropped(box)
    print(f"  (the plate's part of the frame: {x1 - x0} x {y1 - y0} of 1920 x 1200)")
    stages: dict[str, list[float]] = {}
    for _ in range(repeat + 1):  # the first run fills the caches (dark frames as whole counts, masks)
        t = [time.perf_counter()]
        corrected = []
        for f in frames:
            above, below = cal.excess(f.exposure, f.black)
            part = RawFrame(f.counts[y0:y1, x0:x1], f.exposure, f.black, f.white, f.counts_per_unit)
            corrected.append(R.subtract_dark(part, (above[y0:y1, x0:x1], below[y0:y1, x0:x1])))
        t.append(time.perf_counter())
        mosaic = merge_hdr(corrected)
        t.append(time.perf_counter())
        mosaic = mosaic / cal.flat[y0:y1, x0:x1]
        t.append(time.perf_counter())
        rgb = R.demosaic(mosaic)
        t.append(time.perf_counter())
        pose, *_ = R.register(rgb, axes, cal, KIN, lens)
        t.append(time.perf_counter())
        image = R.warp(rgb, lens, pose, cal.plate) @ cal.colour.astype(np.float32).T
        t.append(time.perf_counter())
        R.white_reference(rgb, lens, pose, cal.plate)
        t.append(time.perf_counter())
        del image
        for name, a, b in zip(
            ("dark", "merge", "flat", "demosaic", "register", "warp", "white"), t, t[1:], strict=False
        ):
            stages.setdefault(name, []).append(1000 * (b - a))
    out = {k: statistics.median(v[1:]) for k, v in stages.items()}
    whole = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        R.process(frames, axes, cal, KIN)
        whole.append(1000 * (time.perf_counter() - t0))
    out["total"] = statistics.median(whole)
    print("per-sample processing, five 1920 x 1200 raw frames -> 512 x 512 (median ms):")
    print("  " + "   ".join(f"{k} {v:.0f}" for k, v in out.items()))
    return out


def bench_calibration(rig: Rig) -> tuple[Record, dict[str, Any]]:
    t0 = time.perf_counter()
    record = asyncio.run(calibrate(rig, STEPS, rig.camera.present))  # type: ignore[attr-defined]
    took = time.perf_counter() - t0
    truth, lens = rig.camera.truth, record.calibration.lens  # type: ignore[attr-defined]
    got = {
        "seconds": took,
        "focal_error_percent": [100 * (lens.fx / truth.lens.fx - 1), 100 * (lens.fy / truth.lens.fy - 1)],
        "principal_point_error_px": [lens.cx - truth.lens.cx, lens.cy - truth.lens.cy],
        "camera_position_error_mm": float(
            np.linalg.norm(np.subtract(record.calibration.camera.tvec, truth.camera.tvec))
        ),
        "lens_rms_px": record.parts["camera"]["rms_px"],
        "rig_rms_px": record.parts["rig"]["rms_px"],
        "colour_rms": record.parts["colour"]["rms"],
    }
    fe, pe = got["focal_error_percent"], got["principal_point_error_px"]
    print(f"calibration on the simulated rig: {took:.1f} s for all five steps")
    print(f"  focal length off by {fe[0]:+.3f} % / {fe[1]:+.3f} %, principal point by {pe[0]:+.2f} / {pe[1]:+.2f} px")
    print(
        f"  board corners {got['lens_rms_px']:.3f} px rms; "
        f"camera position off by {got['camera_position_error_mm']:.2f} mm,"
    )
    print(
        f"  plate markers over the rig poses {got['rig_rms_px']:.3f} px rms; colour chart {got['colour_rms']:.4f} rms"
    )
    return record, got


def bench_accuracy(record: Record, materials: Sequence[str], grids: Sequence[int]) -> list[dict[str, Any]]:
    rows = []
    cal = record.calibration
    print("SSIM of the rectified image against the texture-space render by view angle theta_v (the in-plane path,")
    print("then the lowest over the hemisphere poses), and registration in texels rms against the truth:")
    print(f"  grid  material        in-plane theta_v: {'  '.join(f'{p[0]:5d}' for p in IN_PLANE)}"
          "  | hemisphere <= 60 | 75    | registration: markers (pose alone)")  # fmt: skip
    for texels in grids:
        for material in materials:
            rig = rig_of(material, texels)
            cells = []
            hemisphere = [KIN.inverse(Direction(*lt), Direction(*vw), Axes()) for vw, lt in HEMISPHERE]
            for pose in [Axes(*p) for p in IN_PLANE] + hemisphere:
                frames, axes = asyncio.run(frames_at(rig, pose))
                _, view = KIN.forward(axes)
                try:
                    r = R.process(frames, axes, cal, KIN, texels)
                except R.RegistrationFailed as e:
                    rows.append({"grid": texels, "material": material, "theta_v": view.theta, "failed": str(e)})
                    cells.append(" fail")
                    continue
                refined = registration_error(rig.camera, axes, cal.lens, r.pose)  # type: ignore[arg-type]
                alone = registration_error(
                    rig.camera, axes, cal.lens, plate_to_camera(KIN, cal.camera, axes, cal.mount)
                )  # type: ignore[arg-type]
                score = ssim(r.image, ground_truth(rig.camera, axes))  # type: ignore[arg-type]
                rows.append({"grid": texels, "material": material, "theta_v": view.theta, "ssim": score,
                             "registration_texels": refined, "pose_only_texels": alone, "markers": r.markers,
                             "method": r.method, "in_plane": len(cells) < len(IN_PLANE)})  # fmt: skip
                cells.append(f"{score:5.3f}")
            in_plane = "  ".join(cells[: len(IN_PLANE)])
            print(f"  {texels:4d}  {material:14s}  {' ' * 17}{in_plane}  | {summary(rows[-len(cells) :])}")
    return rows


def summary(rows: list[dict[str, Any]]) -> str:
    """The hemisphere's lowest SSIM to 60 and at 75, and registration's mean and max, of one grid and material."""
    hemi = [r for r in rows if not r.get("in_plane") and "ssim" in r]
    low = min((r["ssim"] for r in hemi if r["theta_v"] <= 60.5), default=float("nan"))
    grazing = min((r["ssim"] for r in hemi if r["theta_v"] > 60.5), default=float("nan"))
    ok = [r for r in rows if "ssim" in r]
    reg = [r["registration_texels"] for r in ok]
    alone = [r["pose_only_texels"] for r in ok]
    failed = len(rows) - len(ok)
    return (
        f"{low:5.3f}            | {grazing:5.3f} | mean {np.mean(reg):.3f} ({np.mean(alone):.3f}), "
        f"max {max(reg):.3f} ({max(alone):.3f})" + (f", {failed} failed" if failed else "")
    )


def bench_demosaic(record: Record, materials: Sequence[str], texels: int = 256) -> dict[str, dict[str, float]]:
    """SSIM to the truth at pan 30 with Malvar-He-Cutler's demosaic against bilinear, the rest the same."""
    out: dict[str, dict[str, float]] = {}
    print(f"demosaic, SSIM to the truth at pan 30 on a {texels}^2 grid:")
    for material in materials:
        rig = rig_of(material, texels)
        frames, axes = asyncio.run(frames_at(rig, Axes(pan=30, light=-10)))
        truth = ground_truth(rig.camera, axes)  # type: ignore[arg-type]
        scores = {}
        for name, fn in (("malvar", R.demosaic), ("bilinear", R.demosaic_bilinear)):
            chosen, R.demosaic = R.demosaic, fn  # type: ignore[assignment]
            try:
                scores[name] = ssim(R.process(frames, axes, record.calibration, KIN, texels).image, truth)
            finally:
                R.demosaic = chosen  # type: ignore[assignment]
        out[material] = scores
        print(f"  {material:14s} " + "   ".join(f"{k} {v:.4f}" for k, v in scores.items()))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--materials", default="green-resin,beige-fleece,random:101,random:303")
    p.add_argument("--grids", default="512,256,128")
    p.add_argument("--json", type=Path, help="also write the numbers here")
    a = p.parse_args()
    with recorded("camera"):
        record, calibration = bench_calibration(rig_of("green-resin", 512))
        timing = bench_time(record, a.repeat)
        demosaic = bench_demosaic(record, a.materials.split(","))
        rows = bench_accuracy(record, a.materials.split(","), [int(g) for g in a.grids.split(",")])
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(
            json.dumps(
                {"calibration": calibration, "processing_ms": timing, "demosaic": demosaic, "accuracy": rows}, indent=1
            )
        )


if __name__ == "__main__":
    main()
