"""A FLAC bomb stays small (issue 35 item 3): a 237 KB FLAC of 10 minutes of 8 channels at
48 kHz had been decoded whole (1.3 GB, 37 s) before the resampled length was checked. The
header's frames x channels is checked first, and a file is decoded in blocks mixed to mono
one at a time, counting what is decoded, so a header that understates the length is caught
too. The numbers of a real clip are what decoding it whole gives."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from clfusion_modalities import audio as audio_module

from clfusion.core import registry
from clfusion.core.errors import DataError

ROOT = Path(__file__).resolve().parents[1]
CLIPS = ROOT / "benchmarks" / "data" / "av_digits" / "audio"
#: what the child loading the bomb may reach in all (imports included), resident
PEAK_LIMIT_MB = 200
#: a child's peak resident memory in KiB, from its own memory map (``VmHWM``)
HWM = "int(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1))"


def _silence(path: Path, seconds: int, channels: int, rate: int = 48000) -> Path:
    """A FLAC of ``seconds`` of silence, written a second at a time (small on disk and in the
    test's memory: FLAC stores a constant block in a few bytes)."""
    with sf.SoundFile(path, "w", rate, channels, subtype="PCM_16", format="FLAC") as fh:
        second = np.zeros((rate, channels), dtype=np.int16)
        for _ in range(seconds):
            fh.write(second)
    return path


@pytest.fixture(scope="module")
def bomb(tmp_path_factory) -> Path:
    return _silence(tmp_path_factory.mktemp("bomb") / "bomb.flac", 600, 8)


def test_the_bomb_is_small_on_disk_and_refused_from_its_header(bomb):
    assert bomb.stat().st_size < 2 << 20 and sf.info(str(bomb)).frames == 600 * 48000
    audio = registry.lookup("modalities", "audio")
    with pytest.raises(DataError, match="28800000 frames of 8 channels at 48000 Hz") as raised:
        audio.load(bomb)
    assert "\n" not in str(raised.value) and "cut the recording" in str(raised.value)


def test_the_bombs_peak_memory_and_time_in_a_child(bomb):
    """Measured in a child (its peak resident set, numpy and soundfile imports included) so
    this process's own peak does not hide it; the module is imported directly, as the loader
    of one modality, so that no other plugin's imports (torch) are counted. The peak is the
    child's ``VmHWM``: its ``ru_maxrss`` would start at this (large) process's, which a fork
    and exec carry over."""
    code = (
        "import json, re, sys, time; from clfusion_modalities.audio import AudioModality; "
        "from clfusion.core.errors import DataError; import soundfile; audio = AudioModality(); "
        f"rss = lambda: {HWM}; "
        "before = rss(); t = time.perf_counter()\n"
        f"try: audio.load({str(bomb)!r})\n"
        "except DataError as exc: line = str(exc)\n"
        "print(json.dumps({'peak_kib': rss(), 'added_kib': rss() - before, "
        "'seconds': time.perf_counter() - t, 'line': line}))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout.splitlines()[-1])
    print(f"FLAC bomb: peak {got['peak_kib'] >> 10} MB (+{got['added_kib'] >> 10} MB by the "
          f"load), {got['seconds']:.3f} s")  # fmt: skip
    assert got["peak_kib"] < PEAK_LIMIT_MB * 1024 and got["added_kib"] < 16 << 10
    assert got["seconds"] < 5 and "over the" in got["line"]


def test_a_header_that_understates_the_length_is_caught_while_decoding(tmp_path, monkeypatch):
    path = _silence(tmp_path / "long.flac", 4, 2, rate=8000)
    real = sf.info

    def lying(name):
        info = real(name)
        info.frames = 10  # the header says 10 frames; the file holds 32,000
        return info

    monkeypatch.setattr(sf, "info", lying)
    monkeypatch.setattr(audio_module, "MAX_DECODED", 40_000)
    monkeypatch.setattr(audio_module, "BLOCK_FRAMES", 1000)
    with pytest.raises(DataError, match="over the 40000 values"):
        registry.lookup("modalities", "audio").load(path)
    monkeypatch.setattr(audio_module, "MAX_DECODED", 1 << 24)
    assert len(registry.lookup("modalities", "audio").load(path)) == 32_000  # grown, all read


@pytest.mark.parametrize("channels, rate", [(1, 8000), (2, 44100), (6, 48000)])
def test_blocks_give_the_numbers_of_decoding_whole(tmp_path, monkeypatch, channels, rate):
    rng = np.random.default_rng(channels)
    path = tmp_path / "x.flac"
    sf.write(path, rng.uniform(-0.5, 0.5, size=(int(2.3 * rate), channels)), rate, "PCM_16")
    data, _ = sf.read(str(path), dtype="float32", always_2d=True)
    audio = registry.lookup("modalities", "audio")
    whole = audio.resample(data.mean(axis=1, dtype=np.float32), rate)
    monkeypatch.setattr(audio_module, "BLOCK_FRAMES", 777)  # many blocks, a ragged last one
    np.testing.assert_array_equal(audio.load(path), whole)


def test_a_real_clip_loads_as_before():
    clip = sorted(CLIPS.glob("*.flac"))[0]
    data, rate = sf.read(str(clip), dtype="float32", always_2d=True)
    audio = registry.lookup("modalities", "audio")
    np.testing.assert_array_equal(
        audio.load(clip), audio.resample(data.mean(axis=1, dtype=np.float32), rate)
    )
