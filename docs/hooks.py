"""MkDocs hooks: the reference pages generated from the code, and benchmark figures from bench/results.

Generated pages (nothing of them is written by hand, so they cannot fall behind the code):
- reference/cli.md: every `btfscan` command's `--help`, walked from `btfscan.cli.build_parser()`;
- reference/configuration.md: every rig TOML key (`btfscan.rig.config.KEYS`, the table the parser accepts),
  the embedded default rig, every server setting (`btfscan.api.settings.Settings`) and every other
  BTFSCAN_* variable the code reads;
- reference/rest-api.md: every operation and schema of the served OpenAPI document
  (`frontend/src/lib/openapi.json`, which a test keeps equal to what the server serves).

In any page, `{{bench FILE KEY.PATH FORMAT}}` is replaced by a value of a JSON file bench/ wrote
(`{{bench camera.json calibration.seconds .0f}}`); a missing file or key fails the build. Whole result files
are included with pymdownx.snippets (`--8<-- "bench/results/run.txt"`).
"""

from __future__ import annotations

import argparse
import html
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files
from mkdocs.structure.pages import Page

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
OPENAPI = ROOT / "frontend" / "src" / "lib" / "openapi.json"

# BTFSCAN_* variables read outside the server's Settings, with what they do
OTHER_VARIABLES = {
    "BTFSCAN_SERVER": "the client commands' server (`--server`), default http://127.0.0.1:8000",
    "BTFSCAN_KEY": "the client commands' API key (`--key`)",
    "BTFSCAN_REQUIRE_SECRETS": "1: refuse a PostgreSQL URL with a missing or placeholder password (compose sets it)",
    "BTFSCAN_MIGRATIONS": "the Alembic migrations folder, when the package is not run from the repository",
    "BTFSCAN_TEST_POSTGRES": "tests: the PostgreSQL admin URL (default postgresql+psycopg://postgres@127.0.0.1:5432/test)",
    "BTFSCAN_FUZZ_EXAMPLES": "tests: schemathesis cases per operation (`make test` 10, `make fuzz` 200)",
    "BTFSCAN_EXE": "browser tests: the btfscan executable to start (default .venv/bin/btfscan)",
    "BTFSCAN_HOST": "compose: the name the lab reaches the server by, through the TLS proxy (deploy/Caddyfile)",
    "BTFSCAN_TLS": "compose: the proxy's certificate: `internal` (Caddy's CA) or `/certs/lab.crt /certs/lab.key`",
    "AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION, AWS_PROFILE": (
        "an `s3://` archive's endpoint (unset: AWS itself) and credentials, as boto3 reads them"
    ),
}


def on_files(files: Files, config: MkDocsConfig) -> Files:
    for path, text in generated_pages().items():
        files.append(File.generated(config, path, content=text))
    return files


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, files: Files) -> str:
    return BENCH_VALUE.sub(lambda m: bench_value(m.group(1), m.group(2), m.group(3), page.file.src_uri), markdown)


def generated_pages() -> dict[str, str]:
    return {
        "reference/cli.md": cli_page(),
        "reference/configuration.md": configuration_page(),
        "reference/rest-api.md": rest_page(json.loads(OPENAPI.read_text(encoding="utf-8"))),
    }


# ---------------------------------------------------------------- benchmark values

BENCH_VALUE = re.compile(r"\{\{bench ([\w.-]+\.json) ([\w.\[\]-]+)(?: ([^}\s]+))?\}\}")


def bench_value(name: str, path: str, fmt: str | None, where: str) -> str:
    file = RESULTS / name
    if not file.is_file():
        raise ValueError(f"{where}: {{{{bench {name} ...}}}}: bench/results/{name} is missing (run make bench)")
    value: Any = json.loads(file.read_text(encoding="utf-8"))
    for part in path.split("."):
        key: str | int = int(part) if isinstance(value, list) and part.lstrip("-").isdigit() else part
        try:
            value = value[key]
        except (KeyError, IndexError, TypeError):
            raise ValueError(f"{where}: bench/results/{name} has no {path!r} (at {part!r})") from None
    return format(value, fmt) if fmt else str(value)


# ---------------------------------------------------------------- the command line


def commands(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ("btfscan",), summary: str = ""
) -> Iterator[tuple[str, argparse.ArgumentParser, str]]:
    """(command, its parser, its help line) for every command of the parser, depth first."""
    yield " ".join(path), parser, summary
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield from commands(sub, (*path, name), helps.get(name, ""))


def cli_page() -> str:
    os.environ["COLUMNS"] = "110"  # argparse wraps help to the terminal's width: the same on every machine
    from btfscan.cli import build_parser

    lines = [
        "# Command line",
        "",
        "Every command of `btfscan` (`.venv/bin/btfscan` after `make setup`) with its `--help`, generated from the",
        "parser itself. Bad input ends a command with `btfscan: error: ...` naming the file and the problem (exit",
        "code 2); a rig fault (timeout, alarm, limit sensor, lost connection) with `btfscan: rig error: ...` (exit 3).",
        "`--n` takes `30`, `10,20,30`, `5:60` (inclusive) or `5:60:5`.",
        "",
        "| command | what it does |",
        "| --- | --- |",
    ]
    every = list(commands(build_parser()))
    for name, parser, summary in every[1:]:
        lines.append(f"| [`{name}`](#{anchor(name)}) | {cell(summary or parser.description or '')} |")
    for name, parser, _ in every:
        lines += ["", f"## {name}", "", "```text", parser.format_help().rstrip(), "```"]
    return "\n".join(lines) + "\n"


def cell(text: str) -> str:
    """Text for one cell of a Markdown table: one line, its pipes escaped."""
    return " ".join(text.split()).replace("|", "\\|")


def anchor(heading: str) -> str:
    """The id MkDocs' table of contents gives a heading (the default slugify)."""
    text = re.sub(r"[^\w\s-]", "", heading.lower()).strip()
    return re.sub(r"[-\s]+", "-", text)


# ---------------------------------------------------------------- configuration


def configuration_page() -> str:
    from btfscan.api.settings import Settings
    from btfscan.rig.config import DEFAULT_CONFIG, KEYS

    lines = [
        "# Configuration",
        "",
        "## Rig files (TOML)",
        "",
        "One or many `[[rig]]` tables, given to `btfscan serve --config FILE`, `btfscan worker --config FILE`,",
        "`btfscan rig --config FILE` and `btfscan calibrate --config FILE` (or `BTFSCAN_CONFIG`). Every key is",
        "checked: a key not listed here, a wrong type or an impossible value is an error naming the file and the",
        "key path (`lab.toml: rig[0].stage.axes.pan: soft limits 10.0..5.0 are empty`). Generated from",
        "`btfscan.rig.config.KEYS`, the table the parser accepts.",
    ]
    for table, keys in KEYS.items():
        title = table.replace("AXIS", "pan|tilt|roll|light")
        header = f"[[{title}]]" if table == "rig" else f"[{title}]"
        lines += ["", f"### `{header}`", "", "| key | meaning |", "| --- | --- |"]
        lines += [f"| `{key}` | {cell(text)} |" for key, text in keys.items()]
    lines += [
        "",
        "### The embedded default",
        "",
        "Without `--config` the server, a worker and `btfscan rig` use this one simulated rig:",
        "",
        "```toml",
        DEFAULT_CONFIG.strip(),
        "```",
        "",
        "## Server settings",
        "",
        "Environment variables of `btfscan serve` (most also flags of it: `btfscan serve --help`), read by",
        "`btfscan.api.settings.Settings`; `.env.example` shows them for the compose deployment.",
        "",
        "| variable | default | meaning |",
        "| --- | --- | --- |",
    ]
    prefix = Settings.model_config.get("env_prefix", "")
    for name, field in Settings.model_fields.items():
        default = "unset" if field.default is None else f"`{field.default}`"
        lines.append(f"| `{prefix}{name.upper()}` | {default} | {cell(field.description or '')} |")
    lines += ["", "## Other variables", "", "| variable | meaning |", "| --- | --- |"]
    lines += [f"| `{name}` | {cell(text)} |" for name, text in OTHER_VARIABLES.items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- the REST API


def rest_page(api: dict[str, Any]) -> str:
    lines = [
        "# REST API",
        "",
        f"{api['info']['description']} Generated from the OpenAPI document the server serves at `/openapi.json`",
        "(browsable at `/docs` on a running server); what each role may do, and what the server refuses, is in",
        '[the lab server](../explanation/server.md#rest-api). Every error is `{"detail": "...", "field": ...}`',
        "([ErrorOut](#schema-errorout)). The live events are a WebSocket, `WS /api/events`, which OpenAPI does not",
        "describe: [its messages](../explanation/server.md#live-events).",
        "",
        "Each operation says the key it needs (`x-role` in the schema). This is the schema every server shares",
        "(`btfscan openapi`, the dashboard's `frontend/src/lib/openapi.json`); a running server's own",
        "`/openapi.json` differs in two ways only: a rig's name is one of its configured rigs, and where reading is",
        "open (a server bound to a loopback address, as `make run`, or `--anonymous-read`) every read is marked as",
        "needing no key.",
    ]
    by_tag: dict[str, list[tuple[str, str, dict[str, Any]]]] = {}
    for path, ops in api["paths"].items():
        for method, op in ops.items():
            by_tag.setdefault((op.get("tags") or ["other"])[0], []).append((method, path, op))
    lines += ["", "| operation | summary |", "| --- | --- |"]
    for ops in by_tag.values():
        for method, path, op in ops:
            lines.append(f"| [`{method.upper()} {path}`](#{op['operationId']}) | {op.get('summary', '')} |")
    for tag, ops in by_tag.items():
        lines += ["", f"## {tag}"]
        for method, path, op in ops:
            lines += operation(method, path, op)
    lines += ["", "## Schemas"]
    for name, schema in api["components"]["schemas"].items():
        lines += schema_section(name, schema)
    return "\n".join(lines) + "\n"


def operation(method: str, path: str, op: dict[str, Any]) -> list[str]:
    role = op.get("x-role")
    if role == "viewer":
        key = "a viewer key, or none where reading is open"
    elif role is not None:
        key = f"an {role} key" if role[0] in "aeiou" else f"a {role} key"
    else:
        key = "a key if you have one" if op.get("security") else "no key"
    out = ["", f"### `{method.upper()} {path}` {{ #{op['operationId']} }}", "", f"**{op.get('summary', '')}** ({key})."]
    if op.get("description"):
        out += ["", op["description"].strip()]
    params = op.get("parameters", [])
    if params:
        out += ["", "| parameter | in | type | required | constraints |", "| --- | --- | --- | --- | --- |"]
        for p in params:
            s = p.get("schema", {})
            out.append(
                f"| `{p['name']}` | {p['in']} | {type_of(s)} | {'yes' if p.get('required') else 'no'} "
                f"| {constraints(s)} |"
            )
    body = op.get("requestBody", {}).get("content", {})
    for media, content in body.items():
        out += ["", f"Request body ({media}): {type_of(content.get('schema', {}))}."]
    out += ["", "| status | meaning | body |", "| --- | --- | --- |"]
    for status, response in op.get("responses", {}).items():
        content = response.get("content", {})
        media = next(iter(content), None)
        what = f"{media}: {type_of(content[media].get('schema', {}))}" if media else ""
        out.append(f"| {status} | {cell(response.get('description', ''))} | {what} |")
    return out


def schema_section(name: str, schema: dict[str, Any]) -> list[str]:
    out = ["", f"### {name} {{ #schema-{name.lower()} }}"]
    if schema.get("description"):
        out += ["", schema["description"].strip()]
    if "enum" in schema:
        out += ["", "One of " + ", ".join(f"`{v}`" for v in schema["enum"]) + "."]
    props = schema.get("properties", {})
    if props:
        required = set(schema.get("required", []))
        out += ["", "| field | type | required | constraints | meaning |", "| --- | --- | --- | --- | --- |"]
        for field, s in props.items():
            meaning = cell(s.get("description") or "")
            out.append(
                f"| `{field}` | {type_of(s)} | {'yes' if field in required else 'no'} | {constraints(s)} | {meaning} |"
            )
    return out


def type_of(s: dict[str, Any]) -> str:
    if "$ref" in s:
        name = s["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#schema-{name.lower()})"
    for key in ("anyOf", "oneOf"):
        if key in s:
            return " or ".join(type_of(x) for x in s[key])
    if "enum" in s:
        return "one of " + ", ".join(f"`{v}`" for v in s["enum"])
    if "const" in s:
        return f"`{s['const']}`"
    t = s.get("type")
    if t == "array":
        return f"list of {type_of(s.get('items', {}))}"
    if t == "object" and isinstance(s.get("additionalProperties"), dict):
        return f"object of {type_of(s['additionalProperties'])}"
    if t is None:
        return "any"
    return f"{t} ({s['format']})" if "format" in s else str(t)


def constraints(s: dict[str, Any]) -> str:
    words = {
        "minimum": ">= {}",
        "maximum": "<= {}",
        "exclusiveMinimum": "> {}",
        "exclusiveMaximum": "< {}",
        "minLength": "at least {} characters",
        "maxLength": "at most {} characters",
        "maxItems": "at most {} items",
        "pattern": "matches {}",
        "default": "default `{}`",
    }
    shown = {k: json.dumps(v) if k == "default" else code(v) if k == "pattern" else v for k, v in s.items()}
    parts = [text.format(shown[k]) for k, text in words.items() if k in s]
    return cell(", ".join(parts))


def code(text: str) -> str:
    """`text` as code in a table cell: HTML, since a pipe escaped for the table would show its backslash in a
    Markdown code span."""
    return "<code>" + html.escape(text).replace("|", "&#124;") + "</code>"
