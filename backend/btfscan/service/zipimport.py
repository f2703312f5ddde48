"""Dataset zips coming into the archive: unpacked safely, checked, and reduced to what the format defines.

Contract: `unpack` refuses (as `TooLarge` or `Invalid`, of the field `file`, naming the member) a zip that
points outside its folder, declares more than the limit or more than `MAX_RATIO` times its packed size, holds
more than it declares, or has a corrupt member, before or while unpacking, never after; `keep_images` keeps
only the manifest's images and refuses names the archive keeps for itself.
"""

from __future__ import annotations

import shutil
import zipfile
import zlib
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from btfscan.dataset import MANIFEST, Dataset
from btfscan.service.errors import Invalid, TooLarge
from btfscan.service.jobs import MAX_TAGS
from btfscan.store.archive import Archive, ArchiveError
from btfscan.ubo import NAME, UboError, folder_entries, import_ubo

MAX_RATIO = 100  # unpacked / packed, per member and in all: EXR is compressed already, so a dataset is ~1


def refuse(detail: str) -> Invalid:
    return Invalid(f"file: {detail}", "file")


def unpack(upload: BinaryIO, filename: str | None, into: Path, limit: int, material: str | None = None) -> Path:
    """Extract a dataset zip safely; returns the dataset root. No absolute paths or '..'; the sizes the zip
    declares are checked before anything is unpacked (in all at most `limit`, and at most `MAX_RATIO` times
    the packed size, per member and in all), and the bytes are counted while unpacking, so a member that holds
    more than it declares is refused as soon as it does. A corrupt member is a 422 naming it."""
    raw = into / "upload.zip"
    with open(raw, "wb") as out:  # the request guard has held the body to the upload limit already
        shutil.copyfileobj(upload, out, 1 << 20)
    packed = raw.stat().st_size
    try:
        archive = zipfile.ZipFile(raw)
    except (zipfile.BadZipFile, OSError, ValueError):
        raise refuse(f"{filename!r} is not a zip archive") from None
    root = into / "dataset"
    with archive:
        infos = archive.infolist()
        declared = 0
        for info in infos:
            name = PurePosixPath(info.filename)
            if name.is_absolute() or ".." in name.parts or "\\" in info.filename or "\x00" in info.filename:
                raise refuse(f"the zip member {info.filename!r} points outside the dataset")
            if info.file_size > MAX_RATIO * max(info.compress_size, 1) + 4096:
                raise refuse(
                    f"the zip member {info.filename!r} would unpack {info.compress_size:,} bytes to "
                    f"{info.file_size:,}, more than {MAX_RATIO} times",
                )
            declared += info.file_size
        if declared > limit:
            too_much = f"the zip unpacks to {declared:,} bytes, more than the limit of {limit >> 20} MB"
            raise TooLarge(f"file: {too_much}", "file")
        if declared > MAX_RATIO * packed + 4096:
            raise refuse(f"the zip unpacks to more than {MAX_RATIO} times its {packed:,} bytes")
        for info in infos:
            extract_member(archive, info, root)
    manifests = sorted(root.rglob(MANIFEST), key=lambda p: len(p.parts))
    if manifests:
        return manifests[0].parent
    if any(NAME.fullmatch(p.name) for p in root.rglob("*")):  # a Bonn database zip: images named by angles
        zip_name = filename or "upload.zip"
        try:
            return import_ubo(folder_entries(root), into / "bonn", material or Path(zip_name).stem, zip_name).root
        except UboError as e:
            raise refuse(str(e)) from None
    raise refuse(
        f"the zip holds no {MANIFEST} (a dataset folder has one at its top) and no Bonn database images "
        "(named tlTTT plPPP tvTTT pvPPP.jpg)",
    )


def extract_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, root: Path) -> None:
    target = root / info.filename
    if info.is_dir():
        target.mkdir(parents=True, exist_ok=True)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        with archive.open(info) as source, open(target, "wb") as out:
            written = 0
            while block := source.read(1 << 20):
                written += len(block)
                if written > info.file_size:
                    raise refuse(
                        f"the zip member {info.filename!r} holds more than the {info.file_size:,} "
                        "bytes its header declares",
                    )
                out.write(block)
    except (zipfile.BadZipFile, zlib.error, EOFError) as e:  # a bad CRC, a false size, a truncated stream
        raise refuse(f"the zip member {info.filename!r} is corrupt ({e})") from None
    except NotImplementedError as e:  # zipfile has no decoder for the member's method (e.g. 99, WinZip AES)
        raise refuse(f"the zip member {info.filename!r} uses a compression this server cannot read ({e})") from None
    except RuntimeError as e:  # zipfile's word for an encrypted member: there is no password to give it
        raise refuse(f"the zip member {info.filename!r} is encrypted ({e})") from None


def manifest_text(value: object, what: str, most: int) -> str:
    if not isinstance(value, str) or len(value) > most or "\x00" in value:
        raise refuse(f"the manifest's {what} must be text of at most {most:,} characters, without NUL")
    return value


def manifest_tags(value: object) -> list[str]:
    if not isinstance(value, list) or len(value) > MAX_TAGS:
        raise refuse(f"the manifest's tags must be a list of at most {MAX_TAGS}")
    return [manifest_text(t, "tags", 100).strip() for t in value if str(t).strip()]


def keep_images(archive: Archive, dataset: Dataset, root: Path, clean: Path) -> Path:
    """A folder of just the dataset's images, moved out of the unpacked `root` (its manifest is written from
    the rows later): anything else the zip carried (an evaluation, files the archive uses for itself) stays
    behind. Names the archive keeps for its own files are refused."""
    for i, s in enumerate(dataset.samples):
        try:
            archive.check_sample_name(s.image)
        except ArchiveError as e:
            raise refuse(f"sample {i}: {e}") from None
        target = clean / s.image
        if not target.exists():  # two samples may share an image; the unpacked copy is discarded anyway
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(root / s.image, target)
    return clean
