"""The documentation site: built with --strict (a broken link, anchor or include fails), every CLI command, rig
key, setting, BTFSCAN_* variable and API operation in its reference, every TOML example a valid rig file, every
screenshot one the browser tests take, every benchmark result shown, and the README's tour run against a real
server."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from btfscan.api.settings import Settings
from btfscan.cli import build_parser
from btfscan.client import Client
from btfscan.rig.config import KEYS, parse_config
from btfscan.store.db import upgrade
from tests.api.test_serve import run, served

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.rglob("*.md"))
SCRIPTS = DOCS / "how-to" / "scripts.md"


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    build = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)]
    r = subprocess.run(build, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-4000:]
    assert "WARNING" not in r.stderr, r.stderr
    return out


def html(site: Path, page: str) -> str:
    return (site / page).read_text(encoding="utf-8")


def ids(text: str) -> set[str]:
    return set(re.findall(r'\bid="([^"]+)"', text))


def command_paths(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("btfscan",)) -> Iterator[str]:
    yield " ".join(path)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from command_paths(sub, (*path, name))


def test_the_site_builds_strictly_with_every_page_in_the_navigation(site: Path) -> None:
    for page in PAGES:
        built = site / page.relative_to(DOCS).with_suffix(".html")
        assert built.is_file(), f"{page} was not built"
    assert (site / "reference" / "python.html").stat().st_size > 100_000  # mkdocstrings rendered the modules


def test_every_command_has_its_help_in_the_cli_reference(site: Path) -> None:
    page = html(site, "reference/cli.html")
    anchors = ids(page)
    commands = list(command_paths(build_parser()))
    assert len(commands) > 30
    for command in commands:
        assert command.replace(" ", "-") in anchors, f"{command} is not in the CLI reference"
        assert f"usage: {command}" in page, f"the reference lacks the --help of {command}"


def test_every_rig_key_setting_and_variable_is_in_the_configuration_reference(site: Path) -> None:
    page = html(site, "reference/configuration.html")
    for table, keys in KEYS.items():
        for key in keys:
            assert f"<code>{key}</code>" in page, f"{table}.{key} is not in the configuration reference"
    for name in Settings.model_fields:
        assert f"BTFSCAN_{name.upper()}" in page
    # every BTFSCAN_* variable any code reads, found in the sources themselves
    sources = [*ROOT.glob("backend/**/*.py"), *ROOT.glob("tests/**/*.py"), *ROOT.glob("bench/*.py")]
    sources += [ROOT / "frontend" / "e2e" / "run.mjs", ROOT / "docker-compose.yml"]
    names = {m for f in sources for m in re.findall(r"BTFSCAN_[A-Z][A-Z0-9_]*", f.read_text(encoding="utf-8"))}
    assert "BTFSCAN_DATABASE_URL" in names
    for name in sorted(names):
        assert name in page, f"{name} is read by the code but not in the configuration reference"


def test_every_api_operation_and_schema_is_in_the_rest_reference(site: Path) -> None:
    api = json.loads((ROOT / "frontend/src/lib/openapi.json").read_text(encoding="utf-8"))
    anchors = ids(html(site, "reference/rest-api.html"))
    for ops in api["paths"].values():
        for op in ops.values():
            assert op["operationId"] in anchors
    for name in api["components"]["schemas"]:
        assert f"schema-{name.lower()}" in anchors


def toml_blocks() -> Iterator[tuple[str, str]]:
    for page in [*PAGES, ROOT / "README.md"]:
        for block in re.findall(r"```toml\n(.*?)```", page.read_text(encoding="utf-8"), re.S):
            yield str(page.relative_to(ROOT)), block


def test_patterns_in_the_rest_reference_read_as_they_are(site: Path) -> None:
    import html as markup

    shown = markup.unescape(re.sub(r"<[^>]+>", "", html(site, "reference/rest-api.html")))
    assert "matches ^-?(created_at|material|n|status|id|rig|strategy)$" in shown
    assert "\\|" not in shown


def test_the_rest_reference_says_which_key_each_operation_needs(site: Path) -> None:
    import html as markup

    shown = markup.unescape(re.sub(r"<[^>]+>", "", html(site, "reference/rest-api.html")))
    assert "(a viewer key, or none where reading is open)" in shown
    assert "(an operator key)" in shown
    assert "(an admin key)" in shown
    assert "differs in two ways only" in shown


def test_every_method_of_the_client_is_in_the_python_reference(site: Path) -> None:
    from btfscan.client import Client

    page = html(site, "reference/python.html")
    public = [name for name in vars(Client) if not name.startswith("_")]
    assert {"submit", "download", "events"} <= set(public)
    missing = [name for name in public if f"btfscan.client.Client.{name}" not in ids(page)]
    assert not missing, f"not in the Python reference: {missing}"


@pytest.mark.parametrize(("page", "block"), list(toml_blocks()))
def test_every_toml_example_is_a_valid_rig_file(page: str, block: str) -> None:
    if "[[rig]]" not in block:  # a fragment: one table of a rig
        assert block.lstrip().startswith("[rig.camera]"), f"{page}: a TOML example that is not a rig file"
        block = '[[rig]]\nname = "example"\n[rig.stage]\nkind = "simulated"\n' + block
    assert parse_config(block, page)


def test_every_screenshot_in_the_docs_is_one_the_browser_tests_take() -> None:
    e2e = (ROOT / "frontend" / "e2e" / "run.mjs").read_text(encoding="utf-8")
    taken = set(re.findall(r'docShot\("([\w-]+)"\)', e2e))
    shown = set()
    for page in [*PAGES, ROOT / "README.md"]:
        shown |= set(re.findall(r"img/screens/([\w-]+)\.png", page.read_text(encoding="utf-8")))
    assert shown, "the docs show no screenshot"
    assert shown <= taken, f"pictures no browser test takes: {sorted(shown - taken)}"
    for name in shown:
        assert (DOCS / "img" / "screens" / f"{name}.png").is_file(), f"run make screenshots: {name}.png is missing"


def test_every_benchmark_result_is_shown_and_no_figure_is_pasted() -> None:
    text = "\n".join(p.read_text(encoding="utf-8") for p in PAGES)
    tracked = subprocess.run(["git", "ls-files", "bench/results"], cwd=ROOT, capture_output=True, text=True)
    results = [Path(line) for line in tracked.stdout.split()] if tracked.returncode == 0 else []
    assert results, "bench/results holds no committed result"
    for result in results:  # committed ones: a partial run of one benchmark (--only ...) may leave others
        if result.suffix in (".txt", ".md"):
            assert f'"bench/results/{result.name}"' in text, f"bench/results/{result.name} is in no page"
    # a benchmark's printed lines ("median   12.3 ms") belong in its result file, not in a page
    pasted = [line for line in text.splitlines() if re.search(r"(median|p95|mean)\s+\d+(\.\d+)? ms", line)]
    assert pasted == []


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), re.S)


def shell_block_after(page: Path, marker: str) -> str:
    """The first ```sh block after `marker` in `page`."""
    text = page.read_text(encoding="utf-8")
    found = re.search(r"```sh\n(.*?)```", text[text.index(marker) :], re.S)
    assert found is not None, f"no sh block after {marker!r} in {page.name}"
    return found.group(1)


def test_the_sqlite_backup_runs_as_written(tmp_path: Path) -> None:
    """In a fresh folder (no `backup/` yet) beside a live database and its archive, as a lab would run it."""
    import sqlite3

    upgrade(f"sqlite:///{tmp_path / 'btfscan.db'}")
    with sqlite3.connect(tmp_path / "btfscan.db") as live:
        live.execute("PRAGMA journal_mode=WAL")
        live.execute("CREATE TABLE kept (x)")
        live.execute("INSERT INTO kept VALUES (42)")
        live.commit()  # in the write-ahead log, not yet in the file: the connection stays open
        image = tmp_path / "archive" / "scans" / "000001" / "images" / "0000.exr"
        image.parent.mkdir(parents=True)
        image.write_bytes(b"an image")
        (tmp_path / ".venv").symlink_to(Path(sys.executable).parent.parent)
        block = shell_block_after(DOCS / "how-to" / "archive-backup.md", "**SQLite**")
        r = subprocess.run(["sh", "-e", "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
    with sqlite3.connect(tmp_path / "backup" / "btfscan.db") as copy:
        assert copy.execute("SELECT x FROM kept").fetchall() == [(42,)]
        assert copy.execute("SELECT count(*) FROM alembic_version").fetchone() == (1,)
    assert (tmp_path / "backup" / "archive" / "scans" / "000001" / "images" / "0000.exr").read_bytes() == b"an image"


def test_every_relative_link_in_the_readme_is_inside_the_repository() -> None:
    links = re.findall(r"\]\(([^)#\s]+)", (ROOT / "README.md").read_text(encoding="utf-8"))
    relative = [link for link in links if "://" not in link and not link.startswith("mailto:")]
    assert relative
    outside = [link for link in relative if not (ROOT / link).resolve().is_relative_to(ROOT)]
    missing = [link for link in relative if not (ROOT / link).exists()]
    assert not outside, f"links out of the repository: {outside}"
    assert not missing, f"links to nothing: {missing}"


def test_the_readme_names_what_the_two_commands_need() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    before = " ".join(readme[readme.index("## Before the two commands") : readme.index("## The two commands")].split())
    python = re.search(r'requires-python = ">=(\d+\.\d+)"', (ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert python is not None
    assert f"Python {python.group(1)} or newer" in before
    for needed in ("Node.js 20", "npm", "GNU make", "git", "PostgreSQL", "Chromium"):
        assert needed in before, needed
    conftest = (ROOT / "tests" / "conftest.py").read_text(encoding="utf-8")
    assert "BTFSCAN_TEST_POSTGRES" in before
    assert "BTFSCAN_TEST_POSTGRES" in conftest


def test_make_run_serves_on_the_port_the_readme_says_to_give_it() -> None:
    assert "make run PORT=8080" in (ROOT / "README.md").read_text(encoding="utf-8")
    r = subprocess.run(["make", "-n", "run", "PORT=8080"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    serve = [line for line in r.stdout.splitlines() if "btfscan serve" in line]
    assert serve == [".venv/bin/btfscan serve --host 127.0.0.1 --port 8080"]


@pytest.mark.timeout(900)
def test_the_readme_tour_and_the_tutorial_work_against_a_real_server(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'tour.db'}"
    upgrade(db)
    assert run("keys", "--url", db, "ensure", "--file", str(tmp_path / ".btfscan" / "admin-key")).returncode == 0
    config = tmp_path / "rigs.toml"
    config.write_text(
        '[[rig]]\nname = "sim"\nexposures_ms = [0.25, 1, 4]\n[rig.stage]\nkind = "simulated"\ntime_scale = 0\n'
        '[rig.camera]\nkind = "virtual"\nmaterial = "green-resin"\nsize = 32\n',
        encoding="utf-8",
    )
    with served(db, tmp_path, config, log_level="warning") as server:
        snippets = [*python_blocks(ROOT / "README.md"), *python_blocks(DOCS / "tutorial" / "first-scan.md")]
        assert len(snippets) == 2
        for i, snippet in enumerate(snippets):
            script = tmp_path / f"tour{i}.py"
            script.write_text(snippet.replace("http://127.0.0.1:8000", server.url), encoding="utf-8")
            r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
            assert r.returncode == 0, r.stderr
            assert "sample 30 of 30" in r.stdout
        assert len(list((tmp_path / "scans").glob("*/manifest.json"))) == 2  # both downloaded
        # the shell's blocks as written, from the folder make run serves from (.venv/bin/btfscan, .btfscan/)
        (tmp_path / ".venv").symlink_to(Path(sys.executable).parent.parent)
        env = {**os.environ, "BTFSCAN_SERVER": server.url}
        for page, marker in [(ROOT / "README.md", "**3. The same from a shell**"), (SCRIPTS, "## From a shell")]:
            block = shell_block_after(page, marker).replace("http://127.0.0.1:8000", server.url)
            r = subprocess.run(["bash", "-e", "-c", block], cwd=tmp_path, capture_output=True, text=True, env=env)
            assert r.returncode == 0, f"{page.name}: {r.stderr}"
        assert len(list((tmp_path / "scans").glob("*/manifest.json"))) == 4
        with Client(server.url, (tmp_path / ".btfscan" / "admin-key").read_text().strip()) as c:
            copies = c.scans(tag="copy")["items"]
        assert [(s["samples"], s["plan"]["kind"]) for s in copies] == [(60, "hemisphere")]  # the copy of the 60
    assert "Traceback" not in server.log


def test_no_command_in_the_docs_carries_a_bare_number_for_a_job_scan_or_key() -> None:
    """A number a command printed is carried in a variable, one the reader picks is in capitals (docs/index.md)."""
    bare = re.compile(
        r"btfscan (wait|download|keys revoke) +\d|--job +\d|/api/(scans|jobs|keys)/\d|scan0\d{5}(?!\w*\))"
    )
    found = []
    for page in [ROOT / "README.md", *PAGES]:
        for block in re.findall(r"```(?:sh|bash)\n(.*?)```", page.read_text(encoding="utf-8"), re.S):
            for line in block.splitlines():
                command = line.split(" # ")[0]  # what the line runs, not its comment
                if bare.search(command):
                    found.append(f"{page.relative_to(ROOT)}: {line.strip()}")
    assert found == []


def test_the_glossary_defines_every_word_the_pages_lean_on() -> None:
    text = (DOCS / "reference" / "glossary.md").read_text(encoding="utf-8")
    defined = {m.lower() for m in re.findall(r"^\*\*(.+?)\*\*", text, re.M)}
    words = ["in-plane path", "t", "light offset", "cylinder", "ubo81", "bonn layout", "ssim", "flip", "dense scan"]
    assert [w for w in [*words, "reconstruction"] if w not in defined] == []
    for term in re.findall(r"^\*\*.+?\*\*\n:   (.+)", text, re.M):
        assert len(term) > 40, term  # a definition, not a stub


def test_the_troubleshooting_and_security_pages_cover_what_a_lab_meets() -> None:
    trouble = (DOCS / "how-to" / "troubleshooting.md").read_text(encoding="utf-8").lower()
    headings = re.findall(r"^## (.+)$", trouble, re.M)
    for case in ["unplugged", "port is busy", "reset and home", "failed or is damaged", "key is lost", "restore"]:
        assert any(case in h for h in headings), f"no section on {case!r} in {headings}"
    security = (DOCS / "how-to" / "security.md").read_text(encoding="utf-8")
    for topic in ["## TLS through a reverse proxy", "## Where keys travel", "## What anonymous reading exposes"]:
        assert topic in security
    assert "X-Forwarded-Proto" in security
    assert "FORWARDED_ALLOW_IPS" in security
    changelog = (DOCS / "changelog.md").read_text(encoding="utf-8")
    assert changelog.startswith("# Changelog\n")
    assert "## Unreleased" in changelog
