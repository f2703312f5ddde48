"""`btfscan serve`, `btfscan openapi` and `btfscan keys`: the lab server and its keys.

The server's settings come from BTFSCAN_* variables, overridden by the flags given here.
"""

from __future__ import annotations

import argparse
import os
import stat
import sys
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from btfscan.cli.db import database_url
from btfscan.service.events import KEY_REVOKED, publish
from btfscan.store.archive import Archive
from btfscan.store.db import check_schema, check_secrets, make_engine
from btfscan.store.keys import authenticate, create_key, revoke
from btfscan.store.models import ApiKey, Role


def cmd_serve(a: argparse.Namespace) -> None:
    import uvicorn

    from btfscan.api.app import create_app
    from btfscan.api.logs import log_config
    from btfscan.api.settings import Settings

    overrides: dict[str, Any] = {"host": a.host, "port": a.port}
    for name in ("url", "archive", "archive_cache", "config", "forwarded_allow_ips"):
        if getattr(a, name) is not None:
            overrides["database_url" if name == "url" else name] = getattr(a, name)
    if a.no_workers:
        overrides["workers"] = False
    if a.anonymous_read is not None:
        overrides["anonymous_read"] = a.anonymous_read
    settings = Settings(**overrides)
    check_secrets(settings.database_url)
    engine = make_engine(settings.database_url)
    try:
        check_schema(engine)  # refuse an outdated schema before binding the port
    finally:
        engine.dispose()
    Archive(settings.archive, settings.archive_cache).check()  # a folder it can make, or a bucket it may use
    reading = "open to anyone" if settings.reading_is_open() else "for keys only"
    print(f"btfscan server on http://{settings.host}:{settings.port} (reading {reading}; docs at /docs)", flush=True)
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level=a.log_level,
        log_config=log_config(),  # API keys never reach the log
        timeout_graceful_shutdown=5,  # watchers' WebSockets would otherwise hold the shutdown
        proxy_headers=True,  # behind a TLS proxy: the client's address and https, from that proxy only
        forwarded_allow_ips=settings.forwarded_allow_ips,
    )


def openapi_schema() -> str:
    """The API's OpenAPI schema as stable JSON (what the dashboard's client is generated from): any server's,
    so rig names are strings and every read takes a key (a served schema names its own rigs)."""
    import json

    from btfscan.api.app import create_app, served_schema
    from btfscan.api.settings import Settings

    schema = served_schema(create_app(Settings(config=None)), None, open_reading=False)
    return json.dumps(schema, indent=1, sort_keys=True) + "\n"


def cmd_openapi(a: argparse.Namespace) -> None:
    text = openapi_schema()
    if a.out is None:
        sys.stdout.write(text)
    else:
        a.out.write_text(text, encoding="utf-8")


def cmd_keys(a: argparse.Namespace) -> None:
    engine = make_engine(database_url(a))
    check_schema(engine)
    try:
        with Session(engine) as s:
            if a.keys_command == "create":
                row, key = create_key(s, a.name or f"{a.role}-key", Role(a.role))
                print(f"key {row.id} ({row.name}, {row.role}); it is shown only now:\n{key}")
            elif a.keys_command == "list":
                for k in s.query(ApiKey).order_by(ApiKey.id):
                    revoked = f", revoked {k.revoked_at:%Y-%m-%d}" if k.revoked_at else ""
                    print(f"{k.id:4d}  {k.role:<8}  {k.name}  (made {k.created_at:%Y-%m-%d}{revoked})")
            elif a.keys_command == "revoke":
                gone = revoke(s, a.id)
                if gone is None:
                    raise ValueError(f"no key {a.id}")
                publish(s, KEY_REVOKED, {"key": gone.id})  # a running server closes its open WebSockets
                s.commit()
                print(f"key {gone.id} ({gone.name}) is revoked")
            else:
                ensure_local_key(s, a.file, Role(a.role))
    finally:
        engine.dispose()


def ensure_local_key(session: Session, file: Path, role: Role) -> None:
    """The key in `file` if it is still valid; else a new one, written there readable by this user only."""
    if file.is_file():
        key = file.read_text(encoding="utf-8").strip()
        if authenticate(session, key) is not None:
            print(f"the local {role} key is in {file} (export BTFSCAN_KEY=$(cat {file}))")
            return
    row, key = create_key(session, f"local-{role}", role)
    file.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, stat.S_IRUSR | stat.S_IWUSR)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(key + "\n")
    print(
        f"made a local {role} key (id {row.id}), saved in {file}:\n  {key}\n"
        f"use it in the dashboard (Keys), or from a shell: export BTFSCAN_KEY=$(cat {file})"
    )


def add_commands(sub: Any) -> None:
    s = sub.add_parser("serve", help="the lab server: REST API, live events, and one worker per configured rig")
    s.add_argument(
        "--host",
        default=os.environ.get("BTFSCAN_HOST", "127.0.0.1"),
        help="the address to serve on (default: $BTFSCAN_HOST, else 127.0.0.1; 0.0.0.0: every interface)",
    )
    s.add_argument(
        "--port",
        type=int,
        default=int(os.environ.get("BTFSCAN_PORT", "8000")),
        help="the port (default: $BTFSCAN_PORT, else 8000)",
    )
    s.add_argument("--url", help="database URL (default: $BTFSCAN_DATABASE_URL, else sqlite:///btfscan.db)")
    s.add_argument(
        "--archive", help="the archive: a folder or s3://bucket/prefix (default: $BTFSCAN_ARCHIVE, else ./archive)"
    )
    s.add_argument(
        "--forwarded-allow-ips",
        metavar="IPS",
        help="the TLS proxy's addresses or networks whose forwarded headers are believed (default: 127.0.0.1)",
    )
    s.add_argument(
        "--archive-cache", type=Path, help="an s3:// archive's working copy here (default: $BTFSCAN_ARCHIVE_CACHE)"
    )
    s.add_argument("--config", type=Path, help="rig configuration (TOML); default: the embedded simulated rig")
    s.add_argument("--no-workers", action="store_true", help="API only; run `btfscan worker` next to each rig")
    s.add_argument(
        "--anonymous-read",
        dest="anonymous_read",
        action="store_true",
        default=None,
        help="let anyone read without a key (default: only when serving on a loopback address)",
    )
    s.add_argument("--no-anonymous-read", dest="anonymous_read", action="store_false", help="every read needs a key")
    s.add_argument(
        "--log-level",
        default="info",
        choices=["critical", "error", "warning", "info", "debug"],
        help="default info (one line a request)",
    )
    s.set_defaults(func=cmd_serve)

    o = sub.add_parser("openapi", help="print (or write) the API's OpenAPI schema")
    o.add_argument("--out", type=Path, help="write it here (default: standard output)")
    o.set_defaults(func=cmd_openapi)

    k = sub.add_parser("keys", help="API keys: create (shown once), list, revoke")
    k.add_argument("--url", help="database URL (default: $BTFSCAN_DATABASE_URL, else sqlite:///btfscan.db)")
    verbs = k.add_subparsers(dest="keys_command", required=True)
    c = verbs.add_parser("create", help="a new key of a role, printed once (only its digest is stored)")
    c.add_argument("--role", required=True, choices=[r.value for r in Role], help="what the key may do")
    c.add_argument("--name", help="who or what holds it (default ROLE-key)")
    verbs.add_parser("list", help="every key: id, role, name, when it was made, and whether it is revoked")
    r = verbs.add_parser("revoke", help="revoke the key with this id (it authenticates nobody from then on)")
    r.add_argument("id", type=int, help="the key's id (`GET /api/keys` lists them)")
    e = verbs.add_parser("ensure", help="make a local key in FILE unless the one there still works")
    e.add_argument("--file", type=Path, required=True, help="the key's file: made (mode 600) with a new key if missing")
    e.add_argument("--role", default="admin", choices=[r.value for r in Role], help="a new key's role (default admin)")
    k.set_defaults(func=cmd_keys)
