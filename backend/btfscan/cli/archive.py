"""`btfscan archive migrate SRC DST`: copy an archive between a folder and object storage, with checksums."""

from __future__ import annotations

import argparse
import functools
import sys
from typing import Any

from btfscan.store.storage import StorageError, migrate, open_storage


def cmd_archive(a: argparse.Namespace) -> None:
    say = functools.partial(print, file=sys.stderr, flush=True)
    done = migrate(open_storage(a.source), open_storage(a.target), say)
    print(f"archive {a.source} -> {a.target}: {done}")
    if done.conflicts:  # the run is not a migration done: exit 2, as for any refusal
        raise StorageError(f"{a.target} holds {len(done.conflicts)} file(s) unlike the source's; see above")


def add_commands(sub: Any) -> None:
    p = sub.add_parser("archive", help="the archive's files: migrate them between a folder and object storage")
    verbs = p.add_subparsers(dest="archive_command", required=True)
    m = verbs.add_parser(
        "migrate",
        help="copy every file of an archive to another (a folder or s3://bucket/prefix), each checked by SHA-256",
        description="Copies the archive's files (not its database: the scans' rows stay where they are) from SRC to "
        "DST, reading each copy back to compare checksums. Files already at DST with the same checksum are "
        "skipped, so an interrupted migration is run again; files at DST with other contents are named and left. "
        "Run it with the server and workers stopped, then start them with --archive DST.",
    )
    m.add_argument("source", metavar="SRC", help="the archive now: a folder or s3://bucket/prefix")
    m.add_argument("target", metavar="DST", help="where it goes: a folder or s3://bucket/prefix")
    m.set_defaults(func=cmd_archive)
