"""Shared fixtures: a small two-domain ``.npz`` of features computed from real recordings.

Tuning and semi-supervised tests run many streams, so they use ready-made feature vectors
(the ``features`` modality, no extractor to pre-train) computed from the real data vendored in
the repository (``realdata``): MNIST digits as 7x7 mean-pooled pixels (domain ``pixels``, no
groups) and FSDD recordings as the means and standard deviations of their log mel-band
energies (domain ``voice``, one group per speaker).
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np
import pytest
from realdata import fsdd, mnist_stack

#: the mutated strategy modules (``[tool.mutmut]``'s ``only_mutate``), prototypes first: the
#: others import it by its installed name
MUTATED_STRATEGY_MODULES = (
    "common.prototypes",
    "common.pooling",
    "common.estimates",
    "common.holdout",
    "common.pseudo",
    "fetril",
    "exfecam",
)


def _alias_mutated_strategy_modules() -> None:
    """Under mutmut (tools/mutation.py) the mutated copy of ``strategies/common/prototypes.py``
    is the module ``strategies.common.prototypes`` (mutmut names mutants by path), while the
    code imports it as ``clfusion_strategies.common.prototypes`` (the installed name): one
    module under both names, so the mutant mutmut switches on is the one the tests call."""
    import importlib
    import sys

    for name in MUTATED_STRATEGY_MODULES:
        module = importlib.import_module(f"strategies.{name}")
        sys.modules[f"clfusion_strategies.{name}"] = module
        parent, _, leaf = f"clfusion_strategies.{name}".rpartition(".")
        setattr(importlib.import_module(parent), leaf, module)


if os.environ.get("MUTANT_UNDER_TEST"):
    _alias_mutated_strategy_modules()


def pytest_configure(config):
    """Under ``pytest -n 2`` (pytest-xdist, the README's command) each worker runs on one torch
    and BLAS thread: two workers of the default one thread per core would oversubscribe the
    2 cores, and multi-threaded BLAS slows many times over on a busy neighbour
    (clfusion.core.threads). clfusion's own commands already default to one thread."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ.setdefault(name, "1")  # the subprocesses a test starts inherit it
        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(1)
        threadpool_limits(1)


SPEAKERS = ("george", "jackson", "lucas", "theo")
TRAIN_TAKES = range(0, 8)
#: av-digits vendors every take (0-49); the fixture keeps the size it had when theo's takes
#: stopped at 9 (the suite's tuning and semi-supervised tests are timed on it)
TEST_TAKES = {"george": range(8, 11), "jackson": range(8, 11), "lucas": range(8, 11)}
TEST_TAKES["theo"] = range(8, 10)


def _pixels(per_class: int = 36) -> tuple[np.ndarray, np.ndarray]:
    images, y = mnist_stack(per_class)
    img = images.astype(np.float64) / 255.0
    return img.reshape(-1, 7, 4, 7, 4).mean(axis=(2, 4)).reshape(len(y), -1), y


def _voice(path: Path, bands: np.ndarray) -> np.ndarray:
    """Mean and standard deviation over time of the log mel-band energies of a recording."""
    import soundfile as sf

    wave, _ = sf.read(path, dtype="float64")
    wave = np.pad(wave, (0, max(0, 256 - len(wave))))
    frames = np.lib.stride_tricks.sliding_window_view(wave, 256)[::80] * np.hanning(256)
    energy = np.log(np.abs(np.fft.rfft(frames, axis=1)) ** 2 @ bands.T + 1e-8)
    return np.concatenate([energy.mean(axis=0), energy.std(axis=0)])


@pytest.fixture
def one_thread():
    """Run on one thread (torch and BLAS): on two shared cores, multi-threaded eigen-
    decompositions and convolutions stall on busy neighbours and run many times slower."""
    import torch
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with threadpool_limits(1):
        yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def digits_npz(tmp_path_factory) -> Path:
    """``digits.npz``: domain ``pixels`` (24 train / 12 test per class, no groups) then domain
    ``voice`` (4 speakers x 8 train takes; 3 x 3 takes of george, jackson, lucas and theo's
    2 per class to test; group = speaker)."""
    Xp, yp = _pixels()
    split_p = np.empty(len(yp), dtype="<U5")
    for c in range(10):  # every third image of a class is a test image
        rows = np.flatnonzero(yp == c)
        split_p[rows] = np.where(np.arange(len(rows)) % 3 == 2, "test", "train")
    import librosa

    bands = librosa.filters.mel(sr=8000, n_fft=256, n_mels=20)
    Xv, yv, gv, sv = [], [], [], []
    for digit in range(10):
        for speaker in SPEAKERS:
            for take in itertools.chain(TRAIN_TAKES, TEST_TAKES[speaker]):
                Xv.append(_voice(fsdd(digit, speaker, take), bands))
                yv.append(digit)
                gv.append(speaker)
                sv.append("train" if take in TRAIN_TAKES else "test")
    # an .npz has one X for all rows: each domain fills its own block of columns and leaves
    # the other's at zero (constant channels, which exfecam's definite shrinkage is made for)
    dp, dv = Xp.shape[1], len(Xv[0])
    X = np.zeros((len(yp) + len(yv), dp + dv), dtype=np.float32)
    X[: len(yp), :dp] = Xp
    X[len(yp) :, dp:] = np.array(Xv)
    path = tmp_path_factory.mktemp("npz") / "digits.npz"
    np.savez(
        path,
        X=X,
        y=np.concatenate([yp, yv]),
        domain=np.array(["pixels"] * len(yp) + ["voice"] * len(yv)),
        group=np.array([""] * len(yp) + gv),
        split=np.concatenate([split_p, np.array(sv)]),
    )
    return path


@pytest.fixture(scope="session", autouse=True)
def results_are_validated():
    """Every results.json the suite writes in this process is checked against the shipped
    schema as it is written (a subprocess's are checked by the test that starts it): the
    writer is wrapped, so a file that does not fit fails the test that wrote it."""
    from clfusion.experiment import results

    written: list[Path] = []
    original = results.write

    def write_and_validate(path, result):
        out = original(path, result)
        results.validate(out)
        written.append(Path(out))
        return out

    results.write = write_and_validate
    yield written
    results.write = original


#: ids of the tests that skipped in this session (``CLFUSION_NO_SKIPS=1`` turns any into a fail)
SKIPPED: list[str] = []


def pytest_runtest_logreport(report):
    # an expected failure reports as skipped with ``wasxfail``: it ran, it is no missing service
    if report.skipped and not hasattr(report, "wasxfail"):
        SKIPPED.append(report.nodeid)


def pytest_sessionfinish(session, exitstatus):
    """Where everything a test needs is installed (``.ci/run`` sets ``CLFUSION_NO_SKIPS=1``),
    a skipped test is a failure: a missing service must not pass as a green run."""
    if SKIPPED and os.environ.get("CLFUSION_NO_SKIPS") == "1" and exitstatus == 0:
        print(f"\nCLFUSION_NO_SKIPS=1: {len(SKIPPED)} test(s) skipped: {', '.join(SKIPPED[:5])}")
        session.exitstatus = 1
