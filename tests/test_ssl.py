"""The semi-supervised protocols: split sizes, no object on both sides in ``unseen``, the
routing of unlabeled rows to experiences (``pool`` never reads a hidden label), the runner's
unlabeled pass and its counts, and the CLI options."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.core.strategy import Strategy
from clfusion.experiment import ssl as ssl_module
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import prepare
from clfusion.experiment.ssl import MIXED_OTHER_SHARE, SSLConfig, apply, route, unlabeled_mask


def _labels_groups() -> tuple[np.ndarray, np.ndarray]:
    """4 classes x 5 groups of uneven sizes (3..7 rows), groups named as a class's objects."""
    labels, groups = [], []
    for c in range(4):
        for g in range(5):
            n = 3 + (c + g) % 5
            labels += [c] * n
            groups += [f"obj{g}"] * n
    return np.array(labels), np.array(groups)


@pytest.mark.parametrize("labeled", [0.7, 0.5, 0.9])
def test_random_unlabels_the_fraction_of_every_class(labeled):
    labels, groups = _labels_groups()
    for seed in range(3):
        mask = unlabeled_mask(labels, groups, "random", labeled, seed)
        for c in np.unique(labels):
            n = int((labels == c).sum())
            assert mask[labels == c].sum() == round((1 - labeled) * n)


def test_random_depends_on_the_seed_and_is_reproducible():
    labels, groups = _labels_groups()
    a = unlabeled_mask(labels, groups, "random", 0.7, 0)
    assert np.array_equal(a, unlabeled_mask(labels, groups, "random", 0.7, 0))
    assert not np.array_equal(a, unlabeled_mask(labels, groups, "random", 0.7, 1))


def test_unseen_takes_whole_groups_never_seen_labeled():
    labels, groups = _labels_groups()
    for seed in range(5):
        mask = unlabeled_mask(labels, groups, "unseen", 0.7, seed)
        for c in np.unique(labels):
            cls = labels == c
            unlabeled = set(groups[cls & mask])
            labeled = set(groups[cls & ~mask])
            assert unlabeled, "every class with several groups loses at least one"
            assert labeled, "every class keeps a labeled group"
            assert not unlabeled & labeled  # no object on both sides
            # about 30%: no other choice of whole groups would be closer by more than a group
            share = (cls & mask).sum() / cls.sum()
            assert 0.1 <= share <= 0.55


def test_unseen_class_with_one_group_stays_labeled_and_ungrouped_rows_are_singletons():
    labels = np.array([0] * 6 + [1] * 10)
    groups = np.array(["a"] * 6 + [""] * 10)
    mask = unlabeled_mask(labels, groups, "unseen", 0.7, 0)
    assert not mask[:6].any()
    assert mask[6:].sum() == 3


def _bench_prepared(npz):
    source = registry.lookup("benchmarks", "folder").build(npz)
    return prepare(source, {1, 2}, progress=False)


def test_apply_moves_train_rows_and_keeps_their_labels_hidden(digits_npz):
    prepared = _bench_prepared(digits_npz)
    domains = prepared.domains(1)
    out, hidden = apply(domains, SSLConfig("unseen", 0.7, ("voice",)), seed=0)
    pixels, voice = out
    assert pixels is domains[0] and len(hidden[0]) == 0  # not selected: untouched
    before = domains[1]
    assert len(voice.y["train"]) + len(voice.y["unlabeled"]) == len(before.y["train"])
    assert np.array_equal(voice.X["test"], before.X["test"])  # the test set never changes
    assert np.array_equal(hidden[1], voice.y["unlabeled"])
    # every moved row is a training row, with its label
    rows = {tuple(r): c for r, c in zip(before.X["train"], before.y["train"], strict=True)}
    assert all(rows[tuple(r)] == c for r, c in zip(voice.X["unlabeled"], hidden[1], strict=True))
    for c in range(10):
        seen = set(voice.groups["train"][voice.y["train"] == c])
        unseen = set(voice.groups["unlabeled"][hidden[1] == c])
        assert len(unseen) == 1 and not seen & unseen  # 1 of 4 speakers: 25%, the closest


def test_unseen_refuses_a_domain_without_groups(digits_npz):
    domains = _bench_prepared(digits_npz).domains(1)
    with pytest.raises(UsageError, match="domain 'pixels' has none.*--ssl-domains voice"):
        apply(domains, SSLConfig("unseen", 0.7), seed=0)
    with pytest.raises(UsageError, match="unknown domain 'audio'"):
        apply(domains, SSLConfig("random", 0.7, ("audio",)), seed=0)
    with pytest.raises(UsageError, match="between 0 and 1"):
        SSLConfig("random", 1.0)


class Oracle(Strategy):
    """Nearest class mean that records what it is offered; pseudo-labels every other row
    with class 0 so the counts are predictable."""

    name = "oracle-test"

    def __init__(self) -> None:
        self.sums: dict = {}
        self.offered: list[tuple[str, int]] = []
        self.labeled_rows = 0

    def partial_fit(self, X, y, domain):
        self.labeled_rows += len(y)
        for c in np.unique(y):
            s, n = self.sums.get((domain, int(c)), (0.0, 0))
            self.sums[(domain, int(c))] = (s + X[y == c].sum(0), n + int((y == c).sum()))
        return self

    def partial_fit_unlabeled(self, X, domain):
        self.offered.append((domain, len(X)))
        out = np.full(len(X), -1, dtype=np.int64)
        out[::2] = 0
        return out

    @property
    def classes_(self):
        return np.array(sorted({c for _, c in self.sums}))

    def decision_function(self, X, domain):
        out = np.full((len(X), len(self.classes_)), -np.inf)
        for j, c in enumerate(self.classes_):
            if (domain, c) in self.sums:
                s, n = self.sums[(domain, c)]
                out[:, j] = -np.linalg.norm(X - s / n, axis=1)
        return out

    def state_arrays(self):
        return {}

    def load_state_arrays(self, arrays):
        pass


def test_experience_routing_offers_each_experience_its_own_rows_and_counts(digits_npz):
    """The oracle routing (declared, not the default): exactly the experience's classes."""
    prepared = _bench_prepared(digits_npz)
    strategy = Oracle()
    config = SSLConfig("random", 0.7, unlabeled="experience")
    result = run_seed(strategy, prepared, 1, batch_size=8, progress=False, ssl=config)
    ssl = result["ssl"]
    assert ssl["protocol"] == "random" and ssl["domains"] == ["pixels", "voice"]
    assert ssl["unlabeled"] == "experience"
    train = {d.name: len(d.y["train"]) for d in prepared.domains(1)}
    # 24 pixel and 32 voice training rows per class: round(0.3 n) unlabeled per class
    assert strategy.labeled_rows == 10 * (24 - 7) + 10 * (32 - 10)
    assert ssl["offered"] == 10 * 7 + 10 * 10 == sum(train.values()) - strategy.labeled_rows
    assert all(size <= 8 for _, size in strategy.offered)
    # every other row of each batch is called class 0: right only in the experience holding 0
    assert ssl["accepted"] == sum(-(-n // 2) for _, n in strategy.offered)
    for exp, plan in zip(ssl["per_experience"], result["plan"], strict=True):
        per_class = 7 if plan["domain"] == "pixels" else 10
        assert exp["offered"] == per_class * len(plan["classes"])
        if 0 not in plan["classes"]:
            assert exp["correct"] == 0
        assert exp["unknown"] == 0  # only rows of the experience's own, known, classes
    assert 0 < ssl["correct"] < ssl["accepted"]
    assert ssl["pseudo_label_accuracy"] == pytest.approx(100 * ssl["correct"] / ssl["accepted"])


def test_pool_offers_the_whole_pool_at_every_experience(digits_npz):
    """The default (the authors'): each experience sees every unlabeled row of its domain."""
    prepared = _bench_prepared(digits_npz)
    strategy = Oracle()
    result = run_seed(strategy, prepared, 1, progress=False, ssl=SSLConfig("random", 0.7))
    assert result["ssl"]["unlabeled"] == "pool"
    pool = {"pixels": 10 * 7, "voice": 10 * 10}
    for exp in result["ssl"]["per_experience"]:
        assert exp["offered"] == pool[exp["domain"]]
    # the accepted rows of classes not learned yet in the domain are counted: some while
    # classes are still to come, none once every class of the domain has been learned
    plans = {p["index"]: p for p in result["plan"]}
    for exp in result["ssl"]["per_experience"]:
        later = [p for p in result["plan"] if p["domain"] == exp["domain"]]
        learned = {c for p in later if p["index"] <= exp["index"] for c in p["classes"]}
        assert (exp["unknown"] > 0) == (len(learned) < 10), (plans[exp["index"]], exp)
        assert exp["unknown"] <= exp["accepted"] - exp["correct"]
    assert result["ssl"]["unknown"] == sum(e["unknown"] for e in result["ssl"]["per_experience"])


def _permuted_hidden(monkeypatch, seed: int = 5) -> None:
    """Make ``ssl.apply`` return the hidden labels shuffled within each domain."""
    real = ssl_module.apply

    def shuffled(domains, config, seed_):
        out, hidden = real(domains, config, seed_)
        rng = np.random.default_rng(seed)
        return out, [h[rng.permutation(len(h))] for h in hidden]

    monkeypatch.setattr("clfusion.experiment.loop.ssl_split", shuffled)


@pytest.mark.parametrize("routing", ["pool", "experience"])
def test_only_the_oracle_routing_reads_hidden_labels(digits_npz, monkeypatch, routing):
    """Under ``pool`` the hidden labels can be anything: learning, accuracy and acceptance are
    bit-identical, only the count of right pseudo-labels (scoring) changes. Under
    ``experience`` the same shuffle changes what is learned, so the check can fail."""
    prepared = _bench_prepared(digits_npz)
    exfecam = registry.lookup("strategies", "exfecam")
    config = SSLConfig("random", 0.7, unlabeled=routing)
    true = run_seed(exfecam(threshold=0.9), prepared, 0, progress=False, ssl=config)
    _permuted_hidden(monkeypatch)
    fake = run_seed(exfecam(threshold=0.9), prepared, 0, progress=False, ssl=config)
    assert true["ssl"]["accepted"] > 0
    same = true["matrix"] == fake["matrix"] and true["ssl"]["accepted"] == fake["ssl"]["accepted"]
    assert same is (routing == "pool")
    assert true["ssl"]["correct"] != fake["ssl"]["correct"]


def test_mixed_routing_adds_the_documented_share_of_other_classes():
    hidden = np.repeat(np.arange(6), 20)  # 6 classes x 20 unlabeled rows
    rng = np.random.default_rng(0)
    rows = route(hidden, [1, 4], "mixed", rng)
    assert len(set(rows.tolist())) == len(rows)
    own = np.isin(hidden[rows], [1, 4])
    assert own.sum() == 40  # every own row
    assert (~own).sum() / len(rows) == pytest.approx(MIXED_OTHER_SHARE, abs=0.01)
    assert set(route(hidden, [1, 4], "experience", rng).tolist()) == set(
        np.flatnonzero(np.isin(hidden, [1, 4])).tolist()
    )
    assert sorted(route(hidden, [1, 4], "pool", rng).tolist()) == list(range(len(hidden)))


def test_default_strategy_rejects_all_and_labeled_only_is_unchanged(digits_npz):
    """A strategy without pseudo-labelling learns the same from --ssl random as from the
    labeled rows alone: the unlabeled pass draws from its own random stream."""
    prepared = _bench_prepared(digits_npz)
    fecam = registry.lookup("strategies", "fecam")
    with_ssl = run_seed(fecam(), prepared, 0, progress=False, ssl=SSLConfig("random", 0.7))
    assert with_ssl["ssl"]["accepted"] == 0 and with_ssl["ssl"]["offered"] > 0
    exfecam = registry.lookup("strategies", "exfecam")
    off = run_seed(
        exfecam(buffer_per_class=0, mode="paper"),
        prepared,
        0,
        progress=False,
        ssl=SSLConfig("random", 0.7),
    )
    assert off["ssl"]["accepted"] == 0
    on = run_seed(exfecam(mode="paper"), prepared, 0, progress=False, ssl=SSLConfig("random", 0.7))
    assert on["ssl"]["accepted"] > 0 and on["A_D"] != off["A_D"]


def test_bench_ssl_writes_results_and_table(digits_npz, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(
        [
            "bench",
            "--strategy",
            "exfecam",
            "--data",
            str(digits_npz),
            "--seeds",
            "2",
            "--quiet",
            "--ssl",
            "unseen",
            "--ssl-domains",
            "voice",
            "--labeled",
            "0.75",
            "--out",
            str(out),
        ]
    )
    stdout, err = capsys.readouterr()
    assert code == 0, err
    result = json.loads((out / "results.json").read_text())
    for key in ("A_D", "A_T", "a_t", "final", "fused", "forgetting", "memory_bytes", "per_seed"):
        assert key in result  # the keys results.json always had
    ssl = result["ssl"]
    assert ssl["protocol"] == "unseen" and ssl["labeled"] == 0.75 and ssl["domains"] == ["voice"]
    # pool: one speaker (8 takes) of each of the 10 digits, offered at each of 5 experiences
    assert ssl["offered"]["mean"] == 80 * 5 and ssl["unlabeled"] == "pool"
    for seed in result["per_seed"]:
        assert len(seed["ssl"]["per_experience"]) == 10
        assert sum(e["offered"] for e in seed["ssl"]["per_experience"][:5]) == 0  # pixels
    assert "pseudo-labels  accepted" in stdout and "voice:" in stdout


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--ssl", "unseen"], "domain 'pixels' has none"),
        (["--ssl", "sometimes"], "invalid choice"),
        (["--ssl", "random", "--labeled", "1.5"], "between 0 and 1"),
        (["--ssl-domains", "voice"], "need --ssl random or --ssl unseen"),
        (["--unlabeled", "experience"], "need --ssl random or --ssl unseen"),
        (["--ssl", "random", "--unlabeled", "all"], "invalid choice"),
        (["--ssl", "random", "--ssl-domains", "sonar"], "unknown domain 'sonar'"),
    ],
)
def test_bad_ssl_options_exit_2_with_one_line(digits_npz, capsys, argv, message):
    code = main(["bench", "--strategy", "exfecam", "--data", str(digits_npz), "--quiet", *argv])
    _, err = capsys.readouterr()
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_av_digits_unseen_says_to_choose_the_audio_domain(capsys):
    """MNIST has no writer ids, FSDD has speakers: the error names the way out."""
    code = main(["bench", "--strategy", "exfecam", "--ssl", "unseen", "--quiet"])
    _, err = capsys.readouterr()
    assert code == 2 and "domain 'vision' has none" in err and "--ssl-domains audio" in err


def test_the_runner_counts_what_a_strategy_finally_learned():
    """A strategy that decides at the end of the experience which accepted rows it learns
    (``kept_pseudo_labels``): the record counts those, not what it first accepted."""
    from clfusion.experiment import loop
    from clfusion.experiment.stream import Experience, ExperienceInfo, TestRows

    class Keeper:
        def partial_fit(self, X, y, domain):
            return self

        def partial_fit_unlabeled(self, X, domain):
            return np.zeros(len(X), dtype=np.int64)  # every row accepted as class 0

        def end_experience(self, domain):
            pass

        def kept_pseudo_labels(self):
            return np.array([0, -1, 0, -1, -1, 1])  # rows 0 and 2 as 0, row 5 as 1

    info = ExperienceInfo(0, "d", 0, [0, 1])
    hidden = np.array([0, 0, 1, 1, 2, 1])
    test = {"d": TestRows(np.zeros((1, 2)), np.zeros(1, dtype=int), [info])}
    exp = Experience(info, np.zeros((2, 2)), np.array([0, 1]), test, np.zeros((6, 2)), hidden)
    (record,) = loop._learn(Keeper(), exp, batch_size=4)
    assert (record["offered"], record["accepted"], record["correct"]) == (6, 3, 2)
    assert record["unknown"] == 0
