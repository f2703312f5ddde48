"""A process SIGKILLed in each of the archive's other crash windows, then the archive used again: an import
killed between its folder move and its commit, an export killed while it writes its zip, an evaluation killed
while it scores. Each leaves nothing that a later scan writes beside, nothing start-up keeps, and no previous
result shown as the current one. The kills are real (SIGKILL at that very point, in a child process)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from btfscan.geometry import InPlanePath
from btfscan.service.evaluations import Evaluations
from btfscan.service.transfer import export_dataset, import_zip
from btfscan.simulation import simulate_scan
from btfscan.store.archive import Archive
from btfscan.store.db import make_engine, upgrade
from btfscan.store.models import Scan
from tests.service.archived import in_plane
from tests.service.test_evaluations import EVERY_T, finished

ROOT = Path(__file__).resolve().parents[2]
PATH = InPlanePath(-20, 20, 10, -10)


def killed(script: str, *args: str) -> None:
    """Run `script` (Python) in a child process that SIGKILLs itself where the script says; it must die so."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    done = subprocess.run([sys.executable, "-c", script, *args], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGKILL, done.stderr


def dataset_zip(tmp_path: Path) -> Path:
    folder = tmp_path / "made"
    simulate_scan("green-resin", folder, size=16, path=PATH)
    out = tmp_path / "made.zip"
    with zipfile.ZipFile(out, "w") as z:
        for f in sorted(folder.rglob("*")):
            z.write(f, Path("made") / f.relative_to(folder))
    return out


IMPORT = """
import os, shutil, signal, sys
from pathlib import Path
from sqlalchemy.orm import Session
from btfscan.service.transfer import import_zip
from btfscan.store.archive import Archive
from btfscan.store.db import make_engine

move = shutil.move
def moved_then_killed(a, b):
    move(a, b)
    if Path(b).parent.name == "scans":
        os.kill(os.getpid(), signal.SIGKILL)  # the scan's folder is in place, its rows not committed
shutil.move = moved_then_killed
with Session(make_engine(sys.argv[1])) as s, open(sys.argv[3], "rb") as f:
    import_zip(Archive(Path(sys.argv[2])), s, f, "made.zip", 1 << 30, "op")
"""


def test_an_import_killed_before_its_commit_leaves_no_folder_a_scan_writes_beside(
    env: tuple[sessionmaker[Session], Archive], db_url: str, tmp_path: Path
) -> None:
    sessions, archive = env
    upload = dataset_zip(tmp_path)
    killed(IMPORT, db_url, str(archive.root), str(upload))
    stray = sorted((archive.root / "scans").iterdir())
    assert len(stray) == 1  # its folder, with no row
    with sessions() as s:
        assert s.scalars(select(Scan)).all() == []
        with open(upload, "rb") as f:  # the next import: before, a 409 "run the start-up reconciliation"
            scan = import_zip(archive, s, f, "made.zip", 1 << 30, "op")
        images = sorted(p.name for p in (archive.resolve(scan.folder) / "images").iterdir())
        assert images == sorted(Path(x.image).name for x in scan.samples)  # its own, nothing beside them
        owned = {Path(f).name for f in s.scalars(select(Scan.folder))}
    for folder in (archive.root / "scans").iterdir():
        if folder.name not in owned:  # PostgreSQL gave the next import another id: the stray is still there
            os.utime(folder, (folder.stat().st_atime - 120, folder.stat().st_mtime - 120))  # start-up, later
    with sessions() as s:
        report = archive.reconcile(s, unowned=True)  # what start-up does
    assert {p.name for p in (archive.root / "scans").iterdir()} == owned  # only folders that have their rows
    moved = sorted((archive.root / "orphans").iterdir())
    assert [p.name.split("-")[0] for p in moved] == [stray[0].name]
    assert len(list((moved[0] / "images").iterdir())) == 5  # kept, not deleted
    if report.strays:
        assert "scan folder(s) with no row moved to orphans/" in str(report)


EXPORT = """
import os, signal, sys, zipfile
from pathlib import Path
from btfscan.service.transfer import export_dataset
from btfscan.store.archive import Archive
from tests.service.archived import in_plane

archive = Archive(Path(sys.argv[1]))
scan = in_plane(archive, 1, [-20.0, -10.0, 0.0, 10.0, 20.0])
write = zipfile.ZipFile.write
def written_then_killed(self, *a, **k):
    write(self, *a, **k)
    os.kill(os.getpid(), signal.SIGKILL)  # one image in the zip, the rest not
zipfile.ZipFile.write = written_then_killed
export_dataset(archive, scan)
"""


def test_an_export_killed_or_failed_leaves_no_zip_behind(db_url: str, tmp_path: Path) -> None:
    archive = Archive(tmp_path / "archive")
    killed(EXPORT, str(archive.root))
    left = list((archive.root / "exports").iterdir())
    assert [p.suffix for p in left] == [".zip"]  # in the archive's scratch folder, under its process
    upgrade(db_url)
    engine = make_engine(db_url)
    with Session(engine) as s:
        report = archive.reconcile(s, unowned=True)
    engine.dispose()
    assert report.cleaned == [f"exports/{left[0].name}"]
    assert list((archive.root / "exports").iterdir()) == []
    scan = in_plane(archive, 2, [-20.0, 0.0, 20.0])
    archive.resolve(f"{scan.folder}/{scan.samples[1].image}").unlink()  # an export that fails part-way
    with pytest.raises(FileNotFoundError):
        export_dataset(archive, scan)
    assert list((archive.root / "exports").iterdir()) == []  # before: its partial zip stayed in /tmp


EVALUATE = """
import os, signal, sys
from pathlib import Path
import btfscan.service.evaluations as evaluations
from btfscan.store.archive import Archive
from tests.service.archived import PATH, in_plane

archive = Archive(Path(sys.argv[1]))
dense = in_plane(archive, 1, [PATH.axis.value(k) for k in range(PATH.grid.size)])
def scoring_then_killed(*a, progress, **k):
    for _ in progress([("uniform", 3)]):
        os.kill(os.getpid(), signal.SIGKILL)  # under way: its first score being made
evaluations.evaluate = scoring_then_killed
evaluations.Evaluations().start(archive, dense, ["uniform"], [3], False)
import time
time.sleep(60)
"""


def test_an_evaluation_killed_while_it_runs_is_shown_as_interrupted_not_as_the_last_result(tmp_path: Path) -> None:
    archive = Archive(tmp_path / "archive")
    dense = in_plane(archive, 1, EVERY_T)
    first = Evaluations()
    first.start(archive, dense, ["uniform"], [3], False)
    assert finished(first, archive, dense).state == "done"  # the previous result, on disk
    killed(EVALUATE, str(archive.root))
    after = Evaluations().get(archive, dense)  # the server started again
    assert after is not None
    assert after.state == "failed"  # before: the previous result, as done
    assert str(after.error).startswith("interrupted: the server stopped while it ran")
    again = Evaluations()  # and it can be run again
    again.start(archive, dense, ["uniform"], [3], False)
    assert finished(again, archive, dense).state == "done"
