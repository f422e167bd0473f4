"""The pre-training protocol: ``disjoint`` (the default) never lets a pre-training class into
the stream, with or without groups, with or without declared pretrain rows; ``shared`` carves
from the stream's classes; results.json records which it was."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clfusion.cli.main import main
from clfusion.core.errors import DataError, UsageError
from clfusion.experiment.stream import (
    PRETRAIN_CLASS_FRACTION,
    UNUSED,
    assign_splits,
    pretrain_overlap,
    pretrain_plan,
)


def _grouped(n_classes: int = 10, per_class: int = 20) -> tuple[np.ndarray, np.ndarray]:
    labels = np.repeat(np.arange(n_classes), per_class)
    groups = np.array([f"obj{c}-{i % 5}" for i, c in enumerate(labels)])
    return labels, groups


@pytest.mark.parametrize("with_groups", [True, False])
def test_disjoint_keeps_every_pretraining_class_out_of_the_stream(with_groups):
    labels, groups = _grouped()
    if not with_groups:
        groups = np.array([""] * len(labels))
    empty = np.array([""] * len(labels))
    plan = pretrain_plan([labels], [empty], 10, "disjoint")
    assert len(plan.classes) == round(PRETRAIN_CLASS_FRACTION * 10) == 4
    splits, _ = assign_splits(labels, groups, empty, pretrain_classes=plan.classes)
    held = np.isin(labels, plan.classes)
    assert (splits[held] == "pretrain").all()  # every row of a held-out class pre-trains
    assert not np.isin(splits[~held], ["pretrain", UNUSED]).any()
    assert set(labels[np.isin(splits, ["train", "test"])]) == set(range(10)) - set(plan.classes)
    assert not pretrain_overlap([labels], [splits])
    for c in set(range(10)) - set(plan.classes):  # the stream's classes still split 75/25
        n_test = int((splits[labels == c] == "test").sum())
        # exactly a quarter without groups; whole groups of 4 rows (20% or 40%) with them
        assert n_test == 5 if not with_groups else n_test in (4, 8)
    if with_groups:
        assert not set(groups[splits == "train"]) & set(groups[splits == "test"])


def test_disjoint_is_fixed_by_the_split_seed_not_the_stream():
    labels, _ = _grouped()
    empty = np.array([""] * len(labels))
    a = pretrain_plan([labels], [empty], 10, "disjoint")
    assert a == pretrain_plan([labels], [empty], 10, "disjoint")
    assert a.classes != pretrain_plan([labels], [empty], 10, "disjoint", seed=3).classes


def test_declared_pretrain_rows_of_their_own_classes_decide_for_themselves():
    """A manifest whose pretrain rows are of classes 0 and 1 only: those two pre-train, every
    other class is the stream, whatever the fraction would have drawn."""
    labels, groups = _grouped(6)
    declared = np.where(labels < 2, "pretrain", "")
    plan = pretrain_plan([labels], [declared], 6, "disjoint")
    assert plan.classes == (0, 1)
    splits, _ = assign_splits(labels, groups, declared, pretrain_classes=plan.classes)
    assert set(labels[splits == "pretrain"]) == {0, 1}
    assert set(labels[np.isin(splits, ["train", "test"])]) == {2, 3, 4, 5}


def test_declared_pretrain_rows_of_stream_classes_are_left_unused():
    """av-digits declares pretrain rows of every class: disjoint holds whole classes out and
    leaves the declared pretrain rows of the others unused (no stream class pre-trains)."""
    labels, groups = _grouped()
    declared = np.where(np.arange(len(labels)) % 4 == 0, "pretrain", "")
    plan = pretrain_plan([labels], [declared], 10, "disjoint")
    assert len(plan.classes) == 4 and "cover" in plan.note
    splits, notes = assign_splits(labels, groups, declared, pretrain_classes=plan.classes)
    stream = ~np.isin(labels, plan.classes)
    assert (splits[stream & (declared == "pretrain")] == UNUSED).all()
    assert not (splits[stream] == "pretrain").any()
    assert any("left unused" in n for n in notes)


def test_a_domain_without_extractor_drops_the_held_out_classes():
    labels, groups = _grouped(4, 10)
    empty = np.array([""] * len(labels))
    plan = pretrain_plan([labels], [empty], 4, "disjoint")
    splits, _ = assign_splits(
        labels, groups, empty, needs_pretrain=False, pretrain_classes=plan.classes
    )
    assert (splits[np.isin(labels, plan.classes)] == UNUSED).all()
    assert "pretrain" not in splits


def test_shared_carves_from_the_stream_classes():
    labels, groups = _grouped()
    empty = np.array([""] * len(labels))
    plan = pretrain_plan([labels], [empty], 10, "shared")
    assert plan.classes == ()
    splits, _ = assign_splits(labels, groups, empty, pretrain_classes=None)
    assert pretrain_overlap([labels], [splits])
    for c in range(10):
        assert {"pretrain", "train", "test"} == set(splits[labels == c])


def test_disjoint_refuses_too_few_classes_and_unknown_protocols():
    labels = np.repeat(np.arange(3), 10)
    with pytest.raises(DataError, match="at least 4 classes"):
        pretrain_plan([labels], [np.array([""] * 30)], 3, "disjoint")
    no_extractor = pretrain_plan([labels], [np.array([""] * 30)], 3, "disjoint", trainable=False)
    assert no_extractor.classes == ()
    with pytest.raises(UsageError, match="--pretrain must be one of"):
        pretrain_plan([labels], [np.array([""] * 30)], 3, "sometimes")


@pytest.mark.parametrize(
    "first_rows, overlap, said",
    [
        ("pretrain", True, "pre-training shares classes with the stream"),
        ("train", False, "no stream class was pre-trained on"),
    ],
)
def test_a_declared_pretrain_row_of_a_stream_class_is_recorded_as_overlap(
    tmp_path, capsys, first_rows, overlap, said
):
    """An ``.npz`` (the ``features`` modality: no extractor, so no class is held out) whose
    class 3 rows all pre-train, and whose first row, of stream class 0, is declared
    ``first_rows``: results.json's ``pretrain_overlap`` and the summary say whether a stream
    class was pre-trained on (the default selection's check of prepare's record)."""
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(4), 8)
    split = np.array((["train"] * 6 + ["test"] * 2) * 3 + ["pretrain"] * 8)
    split[0] = first_rows
    data = tmp_path / "d.npz"
    np.savez(data, X=rng.normal(size=(32, 3)) + y[:, None], y=y, split=split)
    argv = ["bench", "--strategy", "fecam", "--data", str(data), "--seeds", "1"]
    assert main([*argv, "--out", str(tmp_path / "run")]) == 0
    result = json.loads((tmp_path / "run" / "results.json").read_text())
    assert result["pretrain_overlap"] is overlap and result["pretrain_protocol"] == "disjoint"
    assert result["pretrain_classes"] == []  # nothing held out: no domain has an extractor
    assert said in capsys.readouterr().out


@pytest.mark.slow
def test_icub_grasp_default_is_disjoint_and_recorded(tmp_path, capsys, one_thread):
    """The vendored iCub grasps under the default protocol: at least 5 stream classes in at
    least 3 experiences per domain, none of them pre-trained on; shared says it overlaps."""
    common = ["bench", "--strategy", "fecam", "--benchmark", "icub-grasp", "--seeds", "1"]
    assert main([*common, "--quiet", "--out", str(tmp_path / "d")]) == 0
    result = json.loads((tmp_path / "d" / "results.json").read_text())
    assert result["pretrain_protocol"] == "disjoint" and result["pretrain_overlap"] is False
    held = set(result["pretrain_classes"])
    assert len(held) == 4
    [seed] = result["per_seed"]
    streamed = {result["classes"][c] for e in seed["plan"] for c in e["classes"]}
    assert len(streamed) >= 5 and not streamed & held
    for dom in result["domains"]:
        assert sum(e["domain"] == dom for e in seed["plan"]) >= 3
    assert "pre-training   disjoint" in capsys.readouterr().out
    assert main([*common, "--quiet", "--pretrain", "shared", "--out", str(tmp_path / "s")]) == 0
    shared = json.loads((tmp_path / "s" / "results.json").read_text())
    assert shared["pretrain_protocol"] == "shared" and shared["pretrain_overlap"] is True


def test_disjoint_moves_declared_train_and_test_rows_of_a_pretraining_class():
    """av-digits declares every row's split: a pre-training class's declared train and test
    rows pre-train too, or the class would enter the stream (and ``pretrain_overlap`` be
    true). Classes 0-3 of 7 rows: a declared train and a declared test row, 4 undeclared ones,
    and for classes 0 and 1 a declared pretrain row (so those two pre-train), else one more
    undeclared."""
    labels = np.repeat(np.arange(4), 7)
    own = ["pretrain", "train", "test", "", "", "", ""]
    declared = np.array(own * 2 + ["", *own[1:]] * 2, dtype="<U8")
    plan = pretrain_plan([labels], [declared], 4, "disjoint")
    assert plan.classes == (0, 1)
    splits, _ = assign_splits(labels, np.array([""] * 28), declared, pretrain_classes=(0, 1))
    assert list(splits[:14]) == ["pretrain"] * 14  # every row of classes 0 and 1
    assert list(splits[[15, 16, 22, 23]]) == ["train", "test", "train", "test"]  # as declared
    assert set(splits[14:]) == {"train", "test"}  # classes 2 and 3: the stream
    assert not pretrain_overlap([labels], [splits])
