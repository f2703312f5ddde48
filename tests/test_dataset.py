"""Dataset folders: a round trip keeps everything, and each kind of broken folder is refused by name."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from btfscan.dataset import DatasetError, load_dataset, write_dataset
from btfscan.exr import read_exr, write_exr
from btfscan.geometry import InPlanePath


def frames(path: InPlanePath, size: int = 6) -> list:  # type: ignore[type-arg]
    rng = np.random.default_rng(1)
    return [
        (*path.directions(path.t((k,))), rng.random((size, size + 2, 3), dtype=np.float32) * 4)
        for k in range(path.axis.steps + 1)
    ]


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    path = InPlanePath(-4, 4, 1, -2)
    write_dataset(tmp_path / "ds", "test-material", frames(path), path, {"operator": "ada"})
    return tmp_path / "ds"


def manifest(root: Path) -> dict:  # type: ignore[type-arg]
    return json.loads((root / "manifest.json").read_text())


def save(root: Path, obj: dict) -> None:  # type: ignore[type-arg]
    (root / "manifest.json").write_text(json.dumps(obj))


def test_round_trip_keeps_angles_images_and_extra_keys(tmp_path: Path) -> None:
    path = InPlanePath(-4, 4, 1, -2)
    written = frames(path)
    write_dataset(tmp_path / "ds", "test-material", written, path, {"operator": "ada"})
    obj = manifest(tmp_path / "ds")
    obj["samples"][0]["exposure_ms"] = 12.5
    save(tmp_path / "ds", obj)
    ds = load_dataset(tmp_path / "ds")
    assert ds.material == "test-material"
    assert ds.path == path
    assert ds.extra == {"operator": "ada"}
    assert ds.samples[0].extra == {"exposure_ms": 12.5}
    for i, (light, view, image) in enumerate(written):
        assert (ds.samples[i].light, ds.samples[i].view) == (light, view)
        np.testing.assert_array_equal(ds.image(i), image)


def test_written_images_are_zip_compressed_float_rgb(dataset: Path) -> None:
    with OpenEXR.File(str(dataset / "images/00000.exr"), separate_channels=True) as f:
        assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION
        assert {name: c.pixels.dtype for name, c in f.channels().items()} == dict.fromkeys("BGR", np.float32)


def test_path_is_optional_and_inferred_from_the_samples(dataset: Path) -> None:
    obj = manifest(dataset)
    del obj["path"]
    save(dataset, obj)
    assert load_dataset(dataset).in_plane_path() == InPlanePath(-4, 4, 1, -2)


def test_half_float_images_are_accepted(tmp_path: Path) -> None:
    img = np.random.default_rng(0).random((4, 4, 3)).astype(np.float16)
    with OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION}, {c: img[..., i].copy() for i, c in enumerate("RGB")}
    ) as f:
        f.write(str(tmp_path / "h.exr"))
    np.testing.assert_array_equal(read_exr(tmp_path / "h.exr"), img.astype(np.float32))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda o: o.update(format="zip"), "format must be 'btf-scan'"),
        (lambda o: o.update(version=2), "version 2 is not supported"),
        (lambda o: o.pop("material"), "material must be a string"),
        (lambda o: o.update(samples=[]), "samples must be a non-empty list"),
        (lambda o: o["samples"][3].update(theta_v=95), r"samples\[3\]: theta must be in \[0, 90\]"),
        (lambda o: o["samples"][2].update(phi_l=-10), r"samples\[2\]: phi_l must be in \[0, 360\)"),
        (lambda o: o["samples"][1].update(theta_l="ten"), r"samples\[1\]: theta_l must be a finite number"),
        (lambda o: o["samples"][0].pop("image"), r"samples\[0\]: image must be a relative file path"),
        (lambda o: o["samples"][0].update(image="../../etc/passwd"), "points outside the dataset folder"),
        (lambda o: o["samples"][4].update(image="images/nope.exr"), r"images/nope.exr is missing"),
        (
            lambda o: o.update(path={"kind": "in-plane", "start": -4, "stop": 4, "resolution": 3}),
            "path: range",
        ),
    ],
)
def test_broken_manifests_are_refused_with_the_problem_named(dataset: Path, change, message: str) -> None:  # type: ignore[no-untyped-def]
    obj = manifest(dataset)
    change(obj)
    save(dataset, obj)
    with pytest.raises(DatasetError, match=message) as e:
        load_dataset(dataset)
    assert "manifest.json" in str(e.value)


def test_missing_manifest_and_bad_json(tmp_path: Path, dataset: Path) -> None:
    with pytest.raises(DatasetError, match="not a folder"):
        load_dataset(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="manifest is missing"):
        load_dataset(tmp_path / "empty")
    (dataset / "manifest.json").write_text("{ not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_dataset(dataset)


def test_truncated_exr_is_refused_naming_the_file(dataset: Path) -> None:
    target = dataset / "images/00002.exr"
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2])
    ds = load_dataset(dataset)
    with pytest.raises(DatasetError, match=r"sample 2: .*00002.exr: not a readable OpenEXR file"):
        ds.image(2)
    np.testing.assert_array_equal(ds.image(1), read_exr(dataset / "images/00001.exr"))  # others still load


def test_garbage_file_is_refused(dataset: Path) -> None:
    (dataset / "images/00003.exr").write_bytes(b"this is not an image")
    with pytest.raises(DatasetError, match=r"00003\.exr: not a readable OpenEXR file"):
        load_dataset(dataset).image(3)


@pytest.mark.parametrize(
    ("channels", "message"),
    [
        ({"Y": np.zeros((4, 4), np.float32)}, "no R channel"),
        ({c: np.zeros((4, 4), np.uint32) for c in "RGB"}, "channel R is uint32, not floating point"),
    ],
)
def test_wrong_channels_are_refused(dataset: Path, channels: dict, message: str) -> None:  # type: ignore[type-arg]
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, channels) as f:
        f.write(str(dataset / "images/00004.exr"))
    with pytest.raises(DatasetError, match=f"00004.exr: {message}"):
        load_dataset(dataset).image(4)


def test_a_failed_write_leaves_the_old_image_in_place(tmp_path: Path) -> None:
    target = tmp_path / "a.exr"
    write_exr(target, np.ones((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match=r"must be \(h, w, 3\)"):
        write_exr(target, np.ones((2, 2), np.float32))
    np.testing.assert_array_equal(read_exr(target), np.ones((2, 2, 3), np.float32))
