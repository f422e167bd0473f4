"""Audio clips: any rate and channel count, as 1 s log-mel spectrograms for a small CNN.

Everything is brought to one fixed sample rate (8 kHz, enough for speech and the rate of the
spoken-digit data) when a file is loaded, so the spectrogram settings mean the same thing for
every file. The CNN keeps its last two blocks small (adaptive average pooling) because the
core keeps a covariance matrix over the concatenated features of the last blocks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.core.errors import DataError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.modality import ModalityBase, dry_run

if TYPE_CHECKING:  # librosa, soundfile and torch are imported where used, not by `clfusion list`
    import torch
    from torch import nn

#: output channels of the four Conv2d -> BatchNorm2d -> ReLU blocks.
CHANNELS: tuple[int, ...] = (16, 32, 64, 128)
#: spatial size (mels, frames) block 3 is average-pooled to: 64 x 2 x 2 = 256 features.
POOL3: tuple[int, int] = (2, 2)
#: hidden width of the pre-training head.
HEAD_HIDDEN = 128
#: the random view of a pre-training spectrogram: the largest circular time shift (frames,
#: either way), the widest time mask (frames) and mel mask (bands), each drawn from 0 up
AUGMENT: dict[str, int] = {"shift": 4, "time_mask": 4, "mel_mask": 5}
#: the auxiliary pre-training task's transforms: which axes are reversed (time, frequency)
FLIPS: tuple[tuple[bool, bool], ...] = ((False, False), (True, False), (False, True), (True, True))


#: the longest waveform :meth:`AudioModality.load` resamples to (about 17 min at 8 kHz)
MAX_RESAMPLED = 1 << 23
#: the most values (frames x channels) :meth:`AudioModality.load` decodes from one file: 5.8
#: min of mono 48 kHz, 35 s of 8 channels (about 400 MB at the most, resampling included). A
#: 237 KB FLAC of 10 min of 8 channels (230 million values) had been decoded whole: 1.3 GB.
MAX_DECODED = 1 << 24
#: frames decoded at a time: each block is mixed to mono before the next is read
BLOCK_FRAMES = 1 << 16


class AudioModality(ModalityBase):
    """Sound files (WAV, FLAC, OGG) classified by a 4-block CNN on log-mel spectrograms.

    ``load`` returns a mono float32 waveform at :attr:`sample_rate`. ``prepare`` fixes every
    clip to :attr:`duration` seconds: a shorter clip is zero-padded equally on both sides and a
    longer one keeps its centre, so a short utterance sits mid-window whatever its length. The
    log-mel image of each clip is then standardised on its own (zero mean, unit variance),
    which removes recording-level differences between microphones and speakers without any
    statistics learned from the data.
    """

    name = "audio"
    description = "sound (wav/flac/ogg, any rate, mono/stereo) -> 8 kHz 1 s log-mel CNN"
    extensions = (".wav", ".flac", ".ogg")
    #: a sample is a waveform at ``sample_rate``: over ROS, chunks of samples per message
    takes_waveform = True
    sample_rate = 8000
    duration = 1.0
    n_fft = 512
    hop_length = 256
    n_mels = 40
    #: log-mel floor relative to each clip's loudest bin, in dB.
    top_db = 80.0
    # The pre-training objective: label-smoothed cross-entropy on randomly shifted and masked
    # spectrograms plus a 4-way flip-prediction head (:meth:`augment`, :meth:`auxiliary`). On
    # av-digits it lifts the AUROC of never-seen digits from 0.90 (plain cross-entropy, 40
    # epochs) to 0.93 through the two-pass trainer before the one-pass objective (not yet
    # re-measured; 0.95 with the study's own draws; 80 epochs), but
    # not on speakers the repository lacks (0.82-0.84 either way; tools/extractor_study.py
    # --domain audio, seeds 0-2). Smaller batches generalised better than 32.
    epochs = 80
    #: the 80 epochs are those of 300 clips (av-digits' four held-out digits before the whole
    #: pool was vendored): about 1500 optimiser steps whatever the pool (1200 clips: 20 epochs)
    reference_rows = 300
    batch_size = 16
    lr = 1e-3
    augment_batches = True
    label_smoothing = 0.1
    auxiliary_classes = len(FLIPS)

    @property
    def n_samples(self) -> int:
        """Length in samples every clip is padded or trimmed to."""
        return int(round(self.duration * self.sample_rate))

    @property
    def n_frames(self) -> int:
        """Spectrogram frames per clip (centred STFT frames)."""
        return 1 + self.n_samples // self.hop_length

    def load(self, path: Path) -> np.ndarray:
        """Decode one file to a 1-D float32 waveform at :attr:`sample_rate`.

        Channels are averaged to mono; other rates are resampled with ``librosa.resample``
        (soxr, high quality) so every later step sees one rate.
        """
        path = Path(path)
        wave, rate = self._decode(path)
        if len(wave) == 0:
            raise DataError(f"cannot read audio {path}: no samples")
        if not np.all(np.isfinite(wave)):
            raise DataError(f"cannot read audio {path}: contains NaN or infinite samples")
        self._check_resampled(path, len(wave), rate)
        return self.resample(wave, rate)

    def _check_resampled(self, path: Path, frames: int, rate: float) -> None:
        """A damaged header (a rate of 1 Hz) would make a clip hours long once resampled:
        refused before the resampling allocates it."""
        resampled = frames * self.sample_rate / max(rate, 1)
        if resampled > MAX_RESAMPLED:
            raise DataError(
                f"cannot read audio {path}: {frames} samples at {rate} Hz would be "
                f"{resampled:.3g} samples at {self.sample_rate} Hz, over the limit of "
                f"{MAX_RESAMPLED} (a damaged header, or a recording far longer than a clip)"
            )

    def _decode(self, path: Path) -> tuple[np.ndarray, int]:
        """The file's mono float32 waveform at its own rate, and that rate. The header's
        frames x channels is checked first (:data:`MAX_DECODED`, and the resampled length),
        then the file is decoded :data:`BLOCK_FRAMES` at a time, each block mixed to mono
        (the same numbers as mixing the whole), counting what is decoded, so a header that
        understates the length cannot make the decoder hold more either."""
        import soundfile as sf

        def unreadable(exc: Exception) -> DataError:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return DataError(f"cannot read audio {path}: {reason}")

        try:  # soundfile raises several types for unreadable input
            info = sf.info(str(path))
        except Exception as exc:
            raise unreadable(exc) from exc
        channels, rate = max(int(info.channels), 1), int(info.samplerate)
        frames = int(info.frames) if 0 <= info.frames < 1 << 62 else 0  # 2^63-1: not known
        self._check_decoded(path, frames, channels, rate)
        self._check_resampled(path, frames, rate)
        wave, decoded = np.empty(frames, np.float32), 0  # filled in place: no second copy
        try:
            blocks = sf.blocks(str(path), blocksize=BLOCK_FRAMES, dtype="float32", always_2d=True)
            for block in blocks:
                self._check_decoded(path, decoded + block.shape[0], channels, rate)
                if decoded + len(block) > len(wave):  # the header understated the length
                    grown = np.empty(max(2 * len(wave), decoded + len(block)), np.float32)
                    grown[:decoded] = wave[:decoded]
                    wave = grown
                wave[decoded : decoded + len(block)] = block.mean(axis=1, dtype=np.float32)
                decoded += len(block)
        except DataError:
            raise
        except Exception as exc:
            raise unreadable(exc) from exc
        return wave[:decoded], rate

    @staticmethod
    def _check_decoded(path: Path, frames: int, channels: int, rate: int) -> None:
        if frames * channels > MAX_DECODED:
            raise DataError(
                f"cannot read audio {path}: {frames} frames of {channels} channels at {rate} Hz "
                f"({frames / max(rate, 1):.0f} s), over the {MAX_DECODED} values a sound file "
                "may decode to (a clip is seconds long: cut the recording)"
            )

    def resample(self, wave: np.ndarray, rate: float) -> np.ndarray:
        """``wave`` recorded at ``rate`` Hz as float32 at :attr:`sample_rate` (soxr, high
        quality): a file's samples (:meth:`load`) and a ROS stream's (``takes_waveform``)."""
        if rate != self.sample_rate:
            import librosa

            wave = librosa.resample(
                np.asarray(wave, dtype=np.float32),
                orig_sr=rate,
                target_sr=self.sample_rate,
                res_type="soxr_hq",
            )
        return np.ascontiguousarray(wave, dtype=np.float32)

    def _fix_length(self, wave: np.ndarray) -> np.ndarray:
        """Centre-pad with zeros or centre-trim ``wave`` to :attr:`n_samples`."""
        n = self.n_samples
        if len(wave) >= n:
            start = (len(wave) - n) // 2
            return wave[start : start + n]
        before = (n - len(wave)) // 2
        return np.pad(wave, (before, n - len(wave) - before))

    def _spectrogram(self, wave: np.ndarray) -> np.ndarray:
        """Standardised log-mel spectrogram ``(n_mels, n_frames)`` of one fixed-length clip.

        Computed one clip at a time: librosa's batched STFT can differ from a single clip's in
        the last bit, and a sample's features must not depend on the batch it came in. Every
        step after the FFT is made of operations whose result does not depend on the CPU
        (:func:`_mel_power`, :func:`_log10`), so one file prepares to the same bits on every
        machine with the same library versions, and so keys the same cached extractor: a BLAS
        product picks its kernel by CPU (OpenBLAS's Haswell, SkylakeX, Sandybridge kernels
        round differently) and numpy's ``log10`` and complex ``abs`` by its SIMD dispatch.
        """
        import librosa

        stft = librosa.stft(
            wave,
            n_fft=self.n_fft,
            hop_length=self.hop_length,
            window=_hann(self.n_fft),
            center=True,
            pad_mode="constant",
        )
        power = stft.real.astype(np.float64) ** 2 + stft.imag.astype(np.float64) ** 2
        mel = _mel_power(self._mel_bands(), power)
        # dB relative to the clip's own peak, floored top_db below it
        db = 10.0 * _log10(np.maximum(mel, 1e-10))
        db = np.maximum(db, db.max() - self.top_db)
        if db.min() == db.max():  # silence (a float64 mean of equal values is not exact)
            return np.zeros(db.shape, dtype=np.float32)
        std = db.std()
        return ((db - db.mean()) / max(float(std), 1e-6)).astype(np.float32)

    def _mel_bands(self) -> tuple[np.ndarray, np.ndarray]:
        """The mel filter bank: each band's bins and weights (:func:`_mel_bank`)."""
        return _mel_bank(self.sample_rate, self.n_fft, self.n_mels)

    def prepare(
        self, raws: Sequence[np.ndarray], state: dict[str, np.ndarray] | None
    ) -> np.ndarray:
        """Return float32 ``(N, 1, n_mels, n_frames)`` standardised log-mel spectrograms."""
        waves = np.empty((len(raws), self.n_samples), dtype=np.float32)
        for i, raw in enumerate(raws):
            if not isinstance(raw, np.ndarray) or raw.ndim != 1:
                shape = getattr(raw, "shape", type(raw).__name__)
                raise DataError(f"audio sample {i}: expected a 1-D waveform, got {shape}")
            if raw.size == 0:
                raise DataError(f"audio sample {i}: waveform is empty")
            if not np.issubdtype(raw.dtype, np.floating) or not np.all(np.isfinite(raw)):
                raise DataError(f"audio sample {i}: waveform must be finite floats")
            waves[i] = self._fix_length(raw.astype(np.float32, copy=False))
        if len(raws) == 0:
            return np.empty((0, 1, self.n_mels, self.n_frames), dtype=np.float32)
        return np.stack([self._spectrogram(wave) for wave in waves])[:, None]

    def build_network(
        self, input_shape: tuple[int, ...], n_classes: int
    ) -> tuple[nn.ModuleList, nn.Module]:
        """Four Conv2d -> BatchNorm2d -> ReLU blocks, then a small MLP head.

        Blocks 1-2 max-pool by 2; block 3 average-pools to ``POOL3`` (256 values) and block 4
        averages globally (128 values), so the last two blocks give 384 features whatever the
        clip length. Every block ends in ReLU (or pooling of it): features are nonnegative.
        """
        if len(input_shape) != 3:
            raise ValueError(f"audio network needs (1, mels, frames) input, got {input_shape}")
        from torch import nn

        c1, c2, c3, c4 = CHANNELS
        blocks = nn.ModuleList(
            [
                _conv_block(input_shape[0], c1, nn.MaxPool2d(2)),
                _conv_block(c1, c2, nn.MaxPool2d(2)),
                _conv_block(c2, c3, nn.AdaptiveAvgPool2d(POOL3)),
                _conv_block(c3, c4, nn.AdaptiveAvgPool2d(1)),
            ]
        )
        x = dry_run(blocks, input_shape)
        head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(int(x[0].numel()), HEAD_HIDDEN),
            nn.ReLU(inplace=True),
            nn.Linear(HEAD_HIDDEN, n_classes),
        )
        return blocks, head

    def augment(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """A random view of each standardised log-mel clip ``(N, 1, mels, frames)``: shifted
        in time (circularly), then one span of frames and one of mel bands set to 0, the
        clip's mean (SpecAugment's masks, Park et al. 2019): an utterance a little early or
        late, with a band or an instant lost."""
        import torch

        n, _, mels, frames = x.shape
        shift = torch.randint(-AUGMENT["shift"], AUGMENT["shift"] + 1, (n, 1), generator=generator)
        cols = (torch.arange(frames)[None, :] - shift) % frames
        x = torch.gather(x, 3, cols.to(x.device)[:, None, None, :].expand(n, 1, mels, frames))
        keep = torch.ones(n, 1, mels, frames)
        masks = ((3, frames, AUGMENT["time_mask"]), (2, mels, AUGMENT["mel_mask"]))
        for axis, size, width in masks:
            w = torch.randint(0, width + 1, (n, 1), generator=generator)
            lo = (torch.rand(n, 1, generator=generator) * (size - w + 1)).long()
            pos = torch.arange(size)[None, :]
            hit = ((pos >= lo) & (pos < lo + w)).float()
            keep = keep * (1 - (hit[:, None, None, :] if axis == 3 else hit[:, None, :, None]))
        return x * keep.to(x.device)

    def auxiliary(
        self, x: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each clip as it is, reversed in time, flipped in frequency or both (:data:`FLIPS`),
        and which: the spectrogram's counterpart of the image rotations (both flips are a half
        turn). A time shift would not do: clips are centred, so it tells only where a word is."""
        import torch

        k = torch.randint(0, len(FLIPS), (len(x),), generator=generator)
        time = torch.tensor([t for t, _ in FLIPS])[k].to(x.device)[:, None, None, None]
        freq = torch.tensor([f for _, f in FLIPS])[k].to(x.device)[:, None, None, None]
        x = torch.where(time, x.flip(3), x)
        return torch.where(freq, x.flip(2), x), k

    def config(self) -> dict[str, Any]:
        """Preprocessing, architecture and optimiser settings: the weight cache key."""
        return {
            **super().config(),
            "sample_rate": self.sample_rate,
            "resample": "soxr_hq",
            "duration": self.duration,
            "fix_length": "centre",
            "n_fft": self.n_fft,
            "hop_length": self.hop_length,
            "n_mels": self.n_mels,
            "mel_range": [0.0, self.sample_rate / 2],
            "top_db": self.top_db,
            "normalise": "per-sample",
            # the same bits on every CPU (:meth:`AudioModality._spectrogram`): another
            # spectrogram than before, so other cached extractors
            "spectrogram": "cpu-independent",
            "channels": list(CHANNELS),
            "pool3": list(POOL3),
            "head_hidden": HEAD_HIDDEN,
            "augment": dict(AUGMENT),
            "auxiliary": "flips",
        }


@cache
def _hann(n: int) -> np.ndarray:
    """The periodic Hann window of ``n`` points (scipy's ``hann``, ``fftbins=True``), each
    point rounded to float32 and held as float64: computed with Python's ``math.cos``, whose
    last-bit differences between CPUs the rounding absorbs, not with numpy's dispatched
    ``cos``."""
    points = [0.5 - 0.5 * math.cos(2.0 * math.pi * i / n) for i in range(n)]
    return np.array(points, dtype=np.float32).astype(np.float64)


@cache
def _mel_bank(rate: int, n_fft: int, n_mels: int) -> tuple[np.ndarray, np.ndarray]:
    """librosa's Slaney mel filter bank over 0 Hz to Nyquist in float32 (its rounding
    absorbs the last-bit differences of numpy's ``log`` and ``exp`` between CPUs), as the
    bins each band spans ``(n_mels, width)`` (from its first nonzero bin on, clipped to the
    last bin) and their weights there (float64, zero past the band's end)."""
    import librosa

    bank = librosa.filters.mel(
        sr=rate, n_fft=n_fft, n_mels=n_mels, fmin=0.0, fmax=rate / 2, dtype=np.float32
    ).astype(np.float64)
    starts = [int(np.flatnonzero(row)[0]) if row.any() else 0 for row in bank]
    ends = [int(np.flatnonzero(row)[-1]) + 1 if row.any() else 0 for row in bank]
    width = max(1, max(e - s for s, e in zip(starts, ends, strict=True)))
    bins = np.minimum(np.array(starts)[:, None] + np.arange(width), bank.shape[1] - 1)
    weights = np.take_along_axis(bank, bins, axis=1)
    weights[np.array(starts)[:, None] + np.arange(width) >= np.array(ends)[:, None]] = 0.0
    return bins, weights


def _mel_power(bank: tuple[np.ndarray, np.ndarray], power: np.ndarray) -> np.ndarray:
    """The mel bands' power ``(n_mels, frames)``: per band the weighted sum over its bins of
    ``power`` ``(bins, frames)``, in float64, by elementwise products and a reduction over
    the bin axis (a zero weight adds an exact zero), never by a BLAS product, whose kernel,
    and so whose rounding, depends on the CPU."""
    bins, weights = bank
    return np.add.reduce(weights[:, :, None] * power[bins], axis=1)


#: ln 2 and 1 / ln 10 in float64
_LN2 = 0.6931471805599453
_INV_LN10 = 0.43429448190325176
#: terms of the series of atanh used by :func:`_log10` (|s| <= 0.172: 1e-19 left over)
_ATANH_TERMS = 13


def _log10(x: np.ndarray) -> np.ndarray:
    """``log10(x)`` for positive finite ``x``, in float64, to about 1e-16 relative, from exact
    steps only (``frexp``, ``+ - * /``), so the same bits on any CPU: numpy's own ``log10``
    takes a SIMD routine chosen by the CPU (AVX512 machines round otherwise). ``x = m 2^e``
    with ``m`` in [sqrt(1/2), sqrt(2)); ``ln m = 2 atanh(s)``, ``s = (m - 1) / (m + 1)``."""
    m, e = np.frexp(np.asarray(x, dtype=np.float64))
    low = m < math.sqrt(0.5)
    m = np.where(low, m * 2.0, m)
    e = e - low
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    series = np.full_like(s, 1.0 / (2 * _ATANH_TERMS - 1))
    for k in range(_ATANH_TERMS - 2, -1, -1):
        series = series * s2 + 1.0 / (2 * k + 1)
    return (2.0 * s * series + e * _LN2) * _INV_LN10


def _conv_block(in_ch: int, out_ch: int, pool: nn.Module) -> nn.Sequential:
    """3x3 Conv2d -> BatchNorm2d -> ReLU -> ``pool``: one feature-extracting block."""
    from torch import nn

    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, kernel_size=3, padding=1),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
        pool,
    )


@hookimpl
def clfusion_modalities() -> list[Any]:
    """Register the audio modality."""
    return [AudioModality()]
