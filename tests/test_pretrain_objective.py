"""A modality's pre-training objective: random views, label smoothing and an auxiliary
self-supervised head (the vision extractor's rotation task), and what keys the cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from clfusion_modalities.audio import AUGMENT, FLIPS, AudioModality
from clfusion_modalities.vision import ROTATIONS, VisionModality
from realdata import mnist_stack
from safetensors.torch import load_file

from clfusion.core.modality import TrainingSettings
from clfusion.experiment import extractor


class _Counted(VisionModality):
    """The vision objective, one epoch, counting the hook calls."""

    epochs = 1

    def __init__(self) -> None:
        self.calls = {"augment": 0, "auxiliary": 0}

    def augment(self, x, generator):
        self.calls["augment"] += 1
        return super().augment(x, generator)

    def auxiliary(self, x, generator):
        self.calls["auxiliary"] += 1
        return super().auxiliary(x, generator)


class _Plain(VisionModality):
    """The same network trained with plain cross-entropy."""

    epochs = 1
    augment_batches = False
    label_smoothing = 0.0
    auxiliary_classes = 0


@pytest.fixture(scope="module")
def digits() -> tuple[np.ndarray, np.ndarray]:
    images, labels = mnist_stack(13)
    return VisionModality().prepare(list(images), None), labels % 3


def test_plain_cross_entropy_keeps_the_keys_it_had():
    """Fields at their defaults stay out of the key: a modality that sets none keys its cache
    exactly as before the objective existed; setting one is another entry."""
    plain = TrainingSettings(10, 64, 1e-3)
    assert extractor._training_key(plain) == {"epochs": 10, "batch_size": 64, "lr": 1e-3}
    smoothed = TrainingSettings(10, 64, 1e-3, label_smoothing=0.1)
    assert extractor._training_key(smoothed) == {**extractor._training_key(plain),
                                                 "label_smoothing": 0.1}  # fmt: skip
    assert extractor._cache_key(_Plain(), (3, 32, 32), 3, 0, "d") != extractor._cache_key(
        _Counted(), (3, 32, 32), 3, 0, "d"
    )


def test_the_rotation_task_says_which_turn_each_image_got(digits):
    X, _ = digits
    x = torch.from_numpy(X[:64])
    turned, turns = VisionModality().auxiliary(x, torch.Generator().manual_seed(0))
    assert turned.shape == x.shape and set(turns.tolist()) == set(ROTATIONS)
    for i in range(len(x)):
        torch.testing.assert_close(turned[i], torch.rot90(x[i], int(turns[i]), (1, 2)))
    again, same = VisionModality().auxiliary(x, torch.Generator().manual_seed(0))
    assert torch.equal(same, turns) and torch.equal(again, turned)


def test_the_warp_is_a_seeded_random_view(digits):
    X, _ = digits
    x = torch.from_numpy(X[:16])
    a = VisionModality().augment(x, torch.Generator().manual_seed(1))
    b = VisionModality().augment(x, torch.Generator().manual_seed(1))
    c = VisionModality().augment(x, torch.Generator().manual_seed(2))
    assert a.shape == x.shape and torch.equal(a, b) and not torch.equal(a, c)
    assert not torch.allclose(a, x, atol=1e-3)
    # a small warp keeps most of each digit's ink (nothing flipped or cut away)
    ink = x.sum((1, 2, 3))
    assert torch.all((a.sum((1, 2, 3)) - ink).abs() < 0.35 * ink)


def test_the_objective_trains_heads_it_does_not_keep(tmp_path, digits):
    """Every minibatch goes through both hooks; the cached weights are the blocks' alone;
    and the features differ from plain cross-entropy's (the objective was used)."""
    X, y = digits
    counted = _Counted()
    ext = extractor.pretrain(counted, X, y, seed=0, progress=False, cache=tmp_path)
    batches = -(-len(X) // counted.batch_size)
    assert counted.calls == {"augment": batches, "auxiliary": batches}
    (path,) = (tmp_path / "extractors").glob("vision-*.safetensors")
    assert set(load_file(str(path))) == set(ext.blocks.state_dict())
    plain = extractor.pretrain(_Plain(), X, y, seed=0, progress=False, cache=tmp_path)
    assert not np.allclose(ext.features(X[:8], 1), plain.features(X[:8], 1))


def test_the_flip_task_says_which_axes_each_clip_had_reversed():
    x = torch.randn(64, 1, 40, 32, generator=torch.Generator().manual_seed(0))
    flipped, k = AudioModality().auxiliary(x, torch.Generator().manual_seed(0))
    assert set(k.tolist()) == set(range(len(FLIPS)))
    for i in range(len(x)):
        time, freq = FLIPS[int(k[i])]
        want = x[i].flip(2) if time else x[i]
        torch.testing.assert_close(flipped[i], want.flip(1) if freq else want)


def test_the_spectrogram_view_shifts_and_masks_within_its_bounds():
    """Each view is a circular time shift of its clip with at most one span of frames and one
    of mel bands zeroed: the rows that survive are the clip's own values, shifted."""
    x = torch.randn(32, 1, 40, 32, generator=torch.Generator().manual_seed(1)) + 5.0
    view = AudioModality().augment(x, torch.Generator().manual_seed(2))
    assert torch.equal(view, AudioModality().augment(x, torch.Generator().manual_seed(2)))
    for i in range(len(x)):
        zero_frames = int((view[i, 0] == 0).all(0).sum())
        zero_bands = int((view[i, 0] == 0).all(1).sum())
        assert zero_frames <= AUGMENT["time_mask"] and zero_bands <= AUGMENT["mel_mask"]
        kept = view[i] != 0
        shifts = [s for s in range(-AUGMENT["shift"], AUGMENT["shift"] + 1)
                  if torch.equal(view[i][kept], torch.roll(x[i], s, 2)[kept])]  # fmt: skip
        assert shifts, f"view {i} is no shift of its clip"
    assert not torch.equal(view, x)


def test_one_forward_pass_serves_both_tasks(digits):
    """With an auxiliary task the network runs once per minibatch, on the first half's view
    and the second half's transformed copy, the class head scored on the first half only;
    and the objective keys its own cache entries (plain cross-entropy keeps its keys)."""
    from torch import nn

    X, y = digits
    modality = _Counted()
    settings = modality.training()
    blocks, head = modality.build_network(tuple(X.shape[1:]), 3)
    body = nn.Sequential(*blocks)
    passes: list[int] = []
    body.register_forward_hook(lambda _m, args, _out: passes.append(len(args[0])))
    objective = extractor._Objective(modality, settings, body, head, tuple(X.shape[1:]), 0)
    xb, yb = torch.from_numpy(X[:9]), torch.from_numpy(y[:9].astype(np.int64))
    loss, logits, scored = objective(xb, yb)
    assert passes == [9] and logits.shape[0] == 5 and torch.equal(scored, yb[:5])
    loss.backward()
    assert objective.extra.weight.grad is not None and objective.extra.weight.grad.abs().sum() > 0
    key = extractor._training_key(settings)
    assert key["auxiliary_pass"] == extractor.AUXILIARY_PASS and key["optimizer"] == "adam-fused"
    assert "auxiliary_pass" not in extractor._training_key(_Plain().training())


def test_a_larger_pool_trains_fewer_epochs_for_about_the_same_steps():
    """``reference_rows``: a pool larger than the reference trains proportionally fewer
    epochs (at least one), a smaller one its declared epochs; 0 leaves epochs as they are."""
    budget = TrainingSettings(24, 64, 1e-3, reference_rows=640)
    assert budget.epochs_for(640) == budget.epochs_for(100) == 24
    assert budget.epochs_for(2000) == 8  # 24 x 640 / 2000 = 7.7: 256 steps against 240
    assert budget.epochs_for(10**6) == 1
    assert TrainingSettings(24, 64, 1e-3).epochs_for(2000) == 24
    audio = AudioModality().training()
    assert audio.epochs_for(1200) == 20 and audio.epochs_for(300) == 80


def test_the_step_budget_keys_the_cache_and_sets_the_passes(digits):
    """The reference pool enters the cache key (other weights, other entry), and ``_train``
    runs :meth:`TrainingSettings.epochs_for` passes over the pool (one history row each)."""
    X, y = digits

    class _Budget(_Plain):
        epochs = 6
        reference_rows = len(y) // 2  # half the pool: 3 epochs

    assert "reference_rows" not in extractor._training_key(TrainingSettings(6, 64, 1e-3))
    assert extractor._training_key(_Budget().training())["reference_rows"] == len(y) // 2
    assert extractor._cache_key(_Budget(), X.shape[1:], 3, 0, "d") != extractor._cache_key(
        type("_NoBudget", (_Budget,), {"reference_rows": 0})(), X.shape[1:], 3, 0, "d"
    )
    modality = _Budget()
    torch.manual_seed(0)
    blocks, head = modality.build_network(tuple(X.shape[1:]), 3)
    _, history = extractor._train(modality, blocks, head, X, y, 0, False)
    assert [h["epoch"] for h in history] == [0, 1, 2]
