"""joint, the paper's offline bound: each modality's extractor copied and fine-tuned end to end
on the prepared inputs; the runner hands it inputs and extractors; state round-trips."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from clfusion_strategies.joint import Joint

from clfusion.core import registry
from clfusion.core.errors import DataError, UsageError
from clfusion.core.strategy import load_strategy
from clfusion.experiment.extractor import Extractor
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.stream import DomainFeatures

SHAPE = (2, 40)  # two channels of 40 steps: small enough to train in a second


def _extractor() -> Extractor:
    torch.manual_seed(0)
    blocks, _ = registry.lookup("modalities", "tactile").build_network(SHAPE, 3)
    blocks.eval()
    return Extractor("tactile", blocks)


def _inputs(rng: np.random.Generator, n: int, classes: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Sine waves whose frequency is the class: easy to separate, not by any single value."""
    y = np.repeat(classes, n)
    t = np.linspace(0, 1, SHAPE[1])
    X = np.stack(
        [
            np.stack([np.sin(2 * np.pi * (1 + 2 * c) * t + rng.uniform(0, 6)) for _ in range(2)])
            for c in y
        ]
    ).astype(np.float32)
    return X + rng.normal(0, 0.1, X.shape).astype(np.float32), y


def _state(blocks) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in blocks.state_dict().items()}


def test_joint_fine_tunes_a_copy_and_round_trips(tmp_path, one_thread):
    rng = np.random.default_rng(0)
    extractor = _extractor()
    original = _state(extractor.blocks)
    model = Joint(hidden=16, epochs=10, minibatch=8, seed=0)
    X, y = _inputs(rng, 20, [0, 1])
    with pytest.raises(UsageError, match="set_extractors"):
        Joint().partial_fit(X, y, "a").end_experience("a")
    model.set_extractors({"a": extractor})
    model.partial_fit(X[::2], y[::2], "a")
    model.partial_fit(X[1::2], y[1::2], "a")
    model.end_experience("a")
    X2, y2 = _inputs(rng, 20, [2])
    model.partial_fit(X2, y2, "a")
    model.end_experience("a")
    tuned = model.nets_["a"].blocks.state_dict()
    assert model.nets_["a"].blocks is not extractor.blocks
    # the pre-trained extractor is untouched, its copy's weights moved
    assert all(torch.equal(extractor.blocks.state_dict()[k], v) for k, v in original.items())
    assert any(not torch.equal(tuned[k].float(), v.float()) for k, v in original.items())
    Xt, yt = _inputs(rng, 6, [0, 1, 2])
    assert (model.predict(Xt, "a") == yt).mean() > 0.7  # chance is 1/3
    assert model.memory_bytes() > X.nbytes + X2.nbytes  # the kept inputs are counted
    with pytest.raises(DataError, match="learned with"):
        model.decision_function(Xt[:, :1], "a")
    model.save(tmp_path / "joint.safetensors")
    loaded = load_strategy(tmp_path / "joint.safetensors", {Joint.name: Joint})
    assert np.allclose(loaded.decision_function(Xt, "a"), model.decision_function(Xt, "a"))
    assert sum(len(v) for _, v in loaded.store_.values()) == 60


def test_joint_is_seeded_and_leaves_the_global_generator_alone(one_thread):
    X, y = _inputs(np.random.default_rng(1), 6, [0, 1])
    outs = []
    for seed in (3, 3, 4):
        model = Joint(hidden=8, epochs=2, minibatch=4, seed=seed)
        model.set_extractors({"a": _extractor()})
        before = torch.random.get_rng_state()
        model.partial_fit(X, y, "a").end_experience("a")
        assert torch.equal(torch.random.get_rng_state(), before)
        outs.append(model.decision_function(X, "a"))
    assert np.array_equal(outs[0], outs[1]) and not np.allclose(outs[0], outs[2])


def test_bad_parameters_are_usage_errors():
    with pytest.raises(UsageError, match="epochs must be"):
        Joint(epochs=0)
    with pytest.raises(UsageError, match="lr must be"):
        Joint(lr=0)


def _domain(name: str, rng: np.random.Generator, *, inputs: bool) -> DomainFeatures:
    splits = {"train": _inputs(rng, 8, [0, 1, 2, 3]), "test": _inputs(rng, 4, [0, 1, 2, 3])}
    X = {s: v[0].reshape(len(v[0]), -1)[:, :4] for s, v in splits.items()}
    y = {s: v[1] for s, v in splits.items()}
    kept = {s: v[0] for s, v in splits.items()} if inputs else {}
    for part in (X, y, kept):
        if part is not kept or inputs:
            part["unlabeled"] = np.zeros((0, *SHAPE) if part is kept else (0,), np.float32)
    X["unlabeled"] = np.zeros((0, 4), np.float32)
    groups = {s: np.full(len(v), "") for s, v in y.items()}
    return DomainFeatures(name, X, y, groups, np.arange(4), kept)


def test_runner_hands_joint_the_inputs_and_extractors(one_thread):
    rng = np.random.default_rng(2)
    source = SimpleNamespace(name="toy", classes=["0", "1", "2", "3"])
    extractors = {"a": _extractor(), "b": _extractor()}
    bare = Prepared(source, {1: [_domain(n, rng, inputs=False) for n in "ab"]}, extractors)
    with pytest.raises(UsageError, match="keep_inputs=True"):
        run_seed(Joint(), bare, 0, progress=False)
    prepared = Prepared(source, {1: [_domain(n, rng, inputs=True) for n in "ab"]}, extractors)
    model = Joint(hidden=16, epochs=5, minibatch=8, seed=0)
    result = run_seed(model, prepared, 0, n_experiences=2, progress=False)
    assert model._extractors == extractors
    assert model.nets_["b"].input_shape == SHAPE  # it learned from inputs, not features
    assert min(result["final"].values()) > 60 and result["fused"] > 60  # chance is 25
