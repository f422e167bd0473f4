"""Pre-training is deterministic, cached by what determines it, and intra-layer features
concatenate the last k blocks."""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_modalities.vision import VisionModality
from realdata import mnist_stack

from clfusion.core.errors import UsageError
from clfusion.experiment import extractor


class _Quick(VisionModality):
    """The real vision network and preprocessing, one short epoch."""

    epochs = 1


@pytest.fixture(scope="module")
def digits() -> tuple[np.ndarray, np.ndarray]:
    images, labels = mnist_stack(13)  # 130 real digits, 13 of each
    X = _Quick().prepare(list(images), None)
    return X, labels % 3  # three classes are enough to train on


def test_pretraining_is_deterministic_and_cached(tmp_path, digits):
    X, y = digits
    a = extractor.pretrain(_Quick(), X, y, seed=3, progress=False, cache=tmp_path / "a")
    b = extractor.pretrain(_Quick(), X, y, seed=3, progress=False, cache=tmp_path / "b")
    assert not a.from_cache and not b.from_cache
    np.testing.assert_array_equal(a.features(X, 2), b.features(X, 2))
    again = extractor.pretrain(_Quick(), X, y, seed=3, progress=False, cache=tmp_path / "a")
    assert again.from_cache
    np.testing.assert_array_equal(again.features(X, 2), a.features(X, 2))
    # another seed or other data is another cache entry
    other = extractor.pretrain(_Quick(), X, y, seed=4, progress=False, cache=tmp_path / "a")
    assert not other.from_cache
    assert len(list((tmp_path / "a" / "extractors").glob("*.safetensors"))) == 2


def test_damaged_cache_file_is_retrained(tmp_path, digits):
    X, y = digits
    first = extractor.pretrain(_Quick(), X, y, seed=0, progress=False, cache=tmp_path)
    (path,) = (tmp_path / "extractors").glob("*.safetensors")
    path.write_bytes(b"garbage")
    second = extractor.pretrain(_Quick(), X, y, seed=0, progress=False, cache=tmp_path)
    assert not second.from_cache
    np.testing.assert_array_equal(first.features(X, 1), second.features(X, 1))


def test_last_k_features_are_tails_and_bounded(tmp_path, digits):
    X, y = digits
    ext = extractor.pretrain(_Quick(), X, y, seed=0, progress=False, cache=tmp_path)
    f1, f2, f3 = (ext.features(X[:8], k) for k in (1, 2, 3))
    assert f1.shape[1] == 128  # the last Conv2D block: 128 x 1 x 1
    assert f2.shape[1] == 128 + 256  # plus 64 x 2 x 2
    np.testing.assert_array_equal(f2[:, -128:], f1)
    np.testing.assert_array_equal(f3[:, -f2.shape[1] :], f2)
    # block 3 (64 x 8 x 8 = 4096 values) is pooled to the budget
    assert f3.shape[1] - f2.shape[1] <= extractor.MAX_BLOCK_DIM
    assert (f3 >= 0).all()
    with pytest.raises(UsageError, match="cannot take the last 6"):
        ext.features(X[:2], 6)


class _Longer(_Quick):
    epochs = 2


def test_training_settings_are_declared_apart_and_key_the_cache():
    """The optimiser settings come from ``training()``, not out of the cache-key ``config()``,
    and changing them is another cache entry."""
    quick, longer = _Quick(), _Longer()
    assert quick.training().epochs == 1 and longer.training().epochs == 2
    assert not {"epochs", "batch_size", "lr"} & set(quick.config())
    key = extractor._cache_key(quick, (3, 32, 32), 3, 0, "data")
    assert key != extractor._cache_key(longer, (3, 32, 32), 3, 0, "data")


def test_the_thread_count_keys_the_cache():
    """Pre-training sums floats in another order with another thread count, so the weights
    (and features) it gives are another cache entry."""
    import torch

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = extractor._cache_key(_Quick(), (3, 32, 32), 3, 0, "data")
        torch.set_num_threads(2)
        two = extractor._cache_key(_Quick(), (3, 32, 32), 3, 0, "data")
    finally:
        torch.set_num_threads(before)
    assert one != two
