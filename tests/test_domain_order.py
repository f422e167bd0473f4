"""``--domain-order`` (issue 32 item 4): the authors' code learns the signal domain first; the
option makes the stream learn the domains in the order given, and nothing else changes."""

from __future__ import annotations

import csv
import json

import pytest

from clfusion.cli.main import main
from clfusion.core.errors import UsageError
from clfusion.experiment.experiment import Experiment


def _domains_learned(out) -> list[str]:
    with open(out / "experiences.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["seed"] == "0"]
    return list(dict.fromkeys(r["domain"] for r in rows))


@pytest.mark.parametrize("order", [None, "voice,pixels"])
def test_the_stream_learns_the_domains_in_the_order_given(digits_npz, tmp_path, order, capsys):
    out = tmp_path / "out"
    argv = ["bench", "--data", str(digits_npz), "--strategy", "fecam", "--seeds", "1"]
    argv += ["--quiet", "--out", str(out)] + (["--domain-order", order] if order else [])
    assert main(argv) == 0, capsys.readouterr().err
    assert _domains_learned(out) == (order.split(",") if order else ["pixels", "voice"])
    settings = json.loads((out / "config.json").read_text())
    assert ("voice,pixels" in json.dumps(settings)) == bool(order)


def test_order_changes_a_domain_incremental_result_not_a_per_domain_one(digits_npz):
    """fecam learns each domain's classes apart: the final accuracy of each domain is the same
    in either order, while what is measured after each experience follows the order."""
    runs = {
        order: Experiment("fecam", data=digits_npz, seeds=1, progress=False, domain_order=order)
        .run()
        for order in (None, ("voice", "pixels"))
    }  # fmt: skip
    plain, swapped = runs[None], runs[("voice", "pixels")]
    assert plain["final"] == swapped["final"]
    assert swapped["per_seed"][0]["plan"][0]["domain"] == "voice"
    assert plain["per_seed"][0]["plan"][0]["domain"] == "pixels"


@pytest.mark.parametrize("order", ["voice", "voice,pixels,voice", "voice,image"])
def test_an_order_that_is_not_each_domain_once_is_one_line(digits_npz, order):
    with pytest.raises(UsageError, match="must name each of the data's domains once"):
        Experiment("fecam", data=digits_npz, seeds=1, domain_order=order)
