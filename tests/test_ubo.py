"""The Bonn BTF database layout: import of UBO2003-style zips made here (no downloads), export, the round trip,
and every rejection naming its entry."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image as PILImage

from btfscan import dataset as dataset_module
from btfscan import ubo
from btfscan.cli import main
from btfscan.dataset import Dataset, DatasetError, Sample, load_dataset, write_dataset
from btfscan.evaluation.sphere import DenseHemisphere
from btfscan.exr import write_exr
from btfscan.geometry import Direction
from btfscan.hemisphere import DirectionSet, HemispherePlan
from btfscan.ubo import (
    UboError,
    entry_name,
    export_ubo,
    import_ubo,
    linear_to_srgb,
    srgb_to_linear,
    zip_entries,
)

RINGS = "rings:30,60"  # 17 directions with whole-degree azimuths: 289 pairs


def jpeg(value: int, size: int = 4) -> bytes:
    buffer = io.BytesIO()
    PILImage.fromarray(np.full((size, size, 3), value, dtype=np.uint8)).save(buffer, "JPEG", quality=100)
    return buffer.getvalue()


def bonn_zip(path: Path, names: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in names.items():
            z.writestr(name, data)
    return path


def ubo81_names() -> dict[str, bytes]:
    """A UBO2003-like zip: every ubo81 x ubo81 pair, each image a flat grey that depends on the angles."""
    ubo = DirectionSet.from_spec("ubo81").directions
    names = {}
    for k, (view, light) in enumerate((v, li) for v in ubo for li in ubo):
        names[f"grey/{k:05d} {entry_name(light, view, 'jpg')}"] = jpeg(int(40 + light.theta + view.theta))
    names["grey/README.txt"] = b"a test material"
    return names


@pytest.fixture(scope="module")
def dense(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dense") / "dense"
    assert main(["simulate", "random:7", str(out), "--plan", RINGS, "--size", "8"]) == 0
    return out


def test_srgb_is_inverted_exactly_at_every_code_value() -> None:
    codes = np.arange(256, dtype=np.uint8)
    assert (linear_to_srgb(srgb_to_linear(codes)) == codes).all()
    assert srgb_to_linear(np.array([0, 255], dtype=np.uint8)).tolist() == [0.0, 1.0]


def test_a_ubo2003_zip_is_a_dense_ubo81_dataset_that_strategies_replay_on(tmp_path: Path) -> None:
    zipped = bonn_zip(tmp_path / "grey.zip", ubo81_names())
    with zipfile.ZipFile(zipped) as z:
        dataset = import_ubo(zip_entries(z), tmp_path / "out", "grey", "grey.zip")
    assert isinstance(dataset.path, HemispherePlan)
    assert dataset.path.lights.spec == dataset.path.views.spec == "ubo81"
    assert len(dataset.samples) == 6561
    loaded = load_dataset(tmp_path / "out")
    assert "linearised on import" in loaded.extra["source"]["images"]
    assert loaded.extra["source"]["left_out"] == ["grey/README.txt"]
    k = int(dataset.path.t_of(Direction(45, 20), Direction(30, 90)))
    value = srgb_to_linear(np.array([40 + 45 + 30], dtype=np.uint8))[0]
    assert loaded.image(k) == pytest.approx(np.full((4, 4, 3), value), abs=2e-3)  # JPEG of a flat grey
    scan = DenseHemisphere.from_dataset(loaded)
    chosen = scan.replay("adaptive", 131)
    assert len(set(chosen)) == 131


def test_export_then_import_gives_the_same_angles_and_images(dense: Path, tmp_path: Path) -> None:
    original = load_dataset(dense)
    sizes = {}
    for images, suffix in (("exr", "exr"), ("half", "exr"), ("jpeg", "jpg")):
        out = tmp_path / f"{images}.zip"
        with open(out, "wb") as fh:
            assert export_ubo(original, fh, images, folder="m") == 289
        with zipfile.ZipFile(out) as z:
            assert f"m/{entry_name(Direction(30, 60), Direction(60, 36), suffix)}" in z.namelist()
            scale = json.loads(z.read("m/ubo2003.json"))["scale"]
            back = import_ubo(zip_entries(z), tmp_path / images, "m", out.name)
        index = {angles(s): i for i, s in enumerate(back.samples)}
        assert sorted(index) == sorted(angles(s) for s in original.samples)
        worst = 0
        for i, s in enumerate(original.samples):
            a, b = original.image(i), back.image(index[angles(s)])
            if images == "exr":
                assert np.array_equal(a, b)
            elif images == "half":  # 11 bits of mantissa: within half a unit in the last place, 2^-11
                assert np.allclose(a, b, rtol=2.0**-11, atol=2.0**-24)
            else:  # 8 bits of sRGB after the export's scale, and JPEG's own loss
                worst = max(worst, int(np.abs(linear_to_srgb(a / scale).astype(int) - linear_to_srgb(b / scale)).max()))
        sizes[images] = out.stat().st_size
        if images == "jpeg":
            assert worst <= 12  # of 255: JPEG at quality 95, 4:4:4, on an 8 x 8 px random texture (11 measured)
    assert sizes["half"] < 0.7 * sizes["exr"]  # the reason to offer it: a 328-sample Bonn export was 914 MB


def angles(s: Sample) -> tuple[float, ...]:
    return (s.light.theta, s.light.phi, s.view.theta, s.view.phi)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"grey/picture.jpg": jpeg(9)}, "'grey/picture.jpg': an image not named tlTTT plPPP tvTTT pvPPP.jpg"),
        ({"grey/tl000 pl000 tv000 pv000.jpg": jpeg(9)}, "the same angles as 'grey/00000 tl000 pl000 tv000 pv000.jpg'"),
        ({"grey/tl095 pl000 tv000 pv000.jpg": jpeg(9)}, "tl = 95 deg is out of range"),
        ({"../tl015 pl000 tv000 pv000.jpg": jpeg(9)}, "points outside the zip"),
        ({"grey/00001 tl015 pl000 tv000 pv000.jpg": b"not a jpeg"}, "not a readable JPEG image"),
        ({"grey/00001 tl015 pl000 tv000 pv000.jpg": jpeg(9, size=6)}, "6 x 6 px, the others are 4 x 4"),
        ({"grey/ubo2003.json": b"{}"}, "not a btfscan export's sidecar"),
    ],
)
def test_a_bad_zip_is_refused_naming_the_entry(tmp_path: Path, change: dict[str, bytes | None], message: str) -> None:
    names = ubo81_names()
    for name, data in change.items():
        if data is None:
            del names[name]
        else:
            names[name] = data
    zipped = bonn_zip(tmp_path / "bad.zip", names)
    with zipfile.ZipFile(zipped) as z, pytest.raises(UboError, match=None) as e:
        import_ubo(zip_entries(z), tmp_path / "out", "bad", "bad.zip")
    assert message in str(e.value)
    assert not (tmp_path / "out" / "manifest.json").exists()  # never a dataset folder that looks complete


def image_bytes(array: np.ndarray, kind: str, mode: str | None = None) -> bytes:
    buffer = io.BytesIO()
    PILImage.fromarray(array, mode).save(buffer, kind)
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (image_bytes(np.full((4, 4), 50_000, dtype=np.uint16), "PNG"), "a PNG image (mode I;16) named .jpg"),
        (image_bytes(np.full((4, 4), 3.5, dtype=np.float32), "TIFF"), "a TIFF image (mode F) named .jpg"),
        (image_bytes(np.full((4, 4, 4), 9, dtype=np.uint8), "JPEG", "CMYK"), "a JPEG in mode CMYK"),
    ],
)
def test_an_image_that_is_not_the_8_bit_jpeg_its_name_says_is_refused(
    tmp_path: Path, data: bytes, message: str
) -> None:
    names = ubo81_names()
    names["grey/00001 tl015 pl000 tv000 pv000.jpg"] = data  # its range would be clipped to 8 bits
    with zipfile.ZipFile(bonn_zip(tmp_path / "bad.zip", names)) as z, pytest.raises(UboError) as e:
        import_ubo(zip_entries(z), tmp_path / "out", "bad", "bad.zip")
    assert f"'grey/00001 tl015 pl000 tv000 pv000.jpg': {message}" in str(e.value)
    assert "EXR" in str(e.value)  # what to write instead


def test_jpeg_and_exr_images_are_not_mixed(tmp_path: Path) -> None:
    names = ubo81_names()
    del names["grey/00001 tl015 pl000 tv000 pv000.jpg"]
    exr = tmp_path / "one.exr"
    write_exr(exr, np.full((4, 4, 3), 7.0, dtype=np.float32))
    names["grey/00001 tl015 pl000 tv000 pv000.exr"] = exr.read_bytes()
    with zipfile.ZipFile(bonn_zip(tmp_path / "mixed.zip", names)) as z, pytest.raises(UboError) as e:
        import_ubo(zip_entries(z), tmp_path / "out", "mixed", "mixed.zip")
    assert "the zip mixes 6,560 JPEG and 1 EXR images" in str(e.value)


def test_pixels_are_counted_from_the_headers_before_any_image_is_decoded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    names = {n: d for n, d in ubo81_names().items() if " tv000 " in n}  # 81 lights, one view
    names["grey/00001 tl015 pl000 tv000 pv000.jpg"] = jpeg(9, size=40)  # 1,600 pixels

    def decoded(*_: object) -> None:
        raise AssertionError("an image was decoded")

    monkeypatch.setattr(ubo, "decode", decoded)
    monkeypatch.setattr(dataset_module, "MAX_IMAGE_PIXELS", 1000)
    with zipfile.ZipFile(bonn_zip(tmp_path / "big.zip", names)) as z, pytest.raises(UboError) as e:
        import_ubo(zip_entries(z), tmp_path / "out", "big", "big.zip")
    assert "'grey/00001 tl015 pl000 tv000 pv000.jpg': 40 x 40 px, more than 1,000 pixels in one image" in str(e.value)
    monkeypatch.setattr(dataset_module, "MAX_IMAGE_PIXELS", 10_000)
    monkeypatch.setattr(dataset_module, "MAX_PIXELS", 2_000)  # the big one and 26 of 16 px pass; the next does not
    with zipfile.ZipFile(bonn_zip(tmp_path / "big.zip", names)) as z, pytest.raises(UboError) as e:
        import_ubo(zip_entries(z), tmp_path / "out", "big", "big.zip")
    assert "the images so far hold more than 2,000 pixels in all" in str(e.value)


def test_the_command_line_import_and_export(dense: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", str(dense), str(tmp_path / "m.zip"), "--images", "jpeg"]) == 0
    assert "wrote 289 images" in capsys.readouterr().out
    assert main(["import-ubo", str(tmp_path / "m.zip"), str(tmp_path / "back")]) == 0
    assert "17 lights x 17 views" in capsys.readouterr().out
    assert load_dataset(tmp_path / "back").material == "m"
    assert main(["import-ubo", str(tmp_path / "m.zip"), str(tmp_path / "back")]) == 2  # not over a folder in use
    assert "is not empty" in capsys.readouterr().err
    bonn_zip(tmp_path / "bad.zip", {"tl000 pl000 tv000 pv000.jpg": b"broken"})
    assert main(["import-ubo", str(tmp_path / "bad.zip"), str(tmp_path / "new")]) == 2
    said = capsys.readouterr().err
    assert "not a readable JPEG image (cannot identify image file)" in said
    assert "BytesIO" not in said  # PIL's name for the bytes it was given is not the user's
    assert not (tmp_path / "new").exists()  # what it began is removed; nothing else was there


def test_a_zip_of_some_pairs_is_imported_as_it_is(tmp_path: Path) -> None:
    names = ubo81_names()
    del names["grey/00001 tl015 pl000 tv000 pv000.jpg"]  # a scan that did not sample every pair
    with zipfile.ZipFile(bonn_zip(tmp_path / "some.zip", names)) as z:
        dataset = import_ubo(zip_entries(z), tmp_path / "out", "grey", "some.zip")
    assert len(dataset.samples) == 6560
    assert dataset.extra["source"]["pairs"] == "6560 of the plan's 6561 (not dense)"
    with pytest.raises(DatasetError, match="not a dense scan"):  # strategies replay only on a dense one
        DenseHemisphere.from_dataset(load_dataset(tmp_path / "out"))


def test_an_export_whose_angles_round_to_one_name_is_refused(tmp_path: Path) -> None:
    image = np.zeros((2, 2, 3), dtype=np.float32)
    frames = [(Direction(10.2, 0), Direction(0, 0), image), (Direction(10.4, 0), Direction(0, 0), image)]
    dataset: Dataset = write_dataset(tmp_path / "d", "m", frames)
    assert isinstance(dataset.samples[0], Sample)
    with pytest.raises(UboError, match=r"samples 0 and 1 are both 'tl010 pl000 tv000 pv000.exr'"):
        export_ubo(dataset, io.BytesIO())
