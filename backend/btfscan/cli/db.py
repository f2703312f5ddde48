"""`btfscan db upgrade|status`: run the archive's migrations, or tell where a database stands."""

from __future__ import annotations

import argparse
import os
from typing import Any

from btfscan.store.db import current_revision, head_revision, make_engine, upgrade

DEFAULT_URL = "sqlite:///btfscan.db"


def database_url(a: argparse.Namespace) -> str:
    return str(a.url or os.environ.get("BTFSCAN_DATABASE_URL") or DEFAULT_URL)


def cmd_db(a: argparse.Namespace) -> None:
    url = database_url(a)
    if a.db_command == "upgrade":
        print(f"database {make_engine(url).url.render_as_string(hide_password=True)} is at revision {upgrade(url)}")
        return
    engine = make_engine(url)
    current, head = current_revision(engine), head_revision()
    state = "up to date" if current == head else f"outdated: run `btfscan db upgrade` (needs {head})"
    print(f"database {engine.url.render_as_string(hide_password=True)}: revision {current or 'none'}, {state}")
    engine.dispose()


def add_commands(sub: Any) -> None:
    d = sub.add_parser("db", help="the archive database: upgrade (run migrations) or status")
    d.add_argument("--url", help=f"SQLAlchemy URL (default: $BTFSCAN_DATABASE_URL, else {DEFAULT_URL})")
    verbs = d.add_subparsers(dest="db_command", required=True)
    verbs.add_parser("upgrade", help="apply every migration not yet applied")
    verbs.add_parser("status", help="the database's schema revision against the code's")
    d.set_defaults(func=cmd_db)
