"""The shared fused-feature network: fusion, growth, seeding, and the strategies' state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from clfusion_strategies.common.fusion_net import FusionNet
from clfusion_strategies.joint_frozen import JointFrozen
from clfusion_strategies.naive_add import NaiveAdd
from clfusion_strategies.naive_concat import NaiveConcat

from clfusion.core.errors import DataError, UsageError
from clfusion.core.strategy import load_strategy


def _data(rng, n, dim, classes):
    y = np.repeat(classes, n)
    centers = {c: rng.standard_normal(dim) * 3 for c in classes}
    X = np.stack([centers[c] + rng.standard_normal(dim) for c in y]).astype(np.float32)
    return X, y


def test_concat_grows_keeping_what_it_learned():
    rng = np.random.default_rng(0)
    net = FusionNet("concat", hidden=16, seed=0)
    Xa, ya = _data(rng, 10, 5, [0, 1])
    net.fit([({"a": Xa}, ya)], epochs=3, lr=1e-2, minibatch=8)
    before_w = net.first.weight.detach().clone()
    before_logits = net.logits({"a": Xa})
    net.add_domain("b", 3)
    assert net.first.in_features == 8
    assert torch.equal(net.first.weight[:, :5], before_w)
    # the new slot is zero for a sample of "a", so its scores are exactly as before
    assert np.allclose(net.logits({"a": Xa}), before_logits)
    # the fused input is [slot_a | slot_b] with zeros for the absent slot
    fused = net.fuse({"b": torch.ones(2, 3)})
    assert torch.equal(fused, torch.tensor([[0.0] * 5 + [1.0] * 3] * 2))
    net.add_classes([1, 7])
    assert net.classes == [0, 1, 7] and net.head.out_features == 3
    with pytest.raises(DataError, match="learned with 5"):
        net.add_domain("a", 4)


def test_add_is_the_mean_of_the_present_projections():
    net = FusionNet("add", hidden=8, common=4, seed=0)
    net.add_domain("a", 3)
    net.add_domain("b", 2)
    xa, xb = torch.randn(5, 3), torch.randn(5, 2)
    both = net.fuse({"a": xa, "b": xb})
    assert torch.allclose(both, (net.proj["a"](xa) + net.proj["b"](xb)) / 2)
    assert torch.allclose(net.fuse({"a": xa}), net.proj["a"](xa))
    with pytest.raises(UsageError, match="fusion must be"):
        FusionNet("mean")


def test_seed_fixes_initialisation_and_training():
    rng = np.random.default_rng(0)
    X, y = _data(rng, 8, 4, [0, 1, 2])
    outs = []
    for seed in (3, 3, 4):
        net = FusionNet("concat", hidden=8, seed=seed)
        net.fit([({"a": X}, y)], epochs=2, lr=1e-2, minibatch=5)
        outs.append(net.logits({"a": X}))
    assert np.array_equal(outs[0], outs[1])
    assert not np.allclose(outs[0], outs[2])


def test_slotwise_replay_scores_its_domain_and_round_trips(tmp_path):
    rng = np.random.default_rng(1)
    model = JointFrozen(hidden=16, epochs=20, seed=0)
    Xa, ya = _data(rng, 12, 6, [0, 1])
    model.partial_fit(Xa[::2], ya[::2], "a")
    model.partial_fit(Xa[1::2], ya[1::2], "a")
    model.end_experience("a")
    assert model.buffer_ == {}
    Xb, yb = _data(rng, 12, 4, [2])
    Xb2, yb2 = _data(rng, 12, 4, [3])
    model.partial_fit(np.vstack([Xb, Xb2]), np.concatenate([yb, yb2]), "b")
    model.end_experience("b")
    scores = model.decision_function(Xb, "b")
    assert model.classes_.tolist() == [0, 1, 2, 3]
    # classes never seen in "b" score -inf there
    assert np.isinf(scores[:, :2]).all() and np.isfinite(scores[:, 2:]).all()
    assert (model.predict(Xb, "b") == 2).mean() > 0.8
    model.save(tmp_path / "m.safetensors")
    loaded = load_strategy(tmp_path / "m.safetensors", {JointFrozen.name: JointFrozen})
    for dom, X in (("a", Xa), ("b", Xb)):
        assert np.allclose(loaded.decision_function(X, dom), model.decision_function(X, dom))
    # the replay bound keeps every training row, and counts it as memory
    assert sum(len(y) for _, y in loaded.store_.values()) == 48
    assert model.memory_bytes() > Xa.nbytes + Xb.nbytes


@pytest.mark.parametrize("cls", [NaiveConcat, NaiveAdd])
def test_naive_baselines_learn_fused_rows_and_round_trip(cls, tmp_path):
    rng = np.random.default_rng(1)
    model = cls(hidden=16, epochs=30, seed=0)
    with pytest.raises(UsageError, match="set_fused_layout"):
        model.partial_fit(np.zeros((2, 9)), np.array([0, 1]), "a")
    model.set_fused_layout({"a": 6, "b": 3})
    Xa, y = _data(rng, 12, 6, [0, 1, 2])
    Xb, _ = _data(rng, 12, 3, [0, 1, 2])
    fused = np.hstack([Xa, Xb])
    model.partial_fit(fused[y < 2], y[y < 2], "a")
    model.end_experience("a")
    model.partial_fit(fused[y == 2], y[y == 2], "b")
    model.end_experience("b")
    # one network, both slots filled by every row
    assert model.net_.slots == {"a": 6, "b": 3}
    with pytest.raises(DataError, match="learned with 9"):
        model.decision_function(Xa, "a")
    assert (model.predict(fused[y == 2], "b") == 2).all()
    model.save(tmp_path / "m.safetensors")
    loaded = load_strategy(tmp_path / "m.safetensors", {cls.name: cls})
    assert loaded.layout_ == {"a": 6, "b": 3}
    for dom in ("a", "b"):
        before = model.decision_function(fused, dom)
        assert np.allclose(loaded.decision_function(fused, dom), before)


def test_bad_parameters_are_usage_errors():
    with pytest.raises(UsageError, match="epochs must be"):
        NaiveConcat(epochs=0)
    with pytest.raises(UsageError, match="lr must be"):
        NaiveAdd(lr=-1)
    with pytest.raises(UsageError, match="not been learned"):
        JointFrozen().decision_function(np.zeros((1, 2)), "a")
