"""The vendored av-digits recordings are FLAC (tools/vendor_av_digits.py): lossless only if
every decoded sample equals the source WAV's 16-bit sample, and the audio modality must read
the FLAC to the very waveform it read from the WAV, so the compact form changes no result.

The sources are the WAVs kept unchanged under ``tests/data/fsdd``, and every FSDD recording
of the project's ``shared/data`` where a checkout has it (all 3000)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from realdata import AV_DIGITS, FSDD_WAVS, ROOT

from clfusion.core import registry

SHARED = ROOT.parent / "shared" / "data" / "fsdd" / "recordings"


def _sources() -> list[Path]:
    """The kept WAVs, then the shared recordings where that folder is there."""
    kept = sorted(FSDD_WAVS.glob("*.wav"))
    return kept + (sorted(SHARED.glob("*.wav")) if SHARED.is_dir() else [])


def test_every_vendored_flac_decodes_to_its_wavs_int16_samples() -> None:
    sources = _sources()
    assert len(sources) >= 9
    for wav in sources:
        flac = AV_DIGITS / "audio" / f"{wav.stem}.flac"
        want, want_rate = sf.read(str(wav), dtype="int16", always_2d=True)
        got, got_rate = sf.read(str(flac), dtype="int16", always_2d=True)
        assert sf.info(str(flac)).format == "FLAC", flac
        assert got_rate == want_rate == 8000, flac
        assert got.shape == want.shape and np.array_equal(got, want), flac


def test_the_audio_modality_reads_a_flac_as_its_wav() -> None:
    audio = registry.lookup("modalities", "audio")
    assert ".flac" in audio.extensions
    for wav in sorted(FSDD_WAVS.glob("*.wav")):
        flac = AV_DIGITS / "audio" / f"{wav.stem}.flac"
        np.testing.assert_array_equal(audio.load(flac), audio.load(wav))
        np.testing.assert_array_equal(
            audio.prepare([audio.load(flac)], None), audio.prepare([audio.load(wav)], None)
        )


def test_the_manifest_names_every_recording_once_and_only_flac() -> None:
    names = [
        line.split(",")[0]
        for line in (AV_DIGITS / "manifest.csv").read_text().splitlines()[1:]
        if ",audio," in line
    ]
    assert len(names) == len(set(names)) == 3000
    assert all(name.endswith(".flac") for name in names)
    on_disk = {f"audio/{p.name}" for p in (AV_DIGITS / "audio").iterdir()}
    assert on_disk == set(names)


def test_every_vendored_file_is_package_data_of_a_wheel():
    """A non-editable install (the README's main job: ``pip install .``) ships only what
    ``[tool.setuptools.package-data]`` names: every vendored file of the benchmarks must match
    a pattern of its folder's package, or the default benchmark breaks on a fresh machine."""
    import fnmatch

    tomllib = pytest.importorskip("tomllib", reason="Python 3.11 or later reads pyproject.toml")

    root = ROOT
    setup = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    patterns = setup["package-data"]
    data = root / "benchmarks" / "data"
    missing = []
    for path in sorted(p for p in data.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        if path.name == "__init__.py":
            continue
        package = ".".join(
            ["clfusion_benchmarks", *path.parent.relative_to(root / "benchmarks").parts]
        )
        if not any(fnmatch.fnmatch(path.name, pat) for pat in patterns.get(package, [])):
            missing.append(str(path.relative_to(root)))
    assert not missing, f"{len(missing)} vendored files no wheel would ship, e.g. {missing[:3]}"
