"""The Bonn BTF database layout (UBO2003, ATRIUM): a zip of images named by their four angles, in and out.

An image is named `tl{tl:03} pl{pl:03} tv{tv:03} pv{pv:03}.jpg` (light theta and phi, view theta and phi, whole
degrees; a prefix before `tl` and `_` instead of the spaces are accepted, as are folders inside the zip). The
database's images are 8-bit sRGB JPEGs: on import they are linearised (the sRGB transfer function of IEC
61966-2-1) and the manifest says so; our own export also writes linear EXRs under the same names, and for
JPEG a `ubo2003.json` beside them with the scale that maps the radiance to the JPEG's white, which import
applies again.

Import makes a hemisphere dataset folder: the light and view directions found are the plan's two sets
(`ubo81` when they are exactly that set, else the list of directions); a database zip has an image for every
pair (a dense scan), a zip of a scan that sampled some is imported as it is (the manifest says how many).
Anything wrong is a `UboError` naming the entry and the problem, before the dataset folder is complete (its
manifest is written last): a name that is not the pattern, angles out of range, the same four angles twice,
an unreadable image, images of different sizes, an entry pointing outside the zip.
"""

from __future__ import annotations

import functools
import io
import json
import re
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO, Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from PIL import Image as PILImage

from btfscan.dataset import Dataset, DatasetError, check_pixels, write_dataset
from btfscan.exr import ExrError, exr_size, read_exr, write_exr
from btfscan.geometry import Direction
from btfscan.hemisphere import DirectionSet, HemispherePlan
from btfscan.imaging import Image, luminance

NAME = re.compile(r"(?:^|.*?[ _])?tl(\d{3})[ _]pl(\d{3})[ _]tv(\d{3})[ _]pv(\d{3})\.(jpe?g|exr)$", re.IGNORECASE)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".exr", ".png", ".bmp", ".tif", ".tiff")
SIDECAR = "ubo2003.json"
IMAGE_KINDS = ("exr", "half", "jpeg")  # a Bonn export's images: linear EXR, 32- or 16-bit floats, or sRGB JPEG
JPEG_QUALITY = 95
JPEG_MODES = ("RGB", "L")  # 8 bits a channel: what sRGB JPEGs are (grey taken as grey)
T = TypeVar("T")
WHITE_PERCENTILE = 99.9  # the JPEG export's white: a few glints may clip, the rest keeps its 8 bits


class UboError(ValueError):
    """A Bonn database zip that cannot be imported (or a dataset that cannot be exported), naming the entry."""


@dataclass(frozen=True)
class Entry:
    name: str  # as in the zip
    angles: tuple[int, int, int, int]  # tl, pl, tv, pv
    read: Callable[[], bytes]


def entry_name(light: Direction, view: Direction, suffix: str) -> str:
    """The Bonn name of the image of (light, view), angles rounded to whole degrees (phi 360 is 0)."""
    tl, pl, tv, pv = (round(a) for a in (light.theta, light.phi, view.theta, view.phi))
    return f"tl{tl:03d} pl{pl % 360:03d} tv{tv:03d} pv{pv % 360:03d}.{suffix}"


def parse_entries(names: Iterable[tuple[str, Callable[[], bytes]]]) -> tuple[list[Entry], float, list[str]]:
    """The image entries of a Bonn zip, their scale (1 unless a sidecar of our export says otherwise), and the
    names of the other files, which are left out."""
    entries: list[Entry] = []
    seen: dict[tuple[int, int, int, int], str] = {}
    scale, skipped = 1.0, []
    for name, read in names:
        path = PurePosixPath(name)
        if path.is_absolute() or ".." in path.parts or "\\" in name or "\x00" in name:
            raise UboError(f"{name!r}: the entry points outside the zip")
        if name.endswith("/"):
            continue
        if path.name == SIDECAR:
            scale = _sidecar_scale(name, read())
            continue
        match = NAME.fullmatch(path.name)
        if match is None:
            if path.suffix.lower() in IMAGE_SUFFIXES:
                raise UboError(
                    f"{name!r}: an image not named tlTTT plPPP tvTTT pvPPP.jpg (the angles in whole degrees)"
                )
            skipped.append(name)
            continue
        tl, pl, tv, pv = (int(g) for g in match.groups()[:4])
        for what, value, top in (("tl", tl, 90), ("pl", pl, 359), ("tv", tv, 90), ("pv", pv, 359)):
            if value > top:
                raise UboError(f"{name!r}: {what} = {value} deg is out of range (0 to {top})")
        angles = (tl, pl, tv, pv)
        if angles in seen:
            raise UboError(f"{name!r}: the same angles as {seen[angles]!r} (tl {tl}, pl {pl}, tv {tv}, pv {pv})")
        seen[angles] = name
        entries.append(Entry(name, angles, read))
    if not entries:
        raise UboError("the zip holds no images named tlTTT plPPP tvTTT pvPPP.jpg: not a Bonn BTF database zip")
    return entries, scale, skipped


def _sidecar_scale(name: str, raw: bytes) -> float:
    try:
        scale = json.loads(raw.decode("utf-8"))["scale"]
    except (UnicodeDecodeError, ValueError, KeyError, TypeError):
        raise UboError(f"{name!r}: not a btfscan export's sidecar (JSON with a 'scale')") from None
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not 0 < scale < float("inf"):
        raise UboError(f"{name!r}: scale must be a positive number, got {scale!r}")
    return float(scale)


def _direction_set(directions: Sequence[Direction]) -> DirectionSet:
    ubo81 = DirectionSet.from_spec("ubo81")
    if set(directions) == set(ubo81.directions) and len(directions) == len(ubo81.directions):
        return ubo81
    return DirectionSet.from_spec({"list": sorted([d.theta, d.phi] for d in directions)})


def plan_of(entries: Sequence[Entry]) -> HemispherePlan:
    """The hemisphere plan of the entries: every pair of the light and view directions they hold."""
    lights = sorted({(tl, pl) for tl, pl, _, _ in (e.angles for e in entries)})
    views = sorted({(tv, pv) for _, _, tv, pv in (e.angles for e in entries)})
    return HemispherePlan(
        _direction_set([Direction(float(t), float(p)) for t, p in lights]),
        _direction_set([Direction(float(t), float(p)) for t, p in views]),
    )


def srgb_to_linear(u8: NDArray[np.uint8]) -> NDArray[np.float32]:
    """8-bit sRGB code values to linear [0, 1] (IEC 61966-2-1)."""
    c = u8.astype(np.float32) / np.float32(255.0)
    return np.asarray(np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4), dtype=np.float32)


def linear_to_srgb(linear: NDArray[np.floating]) -> NDArray[np.uint8]:
    """Linear [0, 1] (clipped) to 8-bit sRGB code values."""
    c = np.clip(linear, 0.0, 1.0)
    encoded = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)
    return np.asarray(np.round(encoded * 255.0), dtype=np.uint8)


def is_exr(entry: Entry) -> bool:
    return entry.name.lower().endswith(".exr")


def _exr(entry: Entry, raw: bytes, read: Callable[[Path], T]) -> T:
    with tempfile.NamedTemporaryFile(suffix=".exr") as tmp:  # OpenEXR reads files
        tmp.write(raw)
        tmp.flush()
        try:
            return read(Path(tmp.name))
        except ExrError as e:
            raise UboError(f"{entry.name!r}: not a readable EXR image ({str(e).split(': ', 1)[-1]})") from None


def _jpeg(entry: Entry, raw: bytes) -> PILImage.Image:
    """The entry opened (its header read, nothing decoded), refused unless it is the 8-bit JPEG its name says:
    a 16-bit PNG or a float TIFF named .jpg would lose its range to 8 bits."""
    buffer = io.BytesIO(raw)
    try:
        im = PILImage.open(buffer)
    except (OSError, ValueError, PILImage.DecompressionBombError) as e:  # PIL names the buffer: not shown
        why = str(e).replace(f" {buffer!r}", "").replace(repr(buffer), "")
        raise UboError(f"{entry.name!r}: not a readable JPEG image ({why})") from None
    if im.format != "JPEG":
        im.close()
        raise UboError(
            f"{entry.name!r}: a {im.format or 'non-JPEG'} image (mode {im.mode}) named .jpg; a Bonn zip's images "
            "are 8-bit sRGB JPEGs or linear EXRs (write a high-range image as EXR, tl... .exr)"
        )
    if im.mode not in JPEG_MODES:
        im.close()
        raise UboError(
            f"{entry.name!r}: a JPEG in mode {im.mode}; the Bonn layout's are 8-bit sRGB (or grey), or linear EXRs"
        )
    return im


def probe(entry: Entry) -> tuple[int, int]:
    """The entry's width and height from its header, its kind checked (nothing is decoded)."""
    raw = entry.read()
    if is_exr(entry):
        return _exr(entry, raw, exr_size)
    with _jpeg(entry, raw) as im:
        return im.size


def decode(entry: Entry, scale: float) -> Image:
    """The entry's image as linear radiance (h, w, 3) float32."""
    raw = entry.read()
    if is_exr(entry):
        return _exr(entry, raw, read_exr)
    im = _jpeg(entry, raw)
    try:
        with im:
            rgb = np.asarray(im.convert("RGB"), dtype=np.uint8)
    except (OSError, ValueError, PILImage.DecompressionBombError) as e:
        raise UboError(f"{entry.name!r}: not a readable JPEG image ({e})") from None
    return np.asarray(srgb_to_linear(rgb) * np.float32(scale), dtype=np.float32)


def import_ubo(
    names: Iterable[tuple[str, Callable[[], bytes]]],
    out: Path,
    material: str,
    source: str,
    progress: Callable[[Iterable[int]], Iterable[int]] = iter,
) -> Dataset:
    """Write the Bonn zip's entries (`names`: each entry's name and how to read it) as a hemisphere dataset folder
    `out`: images in plan order (views outer, lights inner), the manifest last. A database zip holds every pair
    (a dense scan: strategies replay on it); a zip of a scan that sampled some (our export of an adaptive scan)
    is imported as it is, and the manifest says how many of the plan's pairs it has."""
    entries, scale, skipped = parse_entries(names)
    exrs = sum(is_exr(e) for e in entries)
    if 0 < exrs < len(entries):  # the manifest says what the radiance is: one kind, or it would say it wrongly
        raise UboError(
            f"the zip mixes {len(entries) - exrs:,} JPEG and {exrs:,} EXR images (8-bit sRGB and linear "
            "radiance); a Bonn zip holds one kind"
        )
    plan = plan_of(entries)
    by_angles = {e.angles: e for e in entries}
    order = [(pair, by_angles[_whole(*pair)]) for pair in plan.pairs if _whole(*pair) in by_angles]
    try:  # every image's size from its header, before any is decoded
        check_pixels((repr(e.name), *probe(e)) for _, e in order)
    except DatasetError as e:
        raise UboError(str(e)) from None
    first: list[tuple[int, ...]] = []

    def frames() -> Iterator[tuple[Direction, Direction, Image]]:
        for k in progress(range(len(order))):
            pair, entry = order[k]
            image = decode(entry, scale)
            if not first:
                first.append(image.shape)
            elif image.shape != first[0]:
                raise UboError(
                    f"{entry.name!r}: {image.shape[1]} x {image.shape[0]} px, the others are "
                    f"{first[0][1]} x {first[0][0]}"
                )
            yield (*pair, image)

    jpeg = exrs == 0
    extra: dict[str, Any] = {
        "source": {
            "format": "ubo2003",
            "file": source,
            "images": (
                "8-bit sRGB JPEG, linearised on import (IEC 61966-2-1)" + (f", times {scale:g}" if scale != 1 else "")
                if jpeg
                else "linear EXR"
            ),
            "left_out": skipped[:20],
            "pairs": f"{len(order)} of the plan's {len(plan.pairs)}"
            + ("" if len(order) == len(plan.pairs) else " (not dense)"),
        }
    }
    return write_dataset(out, material, frames(), plan, extra)


def _whole(light: Direction, view: Direction) -> tuple[int, int, int, int]:
    return round(light.theta), round(light.phi), round(view.theta), round(view.phi)


def zip_entries(archive: zipfile.ZipFile) -> list[tuple[str, Callable[[], bytes]]]:
    return [(info.filename, functools.partial(archive.read, info)) for info in archive.infolist()]


def folder_entries(root: Path) -> list[tuple[str, Callable[[], bytes]]]:
    """The files under `root` (an unpacked zip) as entries, named relative to it."""
    return [(p.relative_to(root).as_posix(), p.read_bytes) for p in sorted(root.rglob("*")) if p.is_file()]


def export_ubo(dataset: Dataset, out: IO[bytes], images: str = "exr", folder: str = "") -> int:
    """Write `dataset`'s samples to `out` as a Bonn zip (each image named by its angles in whole degrees;
    `images`: "exr", linear 32-bit floats, "half", linear 16-bit floats (half the size), or "jpeg", 8-bit sRGB
    scaled so the P99.9 luminance is white, the scale in `ubo2003.json`). Two samples whose angles round to the
    same name are a `UboError`. Returns the count."""
    if images not in IMAGE_KINDS:
        raise UboError(f"images must be one of {', '.join(IMAGE_KINDS)}, got {images!r}")
    suffix = "jpg" if images == "jpeg" else "exr"
    names: dict[str, int] = {}
    for i, s in enumerate(dataset.samples):
        name = entry_name(s.light, s.view, suffix)
        if name in names:
            j = names[name]
            raise UboError(
                f"samples {j} and {i} are both {name!r} with the angles in whole degrees "
                f"({_angles_text(dataset, j)}; {_angles_text(dataset, i)})"
            )
        names[name] = i
    prefix = f"{folder}/" if folder else ""
    scale = 1.0
    if images == "jpeg":
        white = max((float(np.percentile(luminance(im), WHITE_PERCENTILE)) for im in dataset.images()), default=1.0)
        scale = white if white > 0 else 1.0
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:  # EXR and JPEG are compressed already
        for name, i in names.items():
            image = dataset.image(i)
            if images != "jpeg":
                with tempfile.NamedTemporaryFile(suffix=".exr") as tmp:
                    write_exr(Path(tmp.name), image, half=images == "half")
                    z.write(tmp.name, prefix + name)
            else:
                buffer = io.BytesIO()
                PILImage.fromarray(linear_to_srgb(image / scale)).save(
                    buffer, "JPEG", quality=JPEG_QUALITY, subsampling=0
                )
                z.writestr(prefix + name, buffer.getvalue())
        z.writestr(
            prefix + SIDECAR,
            json.dumps({"format": "ubo2003", "material": dataset.material, "images": images, "scale": scale}) + "\n",
        )
    return len(names)


def _angles_text(dataset: Dataset, i: int) -> str:
    s = dataset.samples[i]
    return f"light {s.light.theta:g}/{s.light.phi:g}, view {s.view.theta:g}/{s.view.phi:g}"
