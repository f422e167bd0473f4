"""The extractor cache shared by processes: two processes asking for the same weights at once
pre-train once (the other waits and loads), and a damaged or changed cache file is detected
by its checksum and re-trained over with a note, never loaded."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from clfusion.experiment import extractor

TESTS = Path(__file__).resolve().parent

PRETRAIN = textwrap.dedent(
    """
    import sys, hashlib
    from pathlib import Path
    sys.path.insert(0, sys.argv[2])
    import torch
    torch.set_num_threads(1)
    from clfusion_modalities.vision import VisionModality
    from realdata import mnist_stack
    from clfusion.experiment import extractor

    class Quick(VisionModality):
        epochs = 1

    images, labels = mnist_stack(13)
    X = Quick().prepare(list(images), None)
    cache = Path(sys.argv[1])
    ex = extractor.pretrain(Quick(), X, labels % 3, seed=5, progress=False, cache=cache)
    feats = ex.features(X[:20], 2)
    print(ex.from_cache, hashlib.sha256(feats.tobytes()).hexdigest())
    """
)


def _start(cache: Path) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, "-c", PRETRAIN, str(cache), str(TESTS)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.mark.slow
def test_two_processes_pretrain_once_and_agree(tmp_path):
    procs = [_start(tmp_path), _start(tmp_path)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err[-2000:] for _, err in outs]
    cached, digests = zip(*(out.split() for out, _ in outs), strict=True)
    assert sorted(cached) == ["False", "True"]  # one trained, the other waited and loaded
    assert digests[0] == digests[1]
    assert len(list((tmp_path / "extractors").glob("*.safetensors"))) == 1


@pytest.fixture
def trained(tmp_path):
    from clfusion_modalities.vision import VisionModality
    from realdata import mnist_stack

    class Quick(VisionModality):
        epochs = 1

    images, labels = mnist_stack(13)
    X = Quick().prepare(list(images), None)
    first = extractor.pretrain(Quick(), X, labels % 3, seed=5, progress=False, cache=tmp_path)
    [path] = (tmp_path / "extractors").glob("*.safetensors")
    return Quick, X, labels % 3, tmp_path, path, first.features(X[:20], 2)


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_a_damaged_cache_file_is_retrained_with_a_note(trained, damage, one_thread):
    modality, X, y, cache, path, features = trained
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    else:  # one byte of the last tensor's data: still a valid file, but not the weights
        data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    again = extractor.pretrain(modality(), X, y, seed=5, progress=False, cache=cache)
    assert not again.from_cache
    assert ("unreadable" if damage == "truncate" else "checksum") in again.cache_note
    np.testing.assert_array_equal(again.features(X[:20], 2), features)  # deterministic retrain
    reloaded = extractor.pretrain(modality(), X, y, seed=5, progress=False, cache=cache)
    assert reloaded.from_cache and reloaded.cache_note == ""  # the rebuilt file is trusted
