"""The dashboard's API client is generated from the server's schema: this fails when the committed copy of
the schema (frontend/src/lib/openapi.json) is not the server's; `make api` regenerates both it and the types."""

from __future__ import annotations

from pathlib import Path

from btfscan.cli.server import openapi_schema

COPY = Path(__file__).resolve().parents[2] / "frontend" / "src" / "lib" / "openapi.json"


def test_the_dashboards_copy_of_the_schema_is_the_servers() -> None:
    assert COPY.read_text(encoding="utf-8") == openapi_schema(), "the API changed: run `make api` and commit the result"
