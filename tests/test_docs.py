"""The documentation runs: every ``python`` and ``sh`` block of ``docs/*.md`` is executed, in
page order, in one temporary folder per page (with ``examples/`` linked in and this venv's
``clfusion`` first on ``PATH``), so a tutorial cannot drift from the code.

A block is marked by an HTML comment on the line just above it (invisible in the site):

* ``<!-- test: no-run REASON -->``: not run (it installs, takes minutes or names
  placeholders) but checked: Python compiles, shell parses (``bash -n``), TOML loads, and every
  ``clfusion ...`` command line in it parses with the real argument parser;
* ``<!-- test: file PATH -->``: not run, written to ``PATH`` in the page's folder (a manifest,
  a config, a plugin module that a later block uses);
* ``<!-- test: excerpt PATH -->``: must appear verbatim in the repository file ``PATH`` (a
  tutorial quoting ``examples/``);
* ``<!-- test: slow -->``: run, but marked ``slow`` (it pre-trains an extractor or tunes), as
  is every later block of its page that reads what it wrote: a block of the default selection
  runs the earlier blocks of its page that a selection left out, but never a slow one, so a
  default block that needs a slow block's output fails instead of making the default slow.

Blocks of other languages (``csv``, ``toml``, text) without a mark are shown, not run. Each
python block runs as a script of its own (state passes between blocks through files)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RUNNABLE = {"python": "python", "sh": "sh", "bash": "sh"}
FENCE = re.compile(r"^(?:<!-- test: (?P<mark>.+?) -->\n)?```(?P<lang>[\w-]*)\n(?P<body>.*?)^```\n",
                   re.M | re.S)  # fmt: skip


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    lang: str
    body: str
    mark: str | None

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"


def blocks() -> list[Block]:
    """Every block that is run, written, quoted or checked unrun, in page order."""
    found = []
    for page in sorted(DOCS.glob("*.md")):
        text = page.read_text(encoding="utf-8")
        for m in FENCE.finditer(text):
            lang, mark = m["lang"], m["mark"]
            if mark is None and lang not in RUNNABLE:
                continue
            line = text.count("\n", 0, m.start("lang")) + 1
            found.append(Block(page.name, line, lang, m["body"], mark))
    return found


FOLDERS: dict[str, Path] = {}


@pytest.fixture
def folder(request, tmp_path_factory) -> Path:
    """The page's folder, shared by its blocks."""
    page = request.node.callspec.params["block"].page
    if page not in FOLDERS:
        FOLDERS[page] = tmp_path_factory.mktemp(page.removesuffix(".md"))
        (FOLDERS[page] / "examples").symlink_to(ROOT / "examples")
    return FOLDERS[page]


def _env(folder: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "CLFUSION_PLUGINS"}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["CLFUSION_CACHE"] = str(folder / ".cache")
    env["MPLBACKEND"] = "Agg"
    for name in ("WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
        env[name] = str(folder / ".wandb")  # W&B's own files stay in the page's folder
    return env


def _params() -> list:
    """The blocks as pytest parameters, ``slow`` where marked."""
    return [
        pytest.param(b, id=b.id, marks=[pytest.mark.slow] if b.mark == "slow" else [])
        for b in blocks()
    ]


#: blocks already executed in this session (a page's later block needs what earlier ones made)
DONE: set[str] = set()


@pytest.mark.parametrize("block", _params())
def test_doc_block(block: Block, folder: Path) -> None:
    if (block.mark or "").startswith("no-run"):
        _check_unrun(block)
        return
    for earlier in blocks():  # those a -k or -m selection left out run first, in order
        runs = not (earlier.mark or "").startswith("no-run") and earlier.id not in DONE
        runs = runs and (earlier.mark != "slow" or block.mark == "slow")
        if runs and earlier.page == block.page and earlier.line < block.line:
            _execute(earlier, folder)
    _execute(block, folder)


def _check_unrun(block: Block) -> None:
    """A block that is not run still has to be valid, down to the options it gives clfusion."""
    if block.lang == "python":
        compile(block.body, block.id, "exec")
    elif block.lang == "toml":
        import tomllib

        tomllib.loads(block.body)
    elif block.lang in RUNNABLE:
        done = subprocess.run(["bash", "-n"], input=block.body, capture_output=True, text=True)
        assert done.returncode == 0, f"{block.id} does not parse: {done.stderr}"
        for argv in _clfusion_lines(block.body):
            _parses(block, argv)


def _clfusion_lines(body: str) -> list[list[str]]:
    """The argument lists of the block's ``clfusion ...`` and ``.venv/bin/clfusion`` lines."""
    import shlex

    found = []
    for line in body.replace("\\\n", " ").splitlines():  # continuation lines joined
        for part in re.split(r"&&|\|\||;|\|", line):
            words = shlex.split(part, comments=True)
            if words and Path(words[0]).name == "clfusion":
                found.append(words[1:])
    return found


def _parses(block: Block, argv: list[str]) -> None:
    from clfusion.cli.main import build_parser
    from clfusion.core.errors import UsageError

    try:
        build_parser().parse_args(argv)
    except UsageError as exc:
        raise AssertionError(f"{block.id}: 'clfusion {' '.join(argv)}': {exc}") from None
    except SystemExit as exc:
        assert exc.code == 0, f"{block.id}: 'clfusion {' '.join(argv)}' does not parse"


def _execute(block: Block, folder: Path) -> None:
    """Write, quote-check or run one block in its page's folder."""
    DONE.add(block.id)
    mark = block.mark or ""
    if mark.startswith("file "):
        path = folder / mark.removeprefix("file ").strip()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(block.body, encoding="utf-8")
        if path.suffix == ".py":
            compile(block.body, str(path), "exec")  # a module shown is at least Python
        return
    if mark.startswith("excerpt "):
        source = (ROOT / mark.removeprefix("excerpt ").strip()).read_text(encoding="utf-8")
        assert block.body in source, f"{block.id} is not a verbatim excerpt of {mark}"
        return
    assert mark in ("", "slow"), f"{block.id}: unknown mark {mark!r}"
    if RUNNABLE[block.lang] == "python":
        script = folder / f"_block_{block.line}.py"
        script.write_text(block.body, encoding="utf-8")
        cmd = [sys.executable, str(script)]
    else:
        cmd = ["bash", "-euo", "pipefail", "-c", block.body]
    done = subprocess.run(
        cmd, cwd=folder, env=_env(folder), capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, f"{block.id} failed:\n{done.stdout}\n{done.stderr}"


def test_the_cli_reference_is_the_parsers_help():
    import importlib.util

    spec = importlib.util.spec_from_file_location("mkdocs_cli", ROOT / "tools" / "mkdocs_cli.py")
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    page = (DOCS / "cli.md").read_text(encoding="utf-8")
    assert hook.MARKER in page
    text = hook.on_page_markdown(page, None, None, None)
    from clfusion.cli.main import build_parser

    for name in build_parser().commands:
        assert f"## clfusion {name}\n\n```text\nusage: clfusion {name} " in text
    assert "--config FILE" in text and "(default: 32)" in text
    assert "``" not in text.replace("```", "")  # no raw reStructuredText markup
