"""Hostile dataset zips, made by mutating a valid one at random: member names (long, deep, twice, a file where
a folder is, outside the folder, odd characters), the manifest (its fields of the wrong type or size, keys
missing), the images (cut short, not images). Every answer is a 201 or a refusal naming what is wrong (413,
422), never a 500; a refusal stores nothing and leaves no scratch file; no body names a folder of the server.
`BTFSCAN_FUZZ_EXAMPLES` zips per kind of mutation (10 in `make test`; `make fuzz` runs 200), a fixed seed."""

from __future__ import annotations

import io
import json
import os
import random
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.api.conftest import Api
from tests.api.test_hostile import _dataset_zip, _upload

EXAMPLES = int(os.environ.get("BTFSCAN_FUZZ_EXAMPLES", "10"))
Members = list[tuple[str, bytes]]
ODD = ["..", ".", "", " ", "\\", "a\\b", "ü", "名", "\x7f", "x" * 256, "con", "a:b", "*", "?", "~", "-", "%2e%2e"]


def _members(data: bytes) -> Members:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return [(n, z.read(n)) for n in z.namelist()]


def _zip(members: Members) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns of a name twice: that is one of the mutations
        for name, data in members:
            z.writestr(zipfile.ZipInfo(name), data)
    return out.getvalue()


def rename(rng: random.Random, members: Members) -> Members:
    """One member's name changed: a part made long, odd or deep, a copy of another's, a file where a folder is."""
    k = rng.randrange(len(members))
    name, data = members[k]
    parts = name.split("/")
    match rng.randrange(5):
        case 0:
            parts[rng.randrange(len(parts))] = rng.choice(ODD) * rng.choice([1, 2, 50])
        case 1:
            parts[-1:-1] = ["d"] * rng.choice([1, 31, 33, 400])
        case 2:
            parts = members[rng.randrange(len(members))][0].split("/")  # twice
        case 3:
            parts = parts[:-1]  # the folder's own name as a file beside its members
        case _:
            parts = ["", *parts] if rng.random() < 0.5 else ["..", *parts]  # absolute, or outside
    members[k] = ("/".join(parts) or "x", data)
    return members


def manifest(rng: random.Random, members: Members) -> Members:
    """The manifest with one field swapped for a value of another type or a hostile size, or a key dropped."""
    k = next(i for i, (n, _) in enumerate(members) if n.endswith("manifest.json"))
    doc = json.loads(members[k][1])
    values: list[object] = [None, -1, 0, 1.5, 1e308, 2**64, "", "x" * 20_000, [], {}, [None] * 1000, True, "NaN"]
    target = doc["samples"][rng.randrange(len(doc["samples"]))] if rng.random() < 0.6 else doc
    key = rng.choice(sorted(target))
    if rng.random() < 0.2:
        del target[key]
    elif isinstance(target[key], dict) and target[key] and rng.random() < 0.5:
        inner = rng.choice(sorted(target[key]))
        target[key][inner] = rng.choice(values)
    else:
        target[key] = rng.choice(values)
    members[k] = (members[k][0], json.dumps(doc).encode())
    return members


def image(rng: random.Random, members: Members) -> Members:
    """One image cut short, emptied, replaced by another format's bytes, or by noise."""
    exrs = [i for i, (n, _) in enumerate(members) if n.endswith(".exr")]
    k = rng.choice(exrs)
    name, data = members[k]
    choice = rng.randrange(4)
    if choice == 0:
        data = data[: rng.randrange(len(data))]
    elif choice == 1:
        data = b""
    elif choice == 2:
        data = b"\x89PNG\r\n\x1a\n" + bytes(rng.randrange(256) for _ in range(64))
    else:
        data = bytes(rng.randrange(256) for _ in range(len(data)))
    members[k] = (name, data)
    return members


@pytest.mark.parametrize("mutate", [rename, manifest, image], ids=["names", "manifest", "images"])
def test_a_mutated_dataset_zip_is_imported_or_refused_by_name_never_a_500(
    api: Api, tmp_path: Path, mutate: Callable[[random.Random, Members], Members]
) -> None:
    rng = random.Random(f"btfscan-imports-{mutate.__name__}")
    valid = _members(_dataset_zip(tmp_path))
    root = str(api.settings.archive)
    stored = 0
    for example in range(EXAMPLES):
        data = _zip(mutate(rng, [*valid]))
        r = _upload(api, data)
        assert r.status_code in (201, 413, 422), (example, r.status_code, r.text)
        detail = r.json().get("detail", "") if r.status_code != 201 else ""
        assert root not in detail, detail
        assert "/tmp" not in detail, detail
        assert " at 0x" not in detail, detail
        stored += r.status_code == 201
        total = api.client.get("/api/scans", headers=api.auth("viewer")).json()["total"]
        assert total == stored, (example, r.text)  # a refusal stored nothing
        scratch = [p for kind in ("incoming", "exports") for p in (Path(api.settings.archive) / kind).glob("*")]
        assert scratch == [], scratch  # and left nothing behind
