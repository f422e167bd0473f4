"""Seeds that draw their own extractor (``clfusion.experiment.prepare.Draws``): by default a
seed pre-trains its extractor with its own seed, ``one`` extractor for every seed is the named
option, and results.json says which was used and which weights each seed had."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_mutmut_prepare import _pretraining_source
from test_mutmut_prepare import tiny as tiny_modality  # noqa: F401  (the fixture)

from clfusion import Experiment
from clfusion.core.errors import UsageError
from clfusion.experiment import comparison, results, uncertainty
from clfusion.experiment.prepare import prepare_draws

#: the tiny trainable modality of test_mutmut_prepare, registered for every test here
pytestmark = pytest.mark.usefixtures("tiny_modality")


def _run(tmp_path, extractor: str = "per-seed", seeds: int = 2, **kw):
    exp = Experiment(
        "fecam", source=_pretraining_source(), seeds=seeds, experiences=2, progress=False,
        cache=tmp_path / "cache", extractor=extractor, **kw,
    )  # fmt: skip
    return exp.run().data


def test_each_seed_pretrains_its_own_extractor_and_the_record_says_which(tmp_path):
    data = _run(tmp_path)
    results.validate(json.loads(results.dumps(data)))
    assert data["extractor_draws"] == "per-seed"
    first, second = (s["extractors"]["touch"] for s in data["per_seed"])
    assert len(first) == 64 and first != second  # seed 1 drew other weights
    assert all(s["extractors"]["plain"] is None for s in data["per_seed"])  # no network
    prov = data["provenance"]
    assert prov["extractors"]["touch"] == [first, second] and prov["extractors"]["plain"] is None
    keys = prov["extractor_cache"]["touch"]
    assert isinstance(keys, list) and len(set(keys)) == 2


def test_one_extractor_serves_every_seed_and_its_seed_zero_is_the_default_runs(tmp_path):
    """``one``: pre-training seed 0 for all; so seed 0 is the same run either way."""
    one, drawn = _run(tmp_path, "one"), _run(tmp_path)
    results.validate(json.loads(results.dumps(one)))
    assert one["extractor_draws"] == "one"
    digests = {s["extractors"]["touch"] for s in one["per_seed"]}
    assert digests == {drawn["per_seed"][0]["extractors"]["touch"]}
    assert one["provenance"]["extractors"]["touch"] == digests.pop()  # one string, no list
    assert one["per_seed"][0]["A_D"] == drawn["per_seed"][0]["A_D"]
    assert one["per_seed"][0]["correct"] == drawn["per_seed"][0]["correct"]


def test_a_comparison_says_when_two_runs_drew_other_extractors(tmp_path):
    one, drawn = _run(tmp_path, "one"), _run(tmp_path)
    assert comparison.measured_line([drawn, drawn]) is None
    line = comparison.measured_line([one, drawn])
    assert line is not None and "different extractors (touch: 2 of them)" in line
    assert comparison.one_extractor_line([drawn, drawn]) is None
    note = comparison.one_extractor_line([one, drawn])
    assert note is not None and note.startswith("note: 1 of these 2 runs pre-trained one")
    old = {k: v for k, v in one.items() if k != "extractor_draws"}  # stored before schema 4
    assert comparison.one_extractor_line([old]).startswith("note: 1 of these 1 runs")
    assert note in comparison.markdown([one, drawn], ["one", "drawn"])


def test_prepare_draws_decodes_once_and_shares_where_nothing_is_trained(tmp_path):
    draws = prepare_draws(_pretraining_source(), {1}, [0, 1, 2], progress=False,
                          cache=tmp_path)  # fmt: skip
    assert [draws.for_seed(s).pretrain_seed for s in range(3)] == [0, 1, 2]
    assert len(draws.distinct()) == 3 and draws.first is draws.for_seed(0)
    made = [n for n in draws.notes if "tiny extractor on 10 pretrain rows" in n]
    assert len(made) == 3 and made[1].endswith("(seed 1)") and made[2].endswith("(seed 2)")
    with pytest.raises(KeyError):
        draws.for_seed(3)
    plain = _pretraining_source()
    plain.domains = plain.domains[1:]  # features only: nothing to draw
    shared = prepare_draws(plain, {1}, [0, 1], progress=False)
    assert shared.mode == "one" and len(shared.distinct()) == 1


def test_a_single_preparation_handed_to_run_is_recorded_as_one_extractor(tmp_path):
    exp = Experiment("fecam", source=_pretraining_source(), seeds=2, experiences=2,
                     progress=False, cache=tmp_path)  # fmt: skip
    data = exp.run(exp.prepare().first).data
    assert data["extractor_draws"] == "one"
    assert len({s["extractors"]["touch"] for s in data["per_seed"]}) == 1


def test_an_unknown_draw_mode_is_one_line():
    with pytest.raises(UsageError, match="extractor must be one of per-seed, one, got 'some'"):
        Experiment("fecam", source=_pretraining_source(), extractor="some")


def test_the_seed_interval_is_students_t_over_the_seeds():
    found = uncertainty.seed_interval([51.0, 52.0, 53.0])
    half = 4.302652729911275 / np.sqrt(3)  # t(0.975, 2) * s / sqrt(n), s = 1
    assert found.value == 52.0
    assert (found.low, found.high) == pytest.approx((52.0 - half, 52.0 + half), abs=1e-9)
    assert uncertainty.seed_interval([5.0]) is None
    top = uncertainty.seed_interval([99.0, 100.0, 100.0])  # t's upper end passes 100
    spread = 4.302652729911275 * np.sqrt(1 / 3) / np.sqrt(3)  # s = sqrt(1/3) here
    assert top.high == 100.0 and top.low == pytest.approx(100 - 1 / 3 - spread)
    cell = uncertainty.seed_interval_cell({"per_seed": [{"A_D": 1.0}, {"A_D": 2.0}, {"A_D": 3.0}]})
    assert cell == f"2.00 [0.00, {2 + half:.2f}]"  # cut at 0
    assert uncertainty.seed_interval_cell({"per_seed": [{"A_D": 1.0}]}) == "one seed"
