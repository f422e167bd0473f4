"""Split carving, the experience plan and the numpy stream."""

from __future__ import annotations

import numpy as np

from clfusion.experiment.stream import DomainFeatures, assign_splits, experience_plan, experiences


def test_carving_is_stratified_and_keeps_groups_whole():
    labels = np.repeat(np.arange(4), 30)
    groups = np.array([f"obj{c}-{i % 6}" for c, i in zip(labels, range(120), strict=True)])
    splits, notes = assign_splits(labels, groups, np.array([""] * 120))
    assert {"pretrain", "train", "test"} == set(splits)
    assert any("carved" in n for n in notes)
    for a, b in (("pretrain", "train"), ("pretrain", "test"), ("train", "test")):
        assert not set(groups[splits == a]) & set(groups[splits == b])
    for c in range(4):  # every class is on every side
        assert {"pretrain", "train", "test"} == set(splits[labels == c])


def _fractions(labels, splits):
    """Per class: (rows, pretrain rows, test rows, train rows)."""
    out = {}
    for c in np.unique(labels):
        own = splits[labels == c]
        out[int(c)] = (len(own), *(int((own == s).sum()) for s in ("pretrain", "test", "train")))
    return out


def test_fractions_per_class_without_groups():
    """Every row its own group: per class 20% pre-training, then 25% of the rest test (the
    fractions docs/stream.md states, written out so a changed constant fails here), to
    within a row (the folds of a stratified split differ by at most one row a class)."""
    labels = np.repeat(np.arange(5), [40, 50, 60, 75, 100])  # uneven classes
    splits, notes = assign_splits(labels, np.array([""] * len(labels)), np.array([""] * 325))
    assert set(splits) == {"pretrain", "train", "test"}
    for c, (n, pre, test, train) in _fractions(labels, splits).items():
        assert abs(pre - 0.2 * n) <= 1, (c, n, pre)
        rest = n - pre
        assert abs(test - 0.25 * rest) <= 1, (c, rest, test)
        assert train == rest - test and train > 2 * test  # train is the larger side
    pre, test = int((splits == "pretrain").sum()), int((splits == "test").sum())
    assert notes == [
        f"no pretrain rows: carved {pre} of 325 undeclared rows (20%, by group where groups "
        "exist) for pre-training",
        f"split {325 - pre} undeclared rows into {325 - pre - test} train and {test} test "
        "(25% test, by group where groups exist)",
    ]
    # the split seed, not the stream seed, fixes the carving
    again, _ = assign_splits(labels, np.array([""] * len(labels)), np.array([""] * 325))
    np.testing.assert_array_equal(again, splits)


def test_fractions_per_class_and_whole_groups_with_groups():
    """Groups of 4 rows (20 objects a class): a group is on one side only, and each class's
    fractions are those of whole groups, within one group of the target."""
    labels = np.repeat(np.arange(3), 80)
    groups = np.array([f"c{c}-obj{i // 4}" for c, i in zip(labels, range(240), strict=True)])
    splits, _ = assign_splits(labels, groups, np.array([""] * 240))
    for g in np.unique(groups):
        assert len(set(splits[groups == g])) == 1, g  # no object on two sides
    for c, (n, pre, test, train) in _fractions(labels, splits).items():
        assert pre % 4 == 0 and test % 4 == 0
        assert abs(pre - 0.2 * n) <= 4, (c, pre)
        assert abs(test - 0.25 * (n - pre)) <= 4, (c, test)
        assert train == n - pre - test and train > test
    # declared rows are kept: only the undeclared ones are split, with the same fractions
    declared = np.where(groups == "c0-obj0", "test", "")
    kept, notes = assign_splits(labels, groups, declared)
    assert (kept[groups == "c0-obj0"] == "test").all()
    assert "carved" in notes[0] and "of 236 undeclared rows" in notes[0]


def test_declared_splits_are_kept_and_identity_domains_get_no_pretrain():
    labels = np.repeat(np.arange(2), 10)
    declared = np.array(["test"] * 4 + [""] * 16)
    splits, _ = assign_splits(labels, np.array([""] * 20), declared, needs_pretrain=False)
    assert (splits[:4] == "test").all()
    assert "pretrain" not in splits
    # declared pretrain rows stop any carving
    declared = np.array(["pretrain"] * 4 + [""] * 16)
    splits, notes = assign_splits(labels, np.array([""] * 20), declared)
    assert (splits == "pretrain").sum() == 4 and not any("carved" in n for n in notes)


def _domains():
    rng = np.random.default_rng(0)

    def dom(name, classes):
        y = np.repeat(classes, 5)
        return DomainFeatures(
            name,
            {
                "train": rng.normal(size=(len(y), 3)).astype("float32"),
                "test": rng.normal(size=(len(y), 3)).astype("float32"),
            },
            {"train": y, "test": y},
            {"train": np.array([""] * len(y)), "test": np.array([""] * len(y))},
            np.array(classes),
        )

    return [dom("vision", list(range(10))), dom("audio", [0, 1, 2, 3, 4, 5, 6, 7])]


def test_plan_same_order_in_every_domain_and_seeded():
    doms = _domains()
    plan = experience_plan(doms, 10, 5, seed=1)
    vision = [c for e in plan if e.domain == "vision" for c in e.classes]
    audio = [c for e in plan if e.domain == "audio" for c in e.classes]
    assert sorted(vision) == list(range(10)) and len([e for e in plan if e.domain == "vision"]) == 5
    assert [c for c in vision if c in audio] == audio  # same relative order
    assert [e.index for e in plan] == list(range(len(plan)))
    assert plan[0].domain == "vision" and plan[-1].domain == "audio"
    assert experience_plan(doms, 10, 5, seed=1) == plan
    assert experience_plan(doms, 10, 5, seed=2) != plan


def test_classes_per_experience_gives_that_many_classes_in_the_same_order():
    doms = _domains()
    auto = experience_plan(doms, 10, None, seed=1)
    plan = experience_plan(doms, 10, None, seed=1, classes_per_experience=2)
    vision = [e.classes for e in plan if e.domain == "vision"]
    audio = [e.classes for e in plan if e.domain == "audio"]
    assert [len(c) for c in vision] == [2] * 5 and [len(c) for c in audio] == [2] * 4
    # the same class order as the default plan: only the cut differs
    assert sum(vision, []) == [c for e in auto if e.domain == "vision" for c in e.classes]
    # no cap at 5 experiences, and a last, smaller experience where the classes do not divide
    ones = experience_plan(doms, 10, None, seed=1, classes_per_experience=1)
    assert len([e for e in ones if e.domain == "vision"]) == 10
    threes = experience_plan(doms, 10, None, seed=1, classes_per_experience=3)
    assert [len(e.classes) for e in threes if e.domain == "vision"] == [3, 3, 3, 1]
    assert [e.index for e in threes] == list(range(len(threes)))


def test_stream_yields_numpy_experiences_with_the_test_rows_seen_so_far():
    doms = _domains()
    plan = experience_plan(doms, 10, 5, seed=0)
    exps = list(experiences(doms, plan, seed=0))
    assert [e.info for e in exps] == plan
    for exp in exps:
        dom = next(d for d in doms if d.name == exp.domain)
        assert isinstance(exp.X, np.ndarray) and exp.unlabeled is None
        own = dom.y["train"][np.isin(dom.y["train"], exp.classes)]
        assert sorted(exp.y.tolist()) == sorted(own.tolist())
        seen = plan[: exp.index + 1]
        assert list(exp.test) == list(dict.fromkeys(e.domain for e in seen))
        for name, rows in exp.test.items():
            learned = [c for e in seen if e.domain == name for c in e.classes]
            assert set(rows.y.tolist()) == set(learned)
            assert [e.domain for e in rows.experiences] == [name] * len(rows.experiences)
    # the training order is the seed's: the same seed gives the same rows in the same order
    again = list(experiences(doms, plan, seed=0))
    assert all(np.array_equal(a.y, b.y) for a, b in zip(exps, again, strict=True))


def test_carving_classes_of_fewer_rows_than_folds():
    """Three rows a class, fewer than the folds of a 25% (4 folds) or 20% (5 folds) carving:
    fewer, larger folds (the nearest fractions whole rows allow), not an error from
    scikit-learn's splitter."""
    labels = np.repeat(np.arange(4), 3)
    empty = np.array([""] * 12)
    splits, _ = assign_splits(labels, empty, empty, needs_pretrain=False)
    for c in range(4):  # a third test
        assert sorted(splits[labels == c]) == ["test", "train", "train"]
    splits, _ = assign_splits(labels, empty, empty)
    for c in range(4):  # a third pre-trains, then half of the other two is test
        assert sorted(splits[labels == c]) == ["pretrain", "test", "train"]
