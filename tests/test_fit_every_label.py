"""``clfusion fit`` learns every label it is given (a deployed model predicts them all): its
default protocol is ``shared``; ``--pretrain disjoint`` drawing labels to pre-train only is
refused in one line naming them, before any pre-training."""

from __future__ import annotations

import json

import numpy as np
import pytest
from realdata import icub_manifest

from clfusion import Model
from clfusion.cli.main import main
from clfusion.experiment.plan import resolve_source
from clfusion.model.domain import labels_not_learned

OBJECTS = ("blue_bear", "book", "empty_coke", "lotion", "med_coke", "monkey_toy")


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    """Six iCub objects as tactile CSVs, 12 grasps each, splits undeclared (a user's folder)."""
    root = tmp_path_factory.mktemp("six")
    return icub_manifest(root / "data", {o: ("", range(1, 13)) for o in OBJECTS})


def test_shared_learns_every_label_and_disjoint_draws_two(six):
    source = resolve_source(None, six)[1]
    assert labels_not_learned(source, "shared") == ([], [])
    drawn, declared = labels_not_learned(source, "disjoint")
    assert len(drawn) == 2 and set(drawn) < set(OBJECTS) and declared == []


@pytest.mark.slow
def test_fit_learns_and_predicts_all_six_labels(six, tmp_path, capsys, monkeypatch, one_thread):
    monkeypatch.setenv("CLFUSION_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "model"
    assert (
        main(["fit", "--strategy", "exfecam", "--data", str(six), "--quiet", "--out", str(out)])
        == 0
    )
    info = json.loads((out / "model.json").read_text())
    assert info["pretrain_protocol"] == "shared" and info["pretrain_classes"] == []
    model = Model.load(out)
    assert sorted(model.learned_classes) == sorted(OBJECTS)
    predicted = {r["prediction"] for r in model.predict(six)}
    assert predicted == set(OBJECTS)  # every label is predicted for some row
    assert "not learned" not in capsys.readouterr().err


def test_disjoint_drawing_labels_is_refused_in_one_line(six, tmp_path, capsys):
    out = tmp_path / "model"
    argv = ["fit", "--strategy", "exfecam", "--data", str(six), "--pretrain", "disjoint"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("clfusion: error: fit --pretrain disjoint would not learn ")
    named = err.split("would not learn ")[1].split(":")[0].split(", ")
    assert len(named) == 2 and set(named) < set(OBJECTS)  # 40% of 6, drawn
    assert err.count("\n") == 1 and not out.exists()


def test_labels_declared_pretrain_only_are_named(tmp_path, capsys):
    """The user's own choice: every row of class 3 declared ``pretrain`` (feature vectors:
    nothing to pre-train, so it is simply not learned), and the fit names it."""
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(4), 6)
    split = np.where(y == 3, "pretrain", "train")
    data = tmp_path / "d.npz"
    np.savez(data, X=rng.normal(size=(24, 3)) + y[:, None], y=y, split=split)
    assert (
        main(["fit", "--strategy", "exfecam", "--data", str(data), "--out", str(tmp_path / "m")])
        == 0
    )
    assert "clfusion: note: not learned: 3 (every row" in capsys.readouterr().err
    assert Model.load(tmp_path / "m").learned_classes == ["0", "1", "2"]
