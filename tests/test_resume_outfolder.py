"""``bench --out D`` is replaced as a whole (issue 24): the run writes into ``.D.partial`` and
swaps it in at the end, so a killed ``--force`` leaves the old run untouched, and ``--resume``
continues in the partial folder."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from featurefolder import clfusion, env, feature_folder, killed_at_first_checkpoint

from clfusion.cli.main import main
from clfusion.core import files
from clfusion.core.files import partial_folder, swap_folder, temporary_sibling


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def features(digits_npz, tmp_path_factory) -> Path:
    return feature_folder(digits_npz, tmp_path_factory.mktemp("features"))


def _argv(data: Path, out: Path, seeds: int) -> list[str]:
    return ["bench", "--strategy", "fecam", "--data", str(data), "--seeds", str(seeds),
            "--experiences", "2", "--quiet", "--threads", "1", "--out", str(out)]  # fmt: skip


@pytest.mark.slow
def test_a_killed_force_run_leaves_the_old_folder_untouched(features, tmp_path):
    environ = env(tmp_path)
    out = tmp_path / "run"
    assert clfusion(_argv(features, out, 1), environ).returncode == 0
    (out / "notes.md").write_text("the user's own file in the run folder\n")
    before = _snapshot(out)
    assert {"config.json", "results.json", "experiences.csv"} <= set(before)
    again = [*_argv(features, out, 2), "--force"]
    killed_at_first_checkpoint(again, partial_folder(out) / ".checkpoint", environ)
    assert _snapshot(out) == before  # the old run whole: not one byte of the new one
    done = clfusion([*again, "--resume"], environ)
    assert done.returncode == 0, done.stderr
    after = _snapshot(out)
    assert "notes.md" not in after  # replaced as a whole, as --force says
    assert json.loads(after["config.json"])["seeds"] == 2
    assert json.loads(after["results.json"])["seeds"] == [0, 1]
    rows = after["experiences.csv"].decode().strip().splitlines()
    assert len(rows) == 1 + 2 * 4  # two seeds of 4 experiences, the killed run's first kept
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


@pytest.mark.slow
def test_a_folder_that_is_no_run_is_never_replaced(digits_npz, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("months of work\n")
    argv = _argv(digits_npz, out, 1)
    assert main([*argv, "--force"]) == 2
    err = capsys.readouterr().err
    assert "holds files that are not a clfusion run (thesis.tex" in err
    assert len(err.strip().splitlines()) == 1
    assert (out / "thesis.tex").read_text() == "months of work\n"
    assert not partial_folder(out).exists()
    (out / "thesis.tex").unlink()  # an empty folder is fine
    assert main(argv) == 0
    assert (out / "results.json").is_file() and not partial_folder(out).exists()
    assert main(argv) == 2  # now a run: refused without --force
    assert "already holds a run" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 2
    assert "is complete" in capsys.readouterr().err


def test_a_run_without_resume_discards_a_killed_runs_partial_folder(digits_npz, tmp_path):
    out = tmp_path / "run"
    stale = partial_folder(out) / ".checkpoint"
    stale.mkdir(parents=True)
    (stale / "state.json").write_text("{}")
    assert main(_argv(digits_npz, out, 1)) == 0
    assert not partial_folder(out).exists() and (out / "results.json").is_file()


@pytest.mark.parametrize("exchange", [True, False])
def test_swap_folder_replaces_the_whole_folder(tmp_path, monkeypatch, exchange):
    if not exchange:  # another OS, or a file system without renameat2
        monkeypatch.setattr(files, "exchange_paths", lambda a, b: False)
    old, new = tmp_path / "run", tmp_path / ".run.partial"
    for folder, name in ((old, "old.txt"), (new, "new.txt")):
        (folder / "sub").mkdir(parents=True)
        (folder / "sub" / name).write_text(name)
    dead = temporary_sibling(old).name.split(".")
    dead[2] = str(_dead_pid())
    (tmp_path / ".".join(dead)).mkdir()  # a killed swap's old folder, being removed
    assert swap_folder(new, old) == old
    assert _snapshot(old) == {"sub/new.txt": b"new.txt"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    fresh = tmp_path / "fresh"
    (tmp_path / ".fresh.partial").mkdir()
    swap_folder(tmp_path / ".fresh.partial", fresh)
    assert fresh.is_dir() and sorted(p.name for p in tmp_path.iterdir()) == ["fresh", "run"]


def _dead_pid() -> int:
    """A process id that ran and is gone."""
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    os.waitpid(pid, 0)
    return pid


@pytest.mark.slow
def test_several_runs_are_swapped_in_together(digits_npz, tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = _argv(digits_npz, out, 1)
    argv[argv.index("fecam")] = "fecam,exfecam"
    assert main(argv) == 0
    assert {p.name for p in out.iterdir()} == {"config.json", "comparison.md", "fecam", "exfecam"}
    shutil.rmtree(out / "fecam")
    assert main(argv) == 2  # a comparison is there: refused
    assert "already holds a run" in capsys.readouterr().err
    assert main([*argv, "--force"]) == 0
    assert (out / "fecam" / "results.json").is_file() and not partial_folder(out).exists()
