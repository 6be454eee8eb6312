"""The dependency direction of ARCHITECTURE.md, read from the source: every import of every module (function-
local ones included) goes down the layers, no package imports itself back through another, and the installed
import names are gvhc.* only, so an install beside PyPI's `safety`, `replay`, ... leaves both importable."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests.conftest import ROOT

# folder -> import name; the order is the layering: a package may import only packages listed before it
LAYERS: dict[str, tuple[str, frozenset[str]]] = {
    "gvhc_runtime": ("runtime", frozenset()),
    "robot": ("robot", frozenset({"runtime"})),
    "controllers": ("controllers", frozenset({"runtime", "robot"})),
    "safety": ("safety", frozenset({"runtime", "robot"})),
    "bridges": ("bridges", frozenset({"runtime", "robot", "controllers"})),
    "replay": ("replay", frozenset({"runtime", "robot", "bridges"})),
    "deploy": ("deploy", frozenset({"runtime", "robot", "controllers", "safety", "bridges", "replay"})),
    "robustness": ("robustness", frozenset({"runtime", "robot", "controllers", "safety", "bridges", "deploy"})),
    "probe": ("probe", frozenset({"runtime", "robot", "controllers", "safety", "bridges", "deploy"})),
    "offline": ("offline", frozenset({"runtime", "robot", "controllers", "safety", "bridges", "replay", "deploy"})),
    "app": ("app", frozenset({"runtime", "robot", "controllers", "safety", "bridges", "replay", "deploy",
                              "robustness", "probe", "offline"})),
}
BARE = {folder for folder in LAYERS} | {name for name, _ in LAYERS.values()}


def _modules(folder: str) -> list[Path]:
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import statement in the file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def _package_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name, _ in LAYERS.values()}
    for folder, (name, _) in LAYERS.items():
        for path in _modules(folder):
            for _, mod in _imports(path):
                parts = mod.split(".")
                if parts[0] == "gvhc" and len(parts) > 1 and parts[1] != name:
                    graph[name].add(parts[1])
    return graph


def test_every_import_goes_down_the_layers():
    bad = []
    for folder, (name, allowed) in LAYERS.items():
        for path in _modules(folder):
            for line, mod in _imports(path):
                parts = mod.split(".")
                if parts[0] == "gvhc" and len(parts) > 1 and parts[1] != name and parts[1] not in allowed:
                    bad.append(f"{path.relative_to(ROOT)}:{line}: gvhc.{name} imports {mod}")
    assert not bad, "imports against ARCHITECTURE.md's direction:\n" + "\n".join(bad)


def test_no_package_level_cycle():
    graph = _package_graph()
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                pytest.fail("package cycle: " + " -> ".join(path[path.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])


def test_no_module_level_cycle():
    """No two modules import each other, directly or round a loop, function-local imports included (the
    registration and the depth bend once did: the similarity maths now has a module of its own)."""
    mods: dict[str, Path] = {}
    for folder, (name, _) in LAYERS.items():
        for path in _modules(folder):
            parts = [p for p in path.relative_to(ROOT / folder).with_suffix("").parts if p != "__init__"]
            mods[".".join(["gvhc", name, *parts])] = path
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]  # a module by name too
            graph[m] |= {n for n in names if n in mods and n != m}
    done: set[str] = set()

    def visit(node: str, stack: list[str]) -> None:
        for nxt in sorted(graph[node]):
            if nxt in stack:
                pytest.fail("module cycle: " + " -> ".join(stack[stack.index(nxt):] + [nxt]))
            if nxt not in done:
                visit(nxt, stack + [nxt])
        done.add(node)

    for node in sorted(graph):
        if node not in done:
            visit(node, [node])


def test_the_core_imports_nothing_of_the_project_but_itself():
    assert _package_graph()["runtime"] == set()


def test_nothing_imports_a_bare_folder_name():
    """`import safety` would be PyPI's scanner once gvhc is installed beside it: only gvhc.* names."""
    bad = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in (".venv", ".venv-mjlab", "out", ".git") or "__pycache__" in rel.parts:
            continue
        for line, mod in _imports(path):
            if mod.split(".")[0] in BARE:
                bad.append(f"{rel}:{line}: import {mod}")
    assert not bad, "\n".join(bad)


def test_the_installed_packages_are_the_folders():
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    want = set()
    for folder, (name, _) in LAYERS.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            sub = init.parent.relative_to(ROOT / folder).parts
            want.add(".".join(("gvhc", name) + sub))
    assert set(tool["packages"]) == want
    assert tool["package-dir"] == {f"gvhc.{name}": folder for folder, (name, _) in LAYERS.items()}
    assert not (ROOT / "gvhc").exists()  # a folder of that name would shadow the installed mapping


def test_pypi_safety_installed_beside_gvhc_leaves_both_importable(tmp_path):
    """The real distribution from the package registry, on the path of a process started outside the
    repository (as a user's would be): `import safety` is the scanner, `gvhc.safety` the runtime's rules,
    and the `gvhc` command still starts."""
    target = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--disable-pip-version-check",
                          "--target", str(target), "safety==3.8.1"], capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    probe = ("import safety, gvhc.safety.layer, gvhc.runtime.loop\n"
             "print(safety.__file__); print(gvhc.safety.layer.__file__)\n")
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    theirs, ours = out.stdout.split()
    assert Path(theirs).is_relative_to(target) and Path(ours).is_relative_to(ROOT)
    cli = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "--help"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0 and "run" in cli.stdout, cli.stderr
