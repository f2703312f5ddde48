"""Every import of the package points down its layers (docs/development.md draws them): data types at the
bottom, the sampler and the rig in the middle, the server's services, its API and the command line on top.
A lower room needs something of a higher one only as a callable or Protocol handed down (a plan's `Reach`)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import btfscan

PACKAGE = Path(btfscan.__file__).parent

# bottom first; rooms of one layer do not import each other
LAYERS: list[set[str]] = [
    {"geometry", "imaging"},
    {"exr", "hemisphere", "materials", "plots"},
    {"plans", "dataset"},
    {"reconstruction"},
    {"sampling", "simulation", "ubo"},
    {"evaluation", "rig"},
    {"store"},
    {"service"},
    {"api", "client"},
    {"cli"},
]
LAYER = {room: i for i, rooms in enumerate(LAYERS) for room in rooms}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """Every btfscan module `path` imports, at its top or inside a function."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*up, base] if base else up)
            found.add(base)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m == "btfscan" or m.startswith("btfscan.")}


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def upward(edges: dict[str, set[str]]) -> list[str]:
    """The imports that do not point down: into a higher layer, or sideways between rooms of one layer."""
    wrong = []
    for source, targets in sorted(edges.items()):
        for target in sorted(targets):
            a, b = room(source), room(target)
            if a == b or b == "":
                continue
            if LAYER[b] >= LAYER[a]:
                wrong.append(f"{source} imports {target} ({a}: layer {LAYER[a]}, {b}: layer {LAYER[b]})")
    return wrong


def package_edges() -> dict[str, set[str]]:
    return {module_name(p): imports(p) for p in PACKAGE.rglob("*.py")}


def test_every_room_of_the_package_has_a_layer() -> None:
    rooms = {room(m) for m in package_edges()} - {""}
    assert sorted(rooms - set(LAYER)) == []  # a new room: give it its layer
    assert sorted(set(LAYER) - rooms) == []


def test_every_import_points_down() -> None:
    edges = package_edges()
    assert len(edges) > 80  # the package was read, not skipped
    assert sum(len(t) for t in edges.values()) > 300
    assert upward(edges) == []


def test_an_import_that_reaches_up_or_sideways_is_named() -> None:
    edges = {
        "btfscan.rig.camera": {"btfscan.dataset", "btfscan.evaluation.experiment", "btfscan.rig.stage"},
        "btfscan.hemisphere": {"btfscan.geometry", "btfscan.rig.kinematics"},
        "btfscan.evaluation.sphere": {"btfscan.rig.kinematics"},
    }
    assert upward(edges) == [
        "btfscan.evaluation.sphere imports btfscan.rig.kinematics (evaluation: layer 5, rig: layer 5)",
        "btfscan.hemisphere imports btfscan.rig.kinematics (hemisphere: layer 1, rig: layer 5)",
        "btfscan.rig.camera imports btfscan.evaluation.experiment (rig: layer 5, evaluation: layer 5)",
    ]


def test_relative_and_function_level_imports_are_read() -> None:
    found = imports(PACKAGE / "cli" / "server.py")
    assert "btfscan.api.app" in found  # imported inside cmd_serve, so that `btfscan --help` stays fast
    assert "btfscan.cli.db" in found


DEVELOPMENT = PACKAGE.parents[1] / "docs" / "development.md"


def layout_section() -> str:
    text = DEVELOPMENT.read_text(encoding="utf-8")
    return text[text.index("## Layout") :]


def test_the_development_page_draws_these_layers() -> None:
    drawn: dict[int, set[str]] = {}
    for match in re.finditer(r"^\| (\d+) \| ([^|]+) \|", layout_section(), re.M):
        rooms = re.findall(r"`([a-z_]+)(?:/|\.py)`", match.group(2))
        drawn[int(match.group(1))] = set(rooms)
    assert drawn == dict(enumerate(LAYERS))


def test_the_development_page_names_every_module() -> None:
    section = layout_section()
    modules = sorted(p.stem for p in PACKAGE.rglob("*.py") if p.stem not in ("__init__", "__main__"))
    assert len(modules) > 80
    missing = [m for m in modules if not re.search(rf"(?<![\w.]){m}(?![\w])", section)]
    assert missing == []


def test_a_kept_benchmark_result_is_checked_against_every_room_a_score_is_made_in() -> None:
    from btfscan.evaluation.benchmark import SCORING_ROOMS

    below = {room for rooms in LAYERS[: LAYER["evaluation"]] for room in rooms}
    assert below | {"evaluation", "__init__"} == SCORING_ROOMS  # a new room below: add it, or a change there is missed
