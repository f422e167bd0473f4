"""``--device``: cpu by default, a clear one-line error for a GPU torch cannot see, the same
results on cpu whether asked for or not, and the device in the extractor cache key."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clfusion.cli.main import main
from clfusion.core import device
from clfusion.core.errors import UsageError


@pytest.fixture(autouse=True)
def _cpu_after():
    yield
    device.use_device("cpu")


@pytest.fixture
def no_gpu(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def test_device_names_are_checked(no_gpu):
    assert device.check_device(" CPU ") == "cpu"
    for bad, message in (("tpu", "must be cpu, cuda or cuda:N"), ("cuda", "no CUDA GPU")):
        with pytest.raises(UsageError, match=message):
            device.check_device(bad)
    with pytest.raises(UsageError, match="no CUDA GPU"):
        device.check_device("cuda:1")


def test_cuda_without_a_gpu_exits_2_with_one_line_before_any_work(no_gpu, tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["bench", "--strategy", "exfecam", "--device", "cuda", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "--device cuda: torch sees no CUDA GPU" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_cpu_asked_for_gives_the_same_results_and_is_recorded(digits_npz, tmp_path, capsys):
    runs = []
    for name, extra in (("default", []), ("cpu", ["--device", "cpu"])):
        out = tmp_path / name
        argv = ["bench", "--strategy", "exfecam,naive-concat", "--data", str(digits_npz)]
        argv += ["--seeds", "1", "--param", "epochs=5", "--quiet", "--out", str(out), *extra]
        assert main(argv) == 0, capsys.readouterr().err
        runs.append(
            [
                json.loads((out / s / "results.json").read_text())
                for s in ("exfecam", "naive-concat")
            ]
        )
    for a, b in zip(*runs, strict=True):
        assert a["device"] == b["device"] == "cpu"
        for key in ("A_D", "a_t", "final", "fused", "memory_bytes"):
            assert a[key] == b[key]


def test_a_gpu_is_part_of_the_extractor_cache_key_and_cpu_keeps_the_old_keys(monkeypatch):
    from clfusion.core import registry
    from clfusion.experiment import extractor

    modality = registry.lookup("modalities", "vision")
    key = lambda: extractor._cache_key(modality, (3, 32, 32), 4, 0, "data")  # noqa: E731
    cpu = key()
    device.use_device("cpu")
    assert key() == cpu
    monkeypatch.setattr(extractor, "current_device", lambda: "cuda:0")
    assert key() != cpu


def test_extraction_moves_nothing_off_the_cpu():
    """On cpu, extraction leaves the blocks where they were and gives float32 features."""
    import torch

    from clfusion.core import registry
    from clfusion.experiment import extractor

    modality = registry.lookup("modalities", "audio")
    torch.manual_seed(0)
    blocks, _ = modality.build_network((1, 40, 32), 3)
    ex = extractor.Extractor("audio", blocks)
    X = np.random.default_rng(0).normal(size=(5, 1, 40, 32)).astype(np.float32)
    feats = ex.features(X, 2)
    assert feats.dtype == np.float32 and feats.shape == (5, 384)
    assert all(p.device.type == "cpu" for p in blocks.parameters())
    np.testing.assert_array_equal(ex.features(X, 2), feats)
