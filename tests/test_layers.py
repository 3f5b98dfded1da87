"""The layer rule, read from the source: every import points down, never up or across.

From the bottom: base (errors, net helpers); schemas (the bus contract); the runtime (the actor
runtime, its health and the actor registry); the recorder (the MCAP format of bus messages and
the recorder actor, which a planner may replay answers from); the actors and the sim, neither of
which imports the other; the live view and the training tools; and the app (the CLI, the
supervisor, the deployment, the report). A group may import itself."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

LAYERS: tuple[dict[str, tuple[str, ...]], ...] = (
    {"base": ("llmdrone.base",)},
    {"schemas": ("llmdrone.schemas",)},
    {"runtime": ("llmdrone.actors.runtime", "llmdrone.actors.health", "llmdrone.actors.registry")},
    {"recorder": ("llmdrone.recorder",)},
    {"actors": ("llmdrone.actors",), "sim": ("llmdrone.sim",)},
    {"view": ("llmdrone.view",), "training": ("llmdrone.training",)},
    {"app": ("llmdrone",)},
)
"""Each layer's groups, from the bottom, and the packages and modules of each."""


def home(module: str) -> tuple[int, str]:
    """The layer and group of a module: its longest matching package or module."""
    best, longest = (-1, ""), ""
    for rank, groups in enumerate(LAYERS):
        for group, names in groups.items():
            for name in names:
                if (module == name or module.startswith(name + ".")) and len(name) > len(longest):
                    best, longest = (rank, group), name
    assert best[0] >= 0, f"{module} is in no layer"
    return best


def source_modules() -> dict[str, Path]:
    """Every module of the package, by its import name, from pyproject's package-dir."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    modules: dict[str, Path] = {}
    for package, folder in setuptools["package-dir"].items():
        for path in (ROOT / folder).glob("*.py"):
            name = package if path.stem == "__init__" else f"{package}.{path.stem}"
            modules[name] = path
    return modules


def imports(path: Path) -> list[tuple[int, str]]:
    """The llmdrone modules a file imports, anywhere in it (a function's import counts too)."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.extend((node.lineno, f"{node.module}.{alias.name}") for alias in node.names)
        elif isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
    return [(line, name) for line, name in found if name.startswith("llmdrone")]


def resolve(name: str, modules: dict[str, Path]) -> str:
    """`from a.b import c` names a module a.b.c or a name c in a.b: the module it loads."""
    return name if name in modules else name.rsplit(".", 1)[0]


def test_every_import_points_down_the_layers():
    modules = source_modules()
    wrong = []
    for module, path in sorted(modules.items()):
        rank, group = home(module)
        for line, name in imports(path):
            target_rank, target_group = home(resolve(name, modules))
            if target_rank > rank or (target_rank == rank and target_group != group):
                wrong.append(f"{path.relative_to(ROOT)}:{line} ({group}) imports {name} ({target_group})")
    assert not wrong, "imports against the layer rule:\n" + "\n".join(wrong)


def test_the_rule_sees_an_import_that_points_up(tmp_path):
    module = tmp_path / "keys.py"
    module.write_text("def f():\n    from llmdrone.actors.registry import NAMES\n")
    ((line, name),) = imports(module)
    assert (line, home(name)) == (2, (2, "runtime"))
    assert home("llmdrone.schemas.keys") == (1, "schemas")
    assert home("llmdrone.actors.vision.state") == (4, "actors")
    assert home("llmdrone.cli") == (6, "app")
