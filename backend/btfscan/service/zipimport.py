"""Dataset zips coming into the archive: unpacked safely, checked, and reduced to what the format defines.

Contract: `unpack` refuses (as `TooLarge` or `Invalid`, of the field `file`, naming the member) a zip that
points outside its folder, declares more than the limit or more than `MAX_RATIO` times its packed size, holds
more than it declares, or has a corrupt member, before or while unpacking, never after; `keep_images` keeps
only the manifest's images and refuses names the archive keeps for itself.
"""

from __future__ import annotations

import json
import shutil
import zipfile
import zlib
from pathlib import Path, PurePosixPath
from typing import Any, BinaryIO

from btfscan.dataset import MANIFEST, Dataset
from btfscan.service.errors import Invalid, TooLarge
from btfscan.service.jobs import MAX_PLAN_POINTS, MAX_TAGS
from btfscan.store.archive import Archive, ArchiveError
from btfscan.ubo import NAME, UboError, folder_entries, import_ubo

MAX_RATIO = 100  # unpacked / packed, per member and in all: EXR is compressed already, so a dataset is ~1
MAX_PART_BYTES = 255  # a name's part: what ext4, XFS, APFS and NTFS take
MAX_NAME_CHARS = 1024  # a member's whole name
MAX_DEPTH = 32  # folders in a member's name (a dataset is two deep; a Bonn zip a few more)
MAX_SOURCE_BYTES = 8192  # a manifest's source block (a Bonn import's is some 300 bytes)
MAX_MEMBERS = 100_000  # entries in one zip (a dense ubo81 scan has 6,562)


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
        check_names(infos)
        declared = 0
        for info in infos:
            name = PurePosixPath(info.filename)
            if name.is_absolute() or ".." in name.parts or "\\" in info.filename or "\x00" in info.filename:
                raise refuse(f"the zip member {shown(info.filename)} points outside the dataset")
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
        check_bonn_size(root)
        try:
            return import_ubo(folder_entries(root), into / "bonn", material or Path(zip_name).stem, zip_name).root
        except UboError as e:
            raise refuse(str(e)) from None
    raise refuse(
        f"the zip holds no {MANIFEST} (a dataset folder has one at its top) and no Bonn database images "
        "(named tlTTT plPPP tvTTT pvPPP.jpg)",
    )


def shown(name: str) -> str:
    """A member's name in a message: as written, or its start and its length when long."""
    return repr(name) if len(name) <= 120 else f"{name[:80]!r}... ({len(name):,} characters)"


def name_problem(name: str) -> str | None:
    """What keeps a file system from taking `name` (a `/`-separated path), or None: its length, its depth, a
    part over MAX_PART_BYTES bytes."""
    parts = name.rstrip("/").split("/")
    if len(name) > MAX_NAME_CHARS:
        return f"a name of at most {MAX_NAME_CHARS:,} characters"
    if len(parts) > MAX_DEPTH + 1:
        return f"{len(parts) - 1:,} folders deep; at most {MAX_DEPTH}"
    long = [p for p in parts if len(p.encode()) > MAX_PART_BYTES]
    if long:
        return f"a part of {len(long[0].encode()):,} bytes; at most {MAX_PART_BYTES}, which file systems take"
    return None


def check_names(infos: list[zipfile.ZipInfo]) -> None:
    """Every member's name before anything is unpacked: not too many members, each name of parts a file system
    takes and not too deep, none twice, and no file where another member needs a folder (`x` beside `x/y`)."""
    if len(infos) > MAX_MEMBERS:
        raise refuse(f"the zip has {len(infos):,} members, more than {MAX_MEMBERS:,}")
    files: set[str] = set()
    folders: set[str] = set()
    for info in infos:
        name = info.filename.rstrip("/")
        problem = name_problem(info.filename)
        if problem is not None:
            raise refuse(f"the zip member {shown(info.filename)}: {problem}")
        parts = name.split("/")
        if name in files or (not info.is_dir() and name in folders):
            raise refuse(f"the zip member {shown(info.filename)} is in it twice, or as a file and a folder")
        (folders if info.is_dir() else files).add(name)
        folders.update("/".join(parts[:k]) for k in range(1, len(parts)))
    clash = sorted(files & folders)
    if clash:
        raise refuse(f"the zip member {shown(clash[0])} is a file, and other members are inside it as a folder")


def check_bonn_size(root: Path) -> None:
    """A Bonn zip's plan (every light with every view its names give) within a job plan's limit, before any
    image is read: 1,500 entries of distinct directions would make a plan of 2.25 million pairs."""
    lights, views = set(), set()
    for p in root.rglob("*"):
        m = NAME.fullmatch(p.name)
        if m is not None:
            lights.add(m.group(1, 2))
            views.add(m.group(3, 4))
    pairs = len(lights) * len(views)
    if pairs > MAX_PLAN_POINTS:
        raise refuse(
            f"the Bonn zip's {len(lights):,} light and {len(views):,} view directions make a plan of {pairs:,} "
            f"pairs; at most {MAX_PLAN_POINTS:,}"
        )


def check_manifest_names(root: Path) -> None:
    """The manifest's image names as a file system takes them (a part of at most 255 bytes, not too deep),
    each refused naming its sample before any is looked up (a 300-character name was a 500)."""
    try:
        raw = json.loads((root / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return  # the dataset's reader says what is wrong with the manifest itself
    samples = raw.get("samples") if isinstance(raw, dict) else None
    for i, sample in enumerate(samples if isinstance(samples, list) else []):
        image = sample.get("image") if isinstance(sample, dict) else None
        if not isinstance(image, str):
            continue
        problem = name_problem(image)
        if problem is not None:
            raise refuse(f"the manifest's sample {i}: image {shown(image)}: {problem}")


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
    except NotImplementedError as e:  # zipfile has no decoder for the member's method (99, WinZip's AES, say)
        raise refuse(f"the zip member {info.filename!r} uses a compression this server cannot read ({e})") from None
    except RuntimeError as e:  # zipfile's word for an encrypted member: there is no password to give it
        raise refuse(f"the zip member {info.filename!r} is encrypted ({e})") from None


def manifest_text(value: object, what: str, most: int) -> str:
    if not isinstance(value, str) or len(value) > most or "\x00" in value:
        raise refuse(f"the manifest's {what} must be text of at most {most:,} characters, without NUL")
    return value


def manifest_source(value: object) -> dict[str, Any] | None:
    """A manifest's `source` block (where an imported scan came from: a Bonn zip's file and what its images
    were), kept with the scan: an object of at most `MAX_SOURCE_BYTES` as JSON, or none."""
    if value is None:
        return None
    if not isinstance(value, dict) or len(json.dumps(value)) > MAX_SOURCE_BYTES:
        raise refuse(f"the manifest's source must be an object of at most {MAX_SOURCE_BYTES:,} bytes as JSON")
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
