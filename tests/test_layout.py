"""The layout draws the architecture (issue 20; ``docs/architecture.md``), checked with ``ast``:

* size: no function or method over :data:`MAX_FUNCTION` lines and no module over
  :data:`MAX_MODULE` lines in ``clfusion/``, ``strategies/``, ``plugins/``, ``benchmarks/``.
  A function's lines run from its ``def`` line to its last line: decorators are *excluded*, the
  docstring and any nested function are included. A module's lines are its physical lines;
* layers: a module of ``clfusion/<layer>/`` imports its own layer's package and lower ranks
  only (:data:`RANKS`); imports inside functions (the lazy ones) and under ``TYPE_CHECKING``
  count too. ``clfusion/__init__.py`` and ``clfusion/__main__.py`` are exempt;
* plugins: ``clfusion/core/`` imports no plugin package and names no built-in strategy,
  modality, benchmark, report or logger in a string (docstrings aside).

:data:`PENDING` lists what is over the limits now in files being rewritten; an entry's size is
a ceiling (it may shrink, not grow), and an entry that is no longer over the limit must be
removed, so the list only gets shorter.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the folders whose sizes are checked
SIZED = ("clfusion", "strategies", "plugins", "benchmarks")
MAX_FUNCTION = 60
MAX_MODULE = 600

#: a layer may import its own package and any of lower rank
RANKS = {
    "core": 0,
    "experiment": 1,
    "model": 2,
    "tune": 2,
    "report": 2,
    "interop": 2,
    "ros": 3,
    "cli": 4,
}
#: above every layer: the package root re-exports from them (``clfusion.Model``)
EXEMPT = {"clfusion/__init__.py", "clfusion/__main__.py"}
#: what a layer may take from the package root: its version, which imports nothing
ROOT_NAMES = {"__version__"}
#: the installed names of the built-in plugin folders
PLUGIN_PACKAGES = (
    "clfusion_strategies",
    "clfusion_modalities",
    "clfusion_benchmarks",
    "clfusion_reports",
    "clfusion_loggers",
    "clfusion_metrics",
)
#: plugin names that are also plain words ("has 0 features per sample"): in the core's strings
#: only a string that *is* the name counts, not one that uses the word
WORDS = {"vision", "audio", "features", "tactile", "folder", "csv", "noise", "radar", "joint"}

#: over the limits now, in files other developers are rewriting (issue 20): "file" -> module
#: lines, "file:function" -> function lines. Remove an entry once its file or function fits.
PENDING: dict[str, int] = {}


def _files(*folders: str) -> list[Path]:
    return sorted(p for folder in folders for p in (ROOT / folder).rglob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _functions(tree: ast.AST, prefix: str = ""):
    """``(qualified name, def line, lines)`` of every function and method, nested ones too."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            name = f"{prefix}{node.name}"
            yield name, node.lineno, node.end_lineno - node.lineno + 1
            yield from _functions(node, f"{name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def sizes() -> dict[str, int]:
    """Every module and function over its limit: ``file`` or ``file:function`` -> lines."""
    over: dict[str, int] = {}
    for path in _files(*SIZED):
        text = path.read_text(encoding="utf-8")
        rel = _rel(path)
        lines = len(text.splitlines())
        if lines > MAX_MODULE:
            over[rel] = lines
        for name, _, length in _functions(ast.parse(text, filename=rel)):
            if length > MAX_FUNCTION:
                key = f"{rel}:{name}"
                over[key] = max(length, over.get(key, 0))
    return over


def test_no_new_long_module_or_function():
    over = sizes()
    new = {key: n for key, n in over.items() if key not in PENDING}
    grown = {key: (PENDING[key], n) for key, n in over.items() if n > PENDING.get(key, n)}
    listed = "; ".join(f"{key} {n}" for key, n in sorted(new.items()))
    assert not new, f"over {MAX_MODULE} lines (module) or {MAX_FUNCTION} (function): {listed}"
    assert not grown, "a PENDING entry grew: " + "; ".join(
        f"{key} {was} -> {now}" for key, (was, now) in sorted(grown.items())
    )


def test_pending_entries_are_still_over():
    over = sizes()
    fixed = sorted(key for key in PENDING if key not in over)
    assert not fixed, f"fits now, remove from PENDING in tests/test_layout.py: {fixed}"


def _imports(path: Path, tree: ast.AST):
    """``(line, module)`` of every import in the file, at any depth, relative ones resolved;
    ``from pkg import name`` yields ``pkg.name`` (a submodule or a name of ``pkg``)."""
    package = list(path.relative_to(ROOT).with_suffix("").parts[:-1])
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package[: len(package) - (node.level - 1)]
                base = ".".join([*up, *([base] if base else [])])
            for alias in node.names:
                yield node.lineno, f"{base}.{alias.name}"


def _layer(module: str) -> str | None:
    """The layer a ``clfusion.*`` import reaches; ``""`` for the package root's own names."""
    parts = module.split(".")
    if parts[0] != "clfusion":
        return None
    if len(parts) == 1 or parts[1] not in RANKS:
        return "" if len(parts) == 2 and parts[1] in ROOT_NAMES else "<root>"
    return parts[1]


def layer_violations() -> list[str]:
    bad = []
    for path in _files("clfusion"):
        rel = _rel(path)
        if rel in EXEMPT:
            continue
        parts = rel.split("/")
        own = parts[1] if len(parts) > 2 else None
        if own not in RANKS:
            bad.append(f"{rel}: not in a layer ({', '.join(RANKS)})")
            continue
        for line, module in _imports(path, ast.parse(path.read_text(encoding="utf-8"))):
            target = _layer(module)
            if target is None or target == "":
                continue
            if target == "<root>":
                bad.append(f"{rel}:{line}: imports {module} from the package root")
            elif RANKS[target] > RANKS[own] or (RANKS[target] == RANKS[own] and target != own):
                bad.append(f"{rel}:{line}: {own} (rank {RANKS[own]}) imports {module}")
    return bad


def test_imports_point_down():
    bad = layer_violations()
    assert not bad, "imports that point up or sideways: " + "; ".join(bad)


def test_layer_check_catches_upward_and_lazy_imports():
    # the checker itself: a lazy upward import and a relative sideways one are both found
    core = ROOT / "clfusion" / "core"
    lazy = "def f():\n    from clfusion.model.model import Model\n"
    tree = ast.parse(lazy + "from ..tune import study\n")
    found = {m for _, m in _imports(core / "x.py", tree)}
    assert found == {"clfusion.model.model.Model", "clfusion.tune.study"}
    assert {_layer(m) for m in found} == {"model", "tune"}
    assert _layer("clfusion.__version__") == "" and _layer("clfusion.Model") == "<root>"
    long = "def g():\n" + "    x = 1\n" * MAX_FUNCTION
    assert [n for _, _, n in _functions(ast.parse(long))] == [MAX_FUNCTION + 1]


def builtin_plugin_names() -> set[str]:
    """The entry-point names of the built-in plugins, read from ``pyproject.toml``."""
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    names = set()
    for section in re.finditer(r'^\[project\.entry-points\."clfusion\.\w+"\]\n(.*?)(?=^\[|\Z)',
                               text, re.M | re.S):  # fmt: skip
        for m in re.finditer(r'^([\w-]+)\s*=\s*"(\w+)', section[1], re.M):
            if m[2] in PLUGIN_PACKAGES:
                names.add(m[1])
    return names


def _strings(tree: ast.AST):
    """``(line, text)`` of every string constant that is not a docstring."""
    docs = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            first = body[0] if body else None
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                docs.add(id(first.value))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.lineno, node.value


def test_core_names_no_plugin():
    names = builtin_plugin_names()
    assert {"exfecam", "tactile", "av-digits", "tensorboard", "radar"} <= names
    distinctive = [n for n in names if n not in WORDS]
    word = re.compile(r"(?<![\w-])(" + "|".join(map(re.escape, distinctive)) + r")(?![\w-])")
    bad = []
    for path in _files("clfusion/core"):
        rel = _rel(path)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for line, module in _imports(path, tree):
            if module.split(".")[0] in PLUGIN_PACKAGES:
                bad.append(f"{rel}:{line}: imports {module}")
        for line, text in _strings(tree):
            if text.strip().lower() in names or word.search(text):
                bad.append(f"{rel}:{line}: names a plugin in {text[:60]!r}")
            elif text.startswith(PLUGIN_PACKAGES):
                bad.append(f"{rel}:{line}: names a plugin package in {text[:60]!r}")
    assert not bad, "the core depends on a plugin: " + "; ".join(bad)


def test_torchvision_is_not_required_and_not_imported():
    """No clfusion module imports torchvision (only the Avalanche shim, for Avalanche's own
    import), so the package does not require it: a fresh venv's torchvision that fails to
    import ("operator torchvision::nms does not exist") cannot break clfusion."""
    text = (ROOT / "pyproject.toml").read_text()
    deps = text.split("\ndependencies = [", 1)[1].split("\n]", 1)[0]  # no tomllib on 3.10
    assert "torch>=" in deps and not re.search(r'^\s*"torchvision', deps, re.M)
    folders = ("clfusion", "strategies", "plugins", "benchmarks", "reports", "loggers", "metrics")
    importing = []
    for path in _files(*folders):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            if any(n.split(".")[0] == "torchvision" for n in names):
                importing.append(str(path.relative_to(ROOT)))
    assert importing == []
