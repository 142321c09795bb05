"""The house as built: no import cycle between flankcam's modules, no private name imported
from another module, and the stages' layering (import-linter's contract in pyproject.toml,
also run by the README's test command)."""

import ast
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "flankcam"


def module_name(path):
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_names(path):
    """(module imported from, name) of every `from … import name` of a source file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    here = module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                yield source, alias.name


def test_no_private_name_is_imported_across_modules():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for source, name in imported_names(path):
            if (source.startswith("flankcam") and name.startswith("_")
                    and not (name.startswith("__") and name.endswith("__"))):
                found.append(f"{module_name(path)} imports {source}.{name}")
    assert not found, "\n".join(found)


def test_no_import_cycle_between_modules():
    graph = grimp.build_graph("flankcam")
    cycles = []
    for module in sorted(graph.modules):
        for other in graph.find_modules_directly_imported_by(module):
            if graph.chain_exists(importer=other, imported=module):
                cycles.append(f"{module} -> {other} -> … -> {module}")
    assert not cycles, "\n".join(cycles)


def test_a_planted_cycle_is_found(tmp_path, monkeypatch):
    """The cycle check itself: two modules that import each other are caught."""
    pkg = tmp_path / "loop"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from loop import b\n")
    (pkg / "b.py").write_text("from loop import a\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    graph = grimp.build_graph("loop")
    assert graph.chain_exists(importer="loop.a", imported="loop.b")
    assert graph.chain_exists(importer="loop.b", imported="loop.a")


def test_the_layering_contract_holds():
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.fail(f"{exe} missing: pip install -e '.[test]' installs import-linter")
    proc = subprocess.run([str(exe)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "1 kept, 0 broken" in proc.stdout
