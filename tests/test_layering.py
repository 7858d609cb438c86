"""The layers import downwards only, and every package is installed under `exampc`.

core (exampc/) <- config (the service's settings) <- store <- workers <- backend;
core <- dashboard (an API client); everything <- cli. An import anywhere in a module (also
inside a function) counts.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("config", "store", "workers", "backend", "dashboard", "migrations", "cli")
# What each layer may import besides the core and itself.
ALLOWED = {
    "core": set(),
    "config": set(),
    "store": {"migrations", "config"},
    "migrations": {"store"},  # the revisions' env reads the store's metadata
    "workers": {"store", "config"},
    "backend": {"store", "workers", "config"},
    "dashboard": set(),  # the REST API is its only way to the data
    "cli": set(LAYERS),
}


def layer_of_import(name: str) -> str | None:
    """The layer an absolute module name belongs to (None: not ExAMPC's)."""
    parts = name.split(".")
    if parts[0] in LAYERS:  # the old top-level names: never importable, never allowed
        return parts[0] + " (top level)"
    if parts[0] != "exampc":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else "core"


def imported_names(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            if node.module == "exampc":  # from exampc import store
                names.update(f"exampc.{a.name}" for a in node.names)
    return names


def modules(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


@pytest.mark.parametrize("layer", ["core", *LAYERS])
def test_a_layer_imports_only_the_layers_below_it(layer):
    folder = "exampc" if layer == "core" else layer
    wrong = {}
    for path in modules(folder):
        for name in imported_names(path):
            target = layer_of_import(name)
            if target not in (None, "core", layer) and target not in ALLOWED[layer]:
                wrong.setdefault(str(path.relative_to(ROOT)), []).append(name)
    assert not wrong, f"{layer} imports from layers above it or by old names: {wrong}"


def test_the_core_folder_knows_no_layer_at_all():
    # The strict form for the science core: not even a string like "exampc.store".
    for path in modules("exampc"):
        text = path.read_text(encoding="utf-8")
        for layer in LAYERS:
            assert f"exampc.{layer}" not in text, f"{path} names exampc.{layer}"


def test_every_package_folder_is_installed_under_the_exampc_namespace():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {"exampc": "exampc", **{f"exampc.{k}": k for k in LAYERS}}
    assert config["package-dir"] == {f"exampc.{k}": k for k in LAYERS}
    expected = set()
    for package, folder in folders.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder).parts
            expected.add(".".join((package, *rel)))
    assert set(config["packages"]) == expected
