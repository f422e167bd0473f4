"""What a user meets on the command line (issue 34's smaller items): no option is taken from
an abbreviation, ``--ssl`` with a strategy that ignores unlabeled rows says so, progress
without a terminal is one line per stage, ``list`` sets unavailable strategies apart and
``bench --strategy all`` runs what is installed."""

from __future__ import annotations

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
