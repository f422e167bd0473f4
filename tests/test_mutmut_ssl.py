"""``clfusion.experiment.ssl`` unit by unit, on tiny hand-made inputs with hand-worked answers (the
gaps mutation testing found; tools/mutation.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clfusion.core.errors import ClfusionError, UsageError
from clfusion.experiment import ssl
from clfusion.experiment.ssl import SSLConfig
from clfusion.experiment.stream import DomainFeatures


def _message(call) -> str:
    with pytest.raises(UsageError) as info:
        call()
    return str(info.value)


def test_config_refusals_name_the_option_its_choices_and_the_value():
    assert _message(lambda: SSLConfig("half")) == (
        "--ssl must be one of none, random, unseen, got 'half'"
    )
    assert _message(lambda: SSLConfig("random", unlabeled="all")) == (
        "--unlabeled must be one of pool, experience, mixed, got 'all'"
    )
    for bad in (0.0, 1.0, -0.5, 1.5):
        msg = _message(lambda bad=bad: SSLConfig("random", labeled=bad))
        assert msg.startswith("--labeled is the fraction of training rows that keep their labels")
        assert msg.endswith(f"must be between 0 and 1 (exclusive), got {bad!r}")
    for good in (1e-9, 0.5, 1 - 1e-9):
        assert SSLConfig("random", labeled=good).labeled == good
    assert SSLConfig().protocol == "none" and SSLConfig().labeled == 0.7
    assert SSLConfig().unlabeled == "pool" and SSLConfig().domains is None


def test_active_selected_and_as_dict():
    assert not SSLConfig("none").active and SSLConfig("random").active
    assert SSLConfig("unseen").active
    names = ["a", "b", "c"]
    assert SSLConfig("random").selected(names) == names
    assert SSLConfig("random").selected(names) is not names
    assert SSLConfig("random", domains=("c", "a")).selected(names) == ["a", "c"]
    assert _message(lambda: SSLConfig("random", domains=("a", "z", "y")).selected(names)) == (
        "--ssl-domains names unknown domain 'z' (domains: a, b, c)"
    )
    got = SSLConfig("random", 0.5, ("b",), "mixed").as_dict(names)
    assert got == {"protocol": "random", "labeled": 0.5, "domains": ["b"], "unlabeled": "mixed"}
    assert type(SSLConfig("random", 1 / 2).as_dict(names)["labeled"]) is float
    assert SSLConfig("none", domains=("b",)).as_dict(names)["domains"] == []


def test_parse_domains():
    assert ssl.parse_domains(None) is None
    assert ssl.parse_domains(" a, ,b ") == ("a", "b")
    assert ssl.parse_domains("a") == ("a",)
    assert _message(lambda: ssl.parse_domains(" , ")) == (
        "--ssl-domains needs at least one domain name"
    )


def test_check_groups_refuses_unseen_on_a_domain_without_groups_with_a_hint():
    has = {"a": False, "b": True, "c": True}
    names = list(has)
    ssl.check_groups(SSLConfig("random"), names, has)  # only unseen needs groups
    ssl.check_groups(SSLConfig("unseen", domains=("b",)), names, has)
    assert _message(lambda: ssl.check_groups(SSLConfig("unseen"), names, has)) == (
        "--ssl unseen needs groups (objects/speakers) but domain 'a' has none, so its "
        "unlabeled rows cannot come from unseen objects; choose domains with groups, e.g. "
        "--ssl-domains b,c"
    )
    none = {"a": False, "b": False}
    assert _message(lambda: ssl.check_groups(SSLConfig("unseen"), list(none), none)).endswith(
        "from unseen objects; no domain of this benchmark has groups; use --ssl random"
    )


def test_random_keeps_one_labeled_row_and_unseen_takes_groups_while_closer():
    # 2 rows at labeled 0.1: round(1.8) = 2 would unlabel both; one stays labeled
    mask = ssl.unlabeled_mask(np.array([0, 0]), np.array(["", ""]), "random", 0.1, 0)
    assert mask.tolist().count(True) == 1
    # groups of 1, 1 and 8 rows, target 3 unlabeled: whatever the order, the two small groups
    # each bring the count closer, the big one never does (and one group must stay labeled)
    labels = np.zeros(10, dtype=int)
    groups = np.array(["s"] + ["big"] * 8 + ["t"])
    for seed in range(6):
        mask = ssl.unlabeled_mask(labels, groups, "unseen", 0.7, seed)
        assert mask.tolist() == [True] + [False] * 8 + [True]
    # ungrouped rows are their own groups: 4 singletons, target 0.5 * 4 = 2
    mask = ssl.unlabeled_mask(np.zeros(4, int), np.array([""] * 4), "unseen", 0.5, 3)
    assert mask.sum() == 2
    # two groups of 4 at target 0.25 * 8 = 2 (exact): taking one overshoots as far as taking
    # none falls short, which is no closer, so none is taken
    two = np.repeat(["x", "y"], 4)
    for seed in range(3):
        assert not ssl.unlabeled_mask(np.zeros(8, int), two, "unseen", 0.75, seed).any()
    # three groups of 4 at labeled 0.1 (target 10.8): two are taken, never the third
    mask = ssl.unlabeled_mask(np.zeros(12, int), np.repeat(["x", "y", "z"], 4), "unseen", 0.1, 0)
    assert mask.sum() == 8


def _reference_unseen(labels, groups, labeled, seed):
    """The documented rule, written out: per class, group names sorted (a row without a
    group is the group NUL + "row" + its index, before every real name), taken in the order
    of the seeded permutation while each brings the count closer to the target."""
    rng = np.random.default_rng(seed)
    names_of = [g if g else "\x00row" + str(i) for i, g in enumerate(groups)]
    mask = np.zeros(len(labels), dtype=bool)
    for c in sorted(set(labels.tolist())):
        rows = [i for i in range(len(labels)) if labels[i] == c]
        names = sorted({names_of[i] for i in rows})
        sizes = [sum(names_of[i] == n for i in rows) for n in names]
        target, taken, count = (1 - labeled) * len(rows), [], 0
        for i in rng.permutation(len(names)):
            if len(taken) == len(names) - 1:
                break
            if abs(count + sizes[i] - target) < abs(count - target):
                taken.append(names[i])
                count += sizes[i]
        for i in rows:
            mask[i] = names_of[i] in taken
    return mask


def test_unseen_with_ungrouped_rows_sorts_them_before_every_group_name():
    labels = np.zeros(9, dtype=int)
    groups = np.array(["", "A", "A", "", "Zed", "Zed", "Zed", "", "b"])
    for seed in range(8):
        got = ssl.unlabeled_mask(labels, groups, "unseen", 0.6, seed)
        np.testing.assert_array_equal(got, _reference_unseen(labels, groups, 0.6, seed))


def _domain(name: str, n_declared: int) -> DomainFeatures:
    y_train = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    X = {
        "train": np.arange(8, dtype=float)[:, None],
        "test": np.array([[100.0]]),
        "unlabeled": np.full((n_declared, 1), -7.0),
    }
    y = {"train": y_train, "test": np.array([1]), "unlabeled": np.full(n_declared, -1)}
    groups = {
        "train": np.array([f"g{i}" for i in range(8)]),
        "test": np.array(["t"]),
        "unlabeled": np.array(["u"] * n_declared),
    }
    return DomainFeatures(name, X, y, groups, np.array([0, 1]))


@pytest.mark.parametrize("declared", [0, 2])
def test_apply_moves_the_masked_train_rows_behind_the_declared_ones(declared):
    a, b = _domain("a", 1), _domain("b", declared)
    out, hidden = ssl.apply([a, b], SSLConfig("random", 0.75, ("b",)), seed=4)
    assert out[0] is a and hidden[0].tolist() == [-1]
    assert hidden[0].dtype == np.int64
    # the second domain's rows lose their labels by the mask of seed [4, 1]: one per class
    move = ssl.unlabeled_mask(b.y["train"], b.groups["train"], "random", 0.75, [4, 1])
    assert move.sum() == 2
    got = out[1]
    assert got.name == "b" and got.classes.tolist() == [0, 1]
    np.testing.assert_array_equal(got.X["train"], b.X["train"][~move])
    np.testing.assert_array_equal(got.y["train"], b.y["train"][~move])
    np.testing.assert_array_equal(got.groups["train"], b.groups["train"][~move])
    assert got.X["test"] is b.X["test"] and got.y["test"] is b.y["test"]
    assert got.groups["test"] is b.groups["test"]
    moved = np.flatnonzero(move)
    np.testing.assert_array_equal(
        got.X["unlabeled"][:, 0], [-7.0] * declared + moved.astype(float).tolist()
    )
    assert got.y["unlabeled"].tolist() == [-1] * declared + b.y["train"][move].tolist()
    assert got.groups["unlabeled"].tolist() == ["u"] * declared + [f"g{i}" for i in moved]
    assert hidden[1].tolist() == [-1] * declared + b.y["train"][move].tolist()
    # nothing active: every domain unchanged
    out, hidden = ssl.apply([a, b], SSLConfig("none"), seed=4)
    assert out == [a, b] and [h.tolist() for h in hidden] == [[-1], [-1] * declared]


def test_apply_unseen_takes_the_domains_groups():
    a = _domain("a", 0)
    a.groups["train"][:] = np.array(["p", "p", "q", "q", "r", "r", "s", "s"])
    out, hidden = ssl.apply([a], SSLConfig("unseen", 0.5), seed=2)
    move = ssl.unlabeled_mask(a.y["train"], a.groups["train"], "unseen", 0.5, [2, 0])
    halves = ([True, True, False, False], [False, False, True, True])
    assert move[:4].tolist() in halves and move[4:].tolist() in halves  # a group per class
    assert out[0].groups["unlabeled"].tolist() == a.groups["train"][move].tolist()


def test_apply_checks_groups_first():
    a = _domain("a", 0)
    a.groups["train"][:] = ""
    with pytest.raises(UsageError, match="domain 'a' has none"):
        ssl.apply([a], SSLConfig("unseen"), seed=0)


def test_route_pool_experience_and_mixed():
    hidden = np.array([2, 0, 1, 0, 2, 1, 0, 3])
    pool = ssl.route(hidden, [0], "pool", np.random.default_rng(5))
    assert pool.tolist() == np.random.default_rng(5).permutation(8).tolist()
    exp = ssl.route(hidden, [0, 3], "experience", np.random.default_rng(5))
    assert sorted(exp.tolist()) == [1, 3, 6, 7]
    own = np.flatnonzero(np.isin(hidden, [0, 3]))
    assert exp.tolist() == own[np.random.default_rng(5).permutation(4)].tolist()
    # mixed: 4 own rows, round(4 * 0.25 / 0.75) = round(1.33) = 1 other row
    mixed = ssl.route(hidden, [0, 3], "mixed", np.random.default_rng(5))
    assert len(mixed) == 5 and set(own) <= set(mixed.tolist()) and len(set(mixed)) == 5
    # 20 own rows: round(6.67) = 7 others of 30 (int() would give 6)
    many = np.array([0] * 20 + [1] * 30)
    mixed = ssl.route(many, [0], "mixed", np.random.default_rng(1))
    assert len(mixed) == 27 and len(set(mixed.tolist())) == 27
    assert (mixed < 20).sum() == 20
    assert mixed.tolist() != sorted(mixed.tolist())  # offered in a seeded order
    # fewer others than wanted: all of them
    few = np.array([0] * 20 + [1] * 3)
    assert sorted(ssl.route(few, [0], "mixed", np.random.default_rng(1)).tolist()) == list(
        range(23)
    )


def test_score_counts_accepted_and_right():
    assert ssl.score(np.array([-1, 2, 3, 0, -1]), np.array([0, 2, 1, 0, 3])) == (3, 2)
    assert ssl.score(np.array([-1]), np.array([0])) == (0, 0)
    kinds = ssl.score(np.array([0]), np.array([0]))
    assert kinds == (1, 1) and all(type(v) is int for v in kinds)


class Labeller:
    name = "labeller"

    def __init__(self, answers):
        self.answers, self.seen = list(answers), []

    def partial_fit_unlabeled(self, X, domain):
        self.seen.append((X[:, 0].tolist(), domain))
        return self.answers.pop(0)


def test_offer_unlabeled_in_batches_and_counts():
    X = np.arange(6, dtype=float)[:, None] * 10
    hidden = np.array([0, 1, 2, 0, 1, 2])
    rows = np.array([5, 3, 1, 0, 2])
    who = Labeller([np.array([2, -1]), np.array([1, 1]), np.array([2])])
    got = ssl.offer_unlabeled(who, X, rows, hidden, "dom", 2)
    assert who.seen == [([50.0, 30.0], "dom"), ([10.0, 0.0], "dom"), ([20.0], "dom")]
    assert got == {"offered": 5, "accepted": 4, "correct": 3}
    assert ssl.offer_unlabeled(Labeller([]), X, rows[:0], hidden, "dom", 2) == {
        "offered": 0,
        "accepted": 0,
        "correct": 0,
    }


@pytest.mark.parametrize("answer", [np.array([1.0, 2.0]), np.array([1]), np.array([[1, 2]])])
def test_offer_unlabeled_refuses_anything_but_one_integer_per_row(answer):
    X = np.zeros((2, 1))
    with pytest.raises(ClfusionError) as info:
        ssl.offer_unlabeled(Labeller([answer]), X, np.array([0, 1]), np.array([0, 0]), "d", 4)
    assert str(info.value) == (
        "strategy 'labeller': partial_fit_unlabeled must return 2 integer pseudo-labels "
        f"(-1 = rejected), got {answer.dtype} array of shape {answer.shape}"
    )


def test_offer_unlabeled_names_a_nameless_strategy_with_a_question_mark():
    class Nameless:
        def partial_fit_unlabeled(self, X, domain):
            return np.zeros(len(X))

    with pytest.raises(ClfusionError, match=r"^strategy '\?': "):
        ssl.offer_unlabeled(Nameless(), np.zeros((1, 1)), np.array([0]), np.array([0]), "d", 1)


PER_EXP = [
    {"offered": 10, "accepted": 4, "correct": 3},
    {"offered": 6, "accepted": 0, "correct": 0},
]


def test_seed_record_totals_and_percentages():
    rec = ssl.seed_record(SSLConfig("random", 0.7, None, "experience"), ["a"], PER_EXP)
    assert rec == {
        "protocol": "random",
        "labeled": 0.7,
        "domains": ["a"],
        "unlabeled": "experience",
        "per_experience": PER_EXP,
        "offered": 16,
        "accepted": 4,
        "correct": 3,
        "accepted_percent": 25.0,
        "pseudo_label_accuracy": 75.0,
    }
    empty = ssl.seed_record(SSLConfig("random"), ["a"], [])
    assert empty["offered"] == 0 and math.isnan(empty["accepted_percent"])
    assert math.isnan(empty["pseudo_label_accuracy"])


def test_summary_over_seeds():
    one = ssl.seed_record(SSLConfig("random", 0.7, None, "mixed"), ["a"], PER_EXP)
    two = ssl.seed_record(
        SSLConfig("random", 0.7, None, "mixed"),
        ["a"],
        [{"offered": 20, "accepted": 0, "correct": 0}],
    )
    got = ssl.summary([{"ssl": one}, {"no": "ssl"}, {"ssl": two}])
    # offered 16, 20: mean 18, sample std sqrt(8); accepted 4, 0; correct 3, 0; accepted
    # percent 25, 0; pseudo-label accuracy only of the seed that accepted rows: 75
    r8 = math.sqrt(8.0)
    assert got == {
        "protocol": "random",
        "labeled": 0.7,
        "domains": ["a"],
        "unlabeled": "mixed",
        "offered": {"mean": 18.0, "std": r8},
        "accepted": {"mean": 2.0, "std": r8},
        "correct": {"mean": 1.5, "std": math.sqrt(4.5)},
        "accepted_percent": {"mean": 12.5, "std": math.sqrt(312.5)},
        "pseudo_label_accuracy": {"mean": 75.0, "std": 0.0},
        "pooled_pseudo_label_accuracy": 75.0,
    }
    assert ssl.summary([{"x": 1}]) == {"protocol": "none"}
    old = dict(two)
    del old["unlabeled"]  # results written before --unlabeled existed
    none_accepted = ssl.summary([{"ssl": old}])
    assert none_accepted["unlabeled"] == "pool"
    assert list(none_accepted["pseudo_label_accuracy"]) == ["mean", "std"]
    assert all(math.isnan(v) for v in none_accepted["pseudo_label_accuracy"].values())
    assert math.isnan(none_accepted["pooled_pseudo_label_accuracy"])
