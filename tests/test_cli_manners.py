"""What a user meets on the command line (issue 34's smaller items): no option is taken from
an abbreviation, ``--ssl`` with a strategy that ignores unlabeled rows says so, progress
without a terminal is one line per stage, ``list`` sets unavailable strategies apart and
``bench --strategy all`` runs what is installed."""

from __future__ import annotations

import sys

import pytest

from clfusion.cli.main import main


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "--strategy", "fecam", "--seed", "3"],
        ["fit", "--strategy", "fecam", "--dat", "x", "--out", "m"],
        ["tune", "--strategy", "fecam", "--trial", "2"],
    ],
)
def test_abbreviated_options_are_refused(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments" in err and err.count("\n") == 1


@pytest.mark.parametrize(("strategy", "says"), [("fecam", True), ("exfecam", False)])
def test_ssl_says_when_the_strategy_ignores_unlabeled_rows(
    digits_npz, tmp_path, capsys, strategy, says
):
    argv = ["bench", "--strategy", strategy, "--data", str(digits_npz), "--seeds", "1", "--quiet"]
    assert main([*argv, "--ssl", "random", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    line = f"clfusion: note: --ssl random: strategy {strategy!r} learns nothing from unlabeled rows"
    assert (line in err) is says


def test_progress_without_a_terminal_is_one_line_per_stage(digits_npz, tmp_path, capsys):
    """stderr is not a terminal here (captured): each stage ends with one line, no ``\\r``."""
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), "--seeds", "2"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    loads = [ln for ln in lines if ln.startswith("load ")]
    assert sorted(ln.split(":")[0] for ln in loads) == ["load pixels", "load voice"]
    seeds = [ln for ln in lines if ln.startswith("fecam seed ")]
    assert [ln.split(":")[0] for ln in seeds] == ["fecam seed 0", "fecam seed 1"]
    assert all(" in " in ln and ln.endswith(" s") for ln in seeds)


def test_a_stage_line_counts_and_says_its_postfix(capsys):
    from clfusion.core.progress import StageLine

    stage = StageLine(range(3), desc="pre-train vision")
    for _ in stage:
        stage.set_postfix(loss="0.125")
    err = capsys.readouterr().err
    assert err.startswith("pre-train vision: 3/3 in ") and err.endswith(" s (loss=0.125)\n")
    assert StageLine(range(2), desc="x", disable=True).close() is None
    assert capsys.readouterr().err == ""


def test_list_sets_strategies_without_their_package_apart(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "avalanche", None)  # as if the extra were not installed
    assert main(["list"]) == 0
    strategies = capsys.readouterr().out.split("modalities:")[0].splitlines()
    listed = [ln.split()[0] for ln in strategies[1:] if not ln.startswith("  not installed")]
    assert "exfecam" in listed and not any(n.startswith("av-") for n in listed)
    assert strategies[-1].startswith("  not installed (pip install 'clfusion[avalanche]'): av-")


def test_all_is_the_installed_strategies_and_names_the_rest(monkeypatch):
    from clfusion.core import registry
    from clfusion.experiment.comparison import skipped_by_all, strategy_names

    assert skipped_by_all() is None or "avalanche" not in skipped_by_all()
    monkeypatch.setitem(sys.modules, "avalanche", None)
    names = strategy_names("all")
    assert "exfecam" in names and not any(n.startswith("av-") for n in names)
    skipped = [n for n in registry.strategies() if n not in names]
    line = skipped_by_all()
    assert line == (
        f"--strategy all skips what is not installed: {', '.join(skipped)} "
        "(pip install 'clfusion[avalanche]')"
    )


@pytest.mark.slow  # seven strategies, one seed each
def test_bench_all_runs_what_is_installed_and_names_what_it_skipped(
    digits_npz, tmp_path, capsys, monkeypatch
):
    monkeypatch.setitem(sys.modules, "avalanche", None)
    argv = ["bench", "--strategy", "all", "--data", str(digits_npz), "--seeds", "1", "--quiet"]
    assert main([*argv, "--experiences", "2", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    note = [ln for ln in err.splitlines() if "--strategy all skips" in ln]
    assert len(note) == 1 and note[0].endswith("(pip install 'clfusion[avalanche]')")
    ran = sorted(p.name for p in (tmp_path / "o").iterdir() if (p / "results.json").is_file())
    assert "exfecam" in ran and "fecam" in ran and not any(n.startswith("av-") for n in ran)
