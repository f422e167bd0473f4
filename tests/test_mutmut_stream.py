"""``clfusion.experiment.stream``: the pre-training protocol, the splits and the experiences on tiny
hand-made data; carvings against scikit-learn's splitter, seeded orders against numpy's
generator (the gaps mutation testing found; tools/mutation.py)."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.model_selection import StratifiedGroupKFold

from clfusion.core.errors import DataError, UsageError
from clfusion.experiment import stream
from clfusion.experiment.stream import PretrainPlan


@pytest.mark.parametrize("n, want", [(4, 2), (5, 2), (6, 2), (7, 3), (10, 4), (12, 5), (30, 12)])
def test_held_out_count_is_the_fraction_at_least_two_leaving_two(n, want):
    assert stream._held_out_count(n) == want


def test_held_out_count_refuses_fewer_than_four_classes():
    with pytest.raises(DataError) as info:
        stream._held_out_count(3)
    assert str(info.value) == (
        "--pretrain disjoint holds whole classes out for pre-training and needs at least 4 "
        "classes (2 to pre-train, 2 for the stream), this data has 3; use --pretrain shared, "
        "or declare pretrain rows of classes the stream does not have"
    )


def _plan(labels, splits, n, protocol="disjoint", **kw):
    return stream.pretrain_plan(
        [np.array(labels)], [np.array(splits, dtype="<U16")], n, protocol, **kw
    )


def test_pretrain_plan_of_each_protocol():
    with pytest.raises(UsageError) as info:
        _plan([0], [""], 4, "both")
    assert str(info.value) == "--pretrain must be one of disjoint, shared, got 'both'"
    assert _plan([0], [""], 4, "shared") == PretrainPlan(
        "shared", (), "pre-training rows share the stream's classes"
    )
    assert _plan([0], [""], 4, trainable=False) == PretrainPlan(
        "disjoint", (), "no domain pre-trains an extractor"
    )
    # declared pretrain rows of classes 1 and 2 leave 2 of 4 for the stream: kept; the row of
    # label -1 (no class) does not count
    labels = [0, 1, 2, 3, 2, -1]
    splits = ["train", "pretrain", "pretrain", "test", "pretrain", "pretrain"]
    assert _plan(labels, splits, 4) == PretrainPlan(
        "disjoint", (1, 2), "the classes of the declared pretrain rows"
    )
    # declared rows of 3 of 4 classes leave 1: drawn instead, and said why
    got = _plan([0, 1, 2, 3], ["pretrain", "pretrain", "pretrain", "train"], 4, seed=7)
    want = sorted(int(c) for c in np.random.default_rng(7).choice(4, 2, replace=False))
    assert got == PretrainPlan(
        "disjoint",
        tuple(want),
        "declared pretrain rows cover the stream's classes; 2 of 4 classes drawn with split seed 7",
    )
    assert all(type(c) is int for c in got.classes)
    nothing = _plan([0, 1, 2, 3, 4, 5, 6], [""] * 7, 7, seed=3)
    want = sorted(int(c) for c in np.random.default_rng(3).choice(7, 3, replace=False))
    assert nothing == PretrainPlan(
        "disjoint", tuple(want), "3 of 7 classes drawn with split seed 3"
    )
    assert _plan([0], [""], 7).note.endswith("with split seed 0")  # SPLIT_SEED


def test_hold_out_moves_whole_classes_and_leaves_stale_pretrain_rows_unused():
    labels = np.array([0, 1, 2, 0, 1, 2])
    base = np.array(["", "pretrain", "", "train", "test", "pretrain"], dtype="<U16")
    splits = base.copy()
    notes = stream._hold_out(labels, splits, (0, 2), True)
    assert splits.tolist() == ["pretrain", "unused", "pretrain", "pretrain", "test", "pretrain"]
    assert notes == [
        "4 rows of the 2 held-out classes pre-train",
        "1 declared pretrain rows of stream classes left unused (--pretrain disjoint: no "
        "stream class is pre-trained on)",
    ]
    splits = base.copy()
    assert stream._hold_out(labels, splits, (0,), False) == [notes[1].replace("1 ", "2 ", 1)]
    assert splits.tolist() == ["unused", "unused", "", "unused", "test", "unused"]
    splits = np.array(["", "train"], dtype="<U16")
    assert stream._hold_out(np.array([0, 1]), splits, (0,), True) == [
        "1 rows of the 1 held-out classes pre-train"
    ]


def _sgkf_held(labels, groups, n_splits, seed):
    sgkf = StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)
    _, held = next(sgkf.split(np.zeros(len(labels)), labels, groups))
    mask = np.zeros(len(labels), dtype=bool)
    mask[held] = True
    return mask


def test_carve_is_scikit_learns_first_fold():
    labels = np.repeat([0, 1], 12)
    groups = np.array([f"o{i // 3}" for i in range(24)])
    for seed in (0, 5):
        got = stream.carve(labels, groups, 0.25, seed)
        np.testing.assert_array_equal(got, _sgkf_held(labels, groups, 4, seed))
    # ungrouped rows are their own groups; 0.3 -> round(3.33) = 3 folds
    none = np.array([""] * 24)
    rows = np.array([f"row{i}" for i in range(24)])
    got = stream.carve(labels, none, 0.3, 2)
    np.testing.assert_array_equal(got, _sgkf_held(labels, rows, 3, 2))
    assert got.sum() == 8
    # fewer groups than folds: as many folds as groups; one group: nothing can be carved
    three = np.repeat(["a", "b", "c"], 8)
    np.testing.assert_array_equal(
        stream.carve(labels, three, 0.2, 1), _sgkf_held(labels, three, 3, 1)
    )
    one = stream.carve(labels, np.array(["g"] * 24), 0.2, 1)
    assert one.dtype == bool and not one.any()
    empty = stream.carve(np.zeros(0, int), np.zeros(0, str), 0.2, 1)
    assert empty.shape == (0,) and empty.dtype == bool
    # some rows grouped, some not: an ungrouped row is the group "row<index>", which sorts
    # among the real names where scikit-learn orders the groups
    mixed = np.array(["", "obj", "", "obj", "", "Obj", "", "Obj"] * 3)
    named = np.where(mixed == "", np.char.add("row", np.arange(24).astype(str)), mixed)
    for seed in range(4):
        np.testing.assert_array_equal(
            stream.carve(labels, mixed, 0.25, seed), _sgkf_held(labels, named, 4, seed)
        )
    # a fraction above one half still makes two folds
    assert stream.carve(labels, none, 0.9, 0).sum() == 12


def test_assign_splits_notes_and_counts():
    labels = np.repeat([0, 1], 10)
    groups = np.array([""] * 20)
    splits, notes = stream.assign_splits(labels, groups, np.array([""] * 20))
    # 20% of 20 rows pre-train (4, stratified: 2 per class); of the other 16, 25% test
    assert (splits == "pretrain").sum() == 4 and (splits == "test").sum() == 4
    assert (splits == "train").sum() == 12
    for c in (0, 1):
        assert (splits[labels == c] == "pretrain").sum() == 2
    assert notes == [
        "no pretrain rows: carved 4 of 20 undeclared rows (20%, by group where groups exist) "
        "for pre-training",
        "split 16 undeclared rows into 12 train and 4 test (25% test, by group where groups exist)",
    ]
    # the carving seeds: split seed for pre-training, split seed + 1 for the test rows
    pre = _sgkf_held(labels, np.array([f"row{i}" for i in range(20)]), 5, 3)
    splits3, _ = stream.assign_splits(labels, groups, np.array([""] * 20), seed=3)
    np.testing.assert_array_equal(splits3 == "pretrain", pre)
    rest = np.flatnonzero(~pre)
    test = _sgkf_held(labels[rest], np.array([f"row{i}" for i in range(16)]), 4, 4)
    np.testing.assert_array_equal(np.flatnonzero(splits3 == "test"), rest[test])
    # declared pretrain rows, or an extractor that does not train: nothing carved
    declared = np.array(["pretrain"] + [""] * 19)
    splits, notes = stream.assign_splits(labels, groups, declared)
    assert (splits == "pretrain").sum() == 1 and len(notes) == 1
    splits, notes = stream.assign_splits(labels, groups, [""] * 20, needs_pretrain=False)
    assert not (splits == "pretrain").any() and notes[0].startswith("split 20 undeclared")
    # disjoint: held-out classes move out, nothing is carved for pre-training
    splits, notes = stream.assign_splits(labels, groups, [""] * 20, pretrain_classes=(1,))
    assert (splits[labels == 1] == "pretrain").all()
    assert notes[0] == "10 rows of the 1 held-out classes pre-train"
    assert notes[1].startswith("split 10 undeclared rows into")
    # every split given: no notes, the input left alone
    given = np.array(["train", "test"] * 10)
    splits, notes = stream.assign_splits(labels, groups, given)
    assert notes == [] and splits.tolist() == given.tolist() and splits is not given
    assert splits.dtype == np.dtype("<U16")


def test_pretrain_overlap():
    a, b = np.array([0, 1, 2]), np.array([0, 1])
    assert (
        stream.pretrain_overlap(
            [a, b], [np.array(["pretrain", "train", "unused"]), np.array(["unused", "test"])]
        )
        is False
    )
    assert (
        stream.pretrain_overlap(
            [a, b], [np.array(["pretrain", "train", "unused"]), np.array(["test", "test"])]
        )
        is True
    )
    assert stream.pretrain_overlap([a], [np.array(["train", "pretrain", "pretrain"])]) is False
    assert stream.pretrain_overlap([a], [np.array(["train", "pretrain", "train"])]) is False
    same = np.array([0, 0, 1])
    assert stream.pretrain_overlap([same], [np.array(["pretrain", "train", "test"])]) is True


def _dom(name, classes, rows_per_class=3):
    y = np.repeat(np.array(classes, dtype=np.int64), rows_per_class)
    X = {
        "train": np.arange(len(y), dtype=float)[:, None],
        "test": -np.arange(len(y))[:, None],
        "unlabeled": np.arange(4, dtype=float)[:, None] + 1000,
    }
    ys = {"train": y, "test": y.copy(), "unlabeled": np.full(4, -1)}
    groups = {k: np.array([""] * len(v)) for k, v in ys.items()}
    return stream.DomainFeatures(name, X, ys, groups, np.array(classes))


def test_experience_plan_chunks_by_the_seeded_order():
    order = np.random.default_rng(4).permutation(12).tolist()
    doms = [_dom("a", list(range(12))), _dom("b", [1, 5, 7]), _dom("c", [2])]
    plan = stream.experience_plan(doms, 12, None, 4)
    # a: 12 classes -> min(5, 6) = 5 experiences; b: 3 -> 1; c: 1 -> max(1, 0) = 1
    a = [e.classes for e in plan if e.domain == "a"]
    assert [len(c) for c in a] == [3, 3, 2, 2, 2] and sum(a, []) == order
    assert [e.classes for e in plan if e.domain == "b"] == [[c for c in order if c in (1, 5, 7)]]
    assert [e.classes for e in plan if e.domain == "c"] == [[2]]
    assert [(e.index, e.domain_index) for e in plan] == [
        (0, 0),
        (1, 1),
        (2, 2),
        (3, 3),
        (4, 4),
        (5, 0),
        (6, 0),
    ]
    assert all(type(c) is int for e in plan for c in e.classes)
    # asked for 2 per domain: b's 3 classes in 2, c's one class in 1
    plan = stream.experience_plan(doms, 12, 2, 4)
    assert [len(e.classes) for e in plan] == [6, 6, 2, 1, 1]
    four = stream.experience_plan([_dom("d", [0, 1, 2, 3])], 4, None, 0)
    assert [len(e.classes) for e in four] == [2, 2]


def test_experiences_order_test_rows_and_routed_pool():
    doms = [_dom("a", [0, 1, 2, 3]), _dom("b", [0, 1])]
    plan = [
        stream.ExperienceInfo(0, "a", 0, [2, 0]),
        stream.ExperienceInfo(1, "a", 1, [1]),
        stream.ExperienceInfo(2, "b", 0, [1]),
    ]
    hidden = {"a": np.array([0, 2, 3, 1]), "b": np.array([1, 1, 0, 0])}
    exps = list(stream.experiences(doms, plan, 9, hidden=hidden, routing="experience"))
    rng, ssl_rng = np.random.default_rng(9), np.random.default_rng([9, 1])
    # experience 0: the rows of classes 0 and 2 (0-2, 6-8) in the seed's order
    own = np.array([0, 1, 2, 6, 7, 8])
    assert exps[0].X[:, 0].tolist() == own[rng.permutation(6)].tolist()
    assert exps[0].y.tolist() == [v // 3 for v in exps[0].X[:, 0].tolist()]
    assert exps[1].X[:, 0].tolist() == np.array([3, 4, 5])[rng.permutation(3)].tolist()
    rows0 = np.array([0, 1])[ssl_rng.permutation(2)]
    assert exps[0].unlabeled[:, 0].tolist() == (rows0 + 1000).tolist()
    assert exps[0].unlabeled_hidden.tolist() == hidden["a"][rows0].tolist()
    assert exps[1].unlabeled_hidden.tolist() == [1]
    # test rows: per domain so far, the classes learned so far in it
    assert list(exps[1].test) == ["a"] and list(exps[2].test) == ["a", "b"]
    assert sorted(exps[1].test["a"].y.tolist()) == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert exps[1].test["a"].experiences == plan[:2]
    assert exps[2].test["b"].y.tolist() == [1, 1, 1]
    np.testing.assert_array_equal(exps[2].test["b"].X[:, 0], [-3, -4, -5])
    assert [e.index for e in exps] == [0, 1, 2] and exps[2].domain == "b"
    assert exps[0].classes == [2, 0]
    assert exps[2].as_dict() == {"index": 2, "domain": "b", "domain_index": 0, "classes": [1]}
    exps[2].as_dict()["classes"] = "changed"
    assert exps[2].info.classes == [1]
    # the default routing is the whole pool, in the order of generator [seed, 1]
    pooled = list(stream.experiences(doms, plan, 9, hidden=hidden))
    ssl_rng = np.random.default_rng([9, 1])
    for e in pooled:
        assert e.unlabeled[:, 0].tolist() == (ssl_rng.permutation(4) + 1000).tolist()
    mixed = list(stream.experiences(doms, plan, 9, hidden=hidden, routing="mixed"))
    assert len(mixed[1].unlabeled) == 1  # one own row (class 1), round(1 / 3) = 0 others
    # without hidden labels: no pool, the same labelled order
    plain = list(stream.experiences(doms, plan, 9))
    assert all(e.unlabeled is None and e.unlabeled_hidden is None for e in plain)
    assert [e.X.tolist() for e in plain] == [e.X.tolist() for e in exps]
