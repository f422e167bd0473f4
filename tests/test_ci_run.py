"""``.ci/run``'s control flow, run for real with stub commands: a failing step stops the run
with a non-zero exit before the next step, and the tests run only after lint and docs pass.

The script is copied into a scratch repository whose ``python3``, ``apt-get`` and venv tools are
shell stubs that log their arguments and exit with the status the case gives them, so nothing
is installed and no test runs; what is tested is exactly the file CI executes."""

from __future__ import annotations

import shutil
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: the venv's stub tools: each logs its name and arguments, then exits with ``$RC_<NAME>``
VENV_TOOL = """#!/bin/sh
echo "{name} $*" >> "$CALLS"
if [ "{name}" = python ] && [ "$1" = -c ]; then echo "$PURELIB"; exit 0; fi
if [ "{name}" = python ] && [ "$1" = -m ] && [ "$2" = pytest ]; then
    case "$*" in *"slow or fuzz"*) exit "${{RC_SLOW:-0}}";; *) exit "${{RC_PYTEST:-0}}";; esac
fi
exit "${{RC_{upper}:-0}}"
"""

#: ``python3 -m venv .venv`` makes the stub venv; anything else would be a surprise
PYTHON3 = """#!/bin/sh
echo "python3 $*" >> "$CALLS"
[ "$1 $2" = "-m venv" ] || exit 97
mkdir -p "$3/bin"
for tool in python pip ruff mkdocs; do
    cp "$STUBS/venv-$tool" "$3/bin/$tool"
done
"""


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


@pytest.fixture
def stub_repo(tmp_path: Path) -> Path:
    """A scratch repository holding the real ``.ci/run`` and the stubs it will call."""
    repo = tmp_path / "repo"
    (repo / ".ci").mkdir(parents=True)
    shutil.copy2(ROOT / ".ci" / "run", repo / ".ci" / "run")
    stubs = tmp_path / "stubs"
    stubs.mkdir()
    for name in ("python", "pip", "ruff", "mkdocs"):
        _executable(stubs / f"venv-{name}", VENV_TOOL.format(name=name, upper=name.upper()))
    _executable(stubs / "python3", PYTHON3)
    _executable(stubs / "apt-get", '#!/bin/sh\necho "apt-get $*" >> "$CALLS"\n')
    (tmp_path / "purelib").mkdir()
    return repo


def _run(repo: Path, **codes: int) -> tuple[int, list[str]]:
    stubs = repo.parent / "stubs"
    calls = repo.parent / "calls.log"
    env = {
        "PATH": f"{stubs}:/usr/bin:/bin",
        "HOME": str(repo.parent),
        "CALLS": str(calls),
        "STUBS": str(stubs),
        "PURELIB": str(repo.parent / "purelib"),
        **{f"RC_{k.upper()}": str(v) for k, v in codes.items()},
    }
    done = subprocess.run(
        ["bash", str(repo / ".ci" / "run")], env=env, capture_output=True, text=True, timeout=60
    )
    lines = calls.read_text().splitlines() if calls.exists() else []
    return done.returncode, [line for line in lines if not line.startswith("apt-get")]


def _steps(calls: list[str]) -> list[str]:
    """The checks the run reached, in order (the install steps left out)."""
    wanted = ("ruff", "mkdocs", "python -m pytest")
    return [line for line in calls if line.startswith(wanted)]


def test_every_step_runs_in_order_when_all_pass(stub_repo: Path) -> None:
    code, calls = _run(stub_repo)
    assert code == 0
    assert _steps(calls) == [
        "ruff check .",
        "mkdocs build --strict --quiet",
        "python -m pytest -n 2",
        "python -m pytest -n 2 --dist loadscope -m slow or fuzz --durations=25",
    ]
    assert any(line.startswith("pip install -q torch==2.13.0") for line in calls)


@pytest.mark.parametrize(
    ("failing", "reached"),
    [
        ("ruff", ["ruff check ."]),
        ("mkdocs", ["ruff check .", "mkdocs build --strict --quiet"]),
        ("pytest", ["ruff check .", "mkdocs build --strict --quiet", "python -m pytest -n 2"]),
    ],
)
def test_a_failing_step_stops_the_run_with_its_status(
    stub_repo: Path, failing: str, reached: list[str]
) -> None:
    code, calls = _run(stub_repo, **{failing: 3})
    assert code == 3
    assert _steps(calls) == reached


def test_a_failing_slow_selection_fails_the_run(stub_repo: Path) -> None:
    code, calls = _run(stub_repo, slow=1)
    assert code == 1
    assert len(_steps(calls)) == 4


def test_a_failing_install_stops_before_any_check(stub_repo: Path) -> None:
    code, calls = _run(stub_repo, pip=2)
    assert code == 2
    assert _steps(calls) == []
