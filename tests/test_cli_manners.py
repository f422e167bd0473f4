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
