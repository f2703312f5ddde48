"""The GenICam camera against the simulated GenTL producer shipped with the `genicam` package (viky.cti)."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator

import numpy as np
import pytest

from btfscan.rig.camera import merge_hdr
from btfscan.rig.errors import ConnectionLost
from btfscan.rig.genicam import GenICamCamera


@pytest.fixture
def camera() -> Iterator[GenICamCamera]:
    cam = GenICamCamera(fetch_timeout=3.0)
    yield cam
    asyncio.run(cam.close())


def test_frames_arrive_as_raw_rgb_with_their_exposure(camera: GenICamCamera) -> None:
    frame = asyncio.run(camera.capture(0.004))
    assert frame.counts.ndim == 3
    assert frame.counts.shape[2] == 3
    assert frame.counts.dtype == np.uint16
    assert frame.white == 255
    assert frame.exposure == 0.004
    assert frame.counts.max() > 0


def test_exposure_without_an_exposure_node_is_emulated_linearly(camera: GenICamCamera) -> None:
    assert not camera.has_exposure  # viky has none; a Blackfly S has ExposureTime
    # viky draws a black and white pattern (0 and 255 counts at the reference exposure)
    ref = asyncio.run(camera.capture(0.004)).counts
    short = asyncio.run(camera.capture(0.001)).counts
    assert set(np.unique(ref)) <= {0, 255}
    assert set(np.unique(short)) <= {0, 64}  # a quarter of the light: 255 / 4, rounded
    lit = ref == 255
    assert lit.mean() > 0.01
    assert (short[lit] == 64).mean() > 0.99  # the same pattern (it moves a little between frames)
    merged = merge_hdr([asyncio.run(camera.capture(e)) for e in (0.001, 0.004, 0.016)])
    assert np.isfinite(merged).all()


def test_a_missing_producer_or_device_is_reported() -> None:
    with pytest.raises(ConnectionLost, match="does not exist"):
        GenICamCamera(cti="/nonexistent/producer.cti")
    with pytest.raises(ConnectionLost, match="no device 99"):
        GenICamCamera(device=99)


def test_a_rig_configured_with_the_genicam_camera_captures(tmp_path: object) -> None:
    from btfscan.rig.config import build_rig, parse_config

    (spec,) = parse_config(
        "[[rig]]\nname = 'g'\nexposures_ms = [1, 4]\n[rig.stage]\nkind = 'simulated'\ntime_scale = 0\n"
        "[rig.camera]\nkind = 'genicam'\nfetch_timeout = 3\n"
    )
    rig = build_rig(spec)
    image, exposures = asyncio.run(rig.capture_hdr())
    assert exposures == (0.001, 0.004)
    assert image.shape[2] == 3
    assert image.max() > 0
    asyncio.run(rig.camera.close())  # type: ignore[attr-defined]
