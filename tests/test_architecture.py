"""The shape of the code: layers that import only downward, no private names across modules,
short functions, and the doctests of the core geometry.

The layers, lowest first (a module may import its own layer and the ones below, never above):

    base        mirrorgen/{errors, progress, config, executor, threads, samples, _version}.py
    geometry    mirrorgen/geometry/   pure numpy: reflection, rotations, poses, actions, joints, ...
    scene       mirrorgen/scene/      model_file: kinematic model, symmetry, states, object layouts
    io          mirrorgen/io/         reading datasets, HDF5/zarr writing, atomic outputs, checkpoints
    mirror      mirrorgen/mirror/     roles and rules, scene frames, the twin builder, workers
    commands    mirrorgen/commands/   twin (mirror), merge, inspect, validate, preview
    validators  validators/ (mirrorgen.validators)   everything that imports robosuite
    cli         cli/ (mirrorgen.cli), mirrorgen/__main__.py

and robosuite is imported only in the validators layer (``validate --replay`` and ``record``).
"""
from __future__ import annotations

import ast
import doctest
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: source folder -> the package it is installed as
PACKAGES = {"mirrorgen": "mirrorgen", "cli": "mirrorgen.cli", "validators": "mirrorgen.validators"}
LAYERS = ["base", "geometry", "scene", "io", "mirror", "commands", "validators", "cli"]
MAX_FUNCTION_LINES = 80
#: modules whose docstrings carry runnable examples (run here, as part of the suite)
DOCTEST_MODULES = [
    "mirrorgen.errors",
    "mirrorgen.geometry.rotations", "mirrorgen.geometry.reflection", "mirrorgen.geometry.alignment",
    "mirrorgen.geometry.poses", "mirrorgen.geometry.actions", "mirrorgen.geometry.joints",
    "mirrorgen.geometry.recentre", "mirrorgen.geometry.controller_targets",
    "mirrorgen.mirror.rules", "mirrorgen.io.buffers",
]


def _sources() -> list[tuple[str, Path]]:
    """(dotted module name, path) of every module of the installed package."""
    out = []
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out.append((".".join([package, *parts]), path))
    return out


def layer_of(module: str) -> str | None:
    """The layer of a mirrorgen module (None for anything else)."""
    parts = module.split(".")
    if parts[0] != "mirrorgen":
        return None
    if len(parts) == 1 or parts[1] in ("errors", "progress", "config", "executor", "threads", "samples", "_version", "data"):
        return "base"
    if parts[1] == "__main__":
        return "cli"
    return parts[1] if parts[1] in LAYERS else "unknown"


def _imports(path: Path, module: str):
    """(line, imported module, imported names) for every import in the file, nested ones too."""
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, ()
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            yield node.lineno, base, tuple(a.name for a in node.names)


def _resolved(base: str, names: tuple[str, ...]) -> list[str]:
    """The modules an import reaches: ``from mirrorgen.io import dataset`` reaches mirrorgen.io.dataset."""
    out = [base]
    for n in names:
        candidate = f"{base}.{n}"
        try:
            if importlib.util.find_spec(candidate) is not None:
                out.append(candidate)
        except (ImportError, ValueError):
            pass
    return out


def test_every_module_has_a_layer():
    unknown = [m for m, _ in _sources() if layer_of(m) in (None, "unknown")]
    assert not unknown, f"modules outside the layers (add them to LAYERS and the docstring): {unknown}"


def test_no_upward_import():
    bad = []
    for module, path in _sources():
        mine = LAYERS.index(layer_of(module))
        for line, base, names in _imports(path, module):
            for target in _resolved(base, names):
                theirs = layer_of(target)
                if theirs is not None and theirs != "unknown" and LAYERS.index(theirs) > mine:
                    bad.append(f"{path.relative_to(ROOT)}:{line}: {layer_of(module)} module {module} imports "
                               f"{target} ({theirs}, a layer above)")
    assert not bad, "\n".join(bad)


def test_robosuite_only_in_validators():
    bad = []
    for module, path in _sources():
        if layer_of(module) in ("validators", "cli"):
            continue
        for line, base, _ in _imports(path, module):
            if base.split(".")[0] == "robosuite":
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module} imports {base}")
    assert not bad, "\n".join(bad)


def test_no_private_name_imported_across_modules():
    bad = []
    for module, path in _sources():
        for line, base, names in _imports(path, module):
            if base.split(".")[0] != "mirrorgen" or base == module:
                continue
            private_names = [n for n in names if n.startswith("_") and not n.startswith("__")]
            private_modules = [p for p in base.split(".")[1:] if p.startswith("_") and not p.startswith("__")]
            own_private_module = path.name == "__init__.py" and base.rsplit(".", 1)[0] == module
            if private_names or (private_modules and not own_private_module):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module} imports {base} "
                           f"{', '.join(private_names) or '(a private module)'}")
    assert not bad, "\n".join(bad)


def test_no_private_attribute_of_another_module():
    """``other_module._name`` is a private import in disguise."""
    bad = []
    for module, path in _sources():
        tree = ast.parse(path.read_text(), str(path))
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mirrorgen"):
                for a in node.names:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and isinstance(node.value, ast.Name) and node.value.id in aliases):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {aliases[node.value.id]}.{node.attr}")
    assert not bad, "\n".join(bad)


def test_no_function_is_longer_than_80_lines():
    long = []
    for module, path in _sources():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                n = node.end_lineno - first + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {n} lines")
    assert not long, "split these into named steps:\n" + "\n".join(long)


def test_the_rule_table_is_the_only_table():
    """Every role has its description and its rule in one place, and every default rule names one."""
    from mirrorgen.mirror.roles import DEFAULT_RULES, ROLES

    assert all(r.name == name and r.description and callable(r.rule) for name, r in ROLES.items())
    assert {role for _, role in DEFAULT_RULES} <= set(ROLES)


@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS)
    assert result.failed == 0
    if name.startswith("mirrorgen.geometry"):
        assert result.attempted > 0, f"{name} has no >>> example"
