"""An audio clip prepares to the same bits on every CPU with the same library versions, so
that every machine keys the same cached extractor: the variants of another CPU are emulated
in a subprocess by another OpenBLAS kernel (``OPENBLAS_CORETYPE``) and numpy's SIMD targets
turned off (``NPY_DISABLE_CPU_FEATURES``). Before the spectrogram avoided them, the BLAS
product of the mel bank, numpy's ``log10`` and its complex ``abs`` each changed the bits."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from clfusion_modalities.audio import AudioModality, _log10, _mel_bank, _mel_power
from realdata import fsdd

TESTS = Path(__file__).resolve().parent
CLIPS = [(d, s, t) for d in range(10) for s, t in (("george", 3), ("theo", 7))]
DIGEST = """
import hashlib, sys
sys.path.insert(0, sys.argv[1])
from clfusion_modalities.audio import AudioModality
from test_audio_bits import CLIPS, fsdd
m = AudioModality()
X = m.prepare([m.load(fsdd(*c)) for c in CLIPS], None)
print(hashlib.sha256(X.tobytes()).hexdigest())
"""
#: numpy's SIMD targets above x86-64-v2 (what a CPU without AVX512, or without AVX, lacks)
ABOVE_V2 = (
    "AVX512F", "AVX512CD", "AVX512VL", "AVX512BW", "AVX512DQ", "AVX512_SKX", "AVX512_CLX",
    "AVX512_CNL", "AVX512_ICL", "X86_V4", "AVX2", "FMA3", "X86_V3", "AVX", "F16C",
)  # fmt: skip


def _found_features(names: tuple[str, ...]) -> str:
    """The features of ``names`` this CPU has (numpy refuses to turn off one it lacks)."""
    from numpy._core._multiarray_umath import __cpu_features__

    return " ".join(n for n in names if __cpu_features__.get(n))


def _digest_in_subprocess(**env: str) -> str:
    given = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", **env)
    done = subprocess.run(
        [sys.executable, "-c", DIGEST, str(TESTS)], capture_output=True, text=True, env=given,
        timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.split()[-1]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="OpenBLAS core types: x86")
def test_prepared_clips_are_the_same_bits_under_another_cpus_kernels():
    import hashlib

    m = AudioModality()
    here = hashlib.sha256(m.prepare([m.load(fsdd(*c)) for c in CLIPS], None).tobytes())
    old_cpu = {"OPENBLAS_CORETYPE": "Prescott"}
    if _found_features(ABOVE_V2):
        old_cpu["NPY_DISABLE_CPU_FEATURES"] = _found_features(ABOVE_V2)
    assert _digest_in_subprocess(**old_cpu) == here.hexdigest()
    assert _digest_in_subprocess(OPENBLAS_CORETYPE="SkylakeX") == here.hexdigest()


def test_the_exact_log10_and_mel_sum_agree_with_numpys():
    rng = np.random.default_rng(0)
    x = rng.random(20000) * 10.0 ** rng.uniform(-12, 6, 20000)
    np.testing.assert_allclose(_log10(x), np.log10(x), rtol=2e-15, atol=1e-15)
    assert _log10(np.array([1.0, 10.0, 1e-10]))[0] == 0.0
    assert math.isclose(_log10(np.array([1e-10]))[0], -10.0, rel_tol=1e-15)
    import librosa

    bank = librosa.filters.mel(sr=8000, n_fft=512, n_mels=40, fmin=0.0, fmax=4000.0)
    power = rng.random((257, 32))
    np.testing.assert_allclose(
        _mel_power(_mel_bank(8000, 512, 40), power), bank.astype(np.float64) @ power, rtol=1e-12
    )
