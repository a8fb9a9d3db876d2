"""The package's layers: no module imports (at its top or inside a function) a module of a
higher layer.  The layer map is the one docs/architecture.md ("Layers") describes; every
module of the package must be in it, so a new package or top-level module has to be placed
before the test passes."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import egagrasp

ROOT = Path(egagrasp.__file__).parent

#: low to high; a module may import its own layer and the layers below it
LAYERS: list[tuple[str, ...]] = [
    ("egagrasp", "egagrasp.errors", "egagrasp.fileio"),  # the package root: its version only
    ("egagrasp.grasp", "egagrasp.preprocessing", "egagrasp.machine"),
    ("egagrasp.camera", "egagrasp.models"),
    ("egagrasp.topdown", "egagrasp.table_plane"),
    ("egagrasp.data",),
    ("egagrasp.viz",),
    ("egagrasp.engine",),
    ("egagrasp.plan", "egagrasp.label"),
    ("egagrasp.sim",),
    ("egagrasp.hardware",),
    ("egagrasp.pipeline",),
    ("egagrasp.bench",),
    ("egagrasp.cli", "egagrasp.__main__"),
]

#: (importer, imported): the one upward import, and why it is allowed
EXCEPTIONS = {
    # measures the CLI's start-up: it lists the subcommands from the CLI's own parser
    ("egagrasp.bench.startup", "egagrasp.cli.main"),
}


def layer_of(module: str) -> int:
    """The layer of a dotted module name: its longest prefix in :data:`LAYERS`."""
    best, rank = -1, None
    for i, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and len(name) > best:
                best, rank = len(name), i
    if rank is None:
        raise KeyError(module)
    return rank


def _module_name(path: Path, root: Path = ROOT) -> tuple[str, str]:
    """(dotted name, package that relative imports start from)."""
    parts = ["egagrasp", *path.relative_to(root).with_suffix("").parts]
    if parts[-1] == "__init__":
        parts.pop()
        return ".".join(parts), ".".join(parts)
    return ".".join(parts), ".".join(parts[:-1])


def _exists(dotted: str, root: Path = ROOT) -> bool:
    rel = Path(*dotted.split(".")[1:])
    return (root / rel).with_suffix(".py").is_file() or (root / rel / "__init__.py").is_file()


def imports_of(path: Path, root: Path = ROOT) -> list[tuple[str, int]]:
    """(imported egagrasp module, line) of every import in the file, functions included."""
    _, package = _module_name(path, root)
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0]
                    == "egagrasp"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "egagrasp":
                continue
            # ``from egagrasp import models``: the submodule; ``… import __version__``: the
            # package itself
            subs = [f"{target}.{a.name}" for a in node.names
                    if _exists(f"{target}.{a.name}", root)]
            out += [(s, node.lineno) for s in subs] or [(target, node.lineno)]
    return out


def modules() -> list[Path]:
    return sorted(ROOT.rglob("*.py"))


def upward_imports() -> list[str]:
    bad = []
    for path in modules():
        name, _ = _module_name(path)
        for target, line in imports_of(path):
            if (name, target) in EXCEPTIONS:
                continue
            if layer_of(target) > layer_of(name):
                bad.append(f"{name}:{line} imports {target} (layer {layer_of(target)} > "
                           f"{layer_of(name)})")
    return bad


def test_every_module_has_a_layer():
    missing = []
    for path in modules():
        try:
            layer_of(_module_name(path)[0])
        except KeyError:
            missing.append(_module_name(path)[0])
    assert not missing, f"place these modules in LAYERS (and docs/architecture.md): {missing}"


def test_no_module_imports_a_higher_layer():
    bad = upward_imports()
    assert not bad, "\n".join(bad)


def test_exceptions_are_still_needed():
    """An exception whose import is gone is removed from the list (it would hide a new one)."""
    seen = {(_module_name(p)[0], t) for p in modules() for t, _ in imports_of(p)}
    assert EXCEPTIONS <= seen, EXCEPTIONS - seen


def test_the_check_sees_an_upward_import(tmp_path):
    """The parser finds function-level, relative and ``from egagrasp import x`` imports."""
    pkg = tmp_path / "egagrasp"
    (pkg / "grasp").mkdir(parents=True)
    (pkg / "cli").mkdir()
    for f in ("__init__.py", "grasp/__init__.py", "cli/__init__.py", "cli/main.py", "viz.py"):
        (pkg / f).write_text("")
    (pkg / "grasp" / "geometry.py").write_text(
        "def f():\n    from ..cli import main\n    from egagrasp import viz, __version__\n")
    found = imports_of(pkg / "grasp" / "geometry.py", pkg)
    assert [t for t, _ in found] == ["egagrasp.cli.main", "egagrasp.viz"]
    assert layer_of("egagrasp.cli.main") > layer_of("egagrasp.grasp.geometry")
    with pytest.raises(KeyError):
        layer_of("egagrasp_other.thing")


def test_the_architecture_doc_names_every_module():
    doc = (ROOT.parents[1] / "docs" / "architecture.md")
    if not doc.is_file():
        pytest.skip("docs/ is not next to the package (an installed copy)")
    text = doc.read_text(encoding="utf-8")
    section = text[text.index("## Layers"):]
    section = section[:section.find("\n## ", 1)] if "\n## " in section[1:] else section
    tokens = set()
    for tok in re.findall(r"`([^`]+)`", section):
        tokens |= {t.strip() for t in re.split(r"[ ,()]+", tok) if t.strip()}
    parts = {p for t in tokens for p in t.split(".")}
    missing = []
    for path in modules():
        name = _module_name(path)[0].split(".")
        if name[-1] in parts or any(".".join(name[i:-1]) + ".*" in tokens
                                    for i in range(1, len(name) - 1)):
            continue
        missing.append(".".join(name))
    assert not missing, f"docs/architecture.md's Layers section does not name {missing}"
