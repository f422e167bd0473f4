"""Split carving, the experience plan and the Avalanche stream."""

from __future__ import annotations

import numpy as np

from clfusion.stream import DomainFeatures, assign_splits, avalanche_benchmark, experience_plan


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


def test_stream_is_an_avalanche_scenario():
    doms = _domains()
    plan = experience_plan(doms, 10, 5, seed=0)
    scenario = avalanche_benchmark(doms, plan)  # imports Avalanche through clfusion._compat
    from avalanche.benchmarks.scenarios.generic_scenario import CLScenario

    assert isinstance(scenario, CLScenario)
    exps = list(scenario.train_stream)
    assert len(exps) == len(plan)
    for exp, info in zip(exps, plan, strict=True):
        assert exp.domain == info.domain
        targets = {int(exp.dataset[i][1]) for i in range(len(exp.dataset))}
        assert targets == set(info.classes)
