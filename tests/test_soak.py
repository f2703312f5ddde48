"""The soak of bench/soak.py in a short form: six scans on a SHOT-304GS and an AZ rig whose simulators fail 5 %
of their exchanges at random, a worker killed with SIGKILL mid-scan; every scan ends completed or failed naming
the device and the command, the stage stands still after each failure, the archive is consistent, nothing is
lost (SQLite and PostgreSQL). The invariants are checked, not the counts: which scans fail is up to chance."""

from __future__ import annotations

from pathlib import Path

from bench.soak import soak


def test_a_short_soak_under_faults_keeps_every_invariant(db_url: str, tmp_path: Path) -> None:
    figures = soak(scans=6, kills=1, rate=0.05, seed=7, url=db_url, workdir=tmp_path, timeout_s=240)
    assert figures.problems == [], figures.report()
    assert figures.completed + figures.failed == 6
    assert figures.kills == 1
    assert sum(figures.faults["shot"].values()) > 0  # the faults really were injected
    assert sum(figures.faults["az"].values()) > 0
