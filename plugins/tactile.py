"""Tactile and proprioceptive time series (flex, force, joint encoders, taxels) for a Conv1d.

A grasp comes off a robot as a multichannel series whose length depends on how long the grasp
took and whose channel count depends on the sensor. ``prepare`` makes every sample of a domain
the same shape by resampling each channel to :attr:`TactileModality.steps` time steps (linear
interpolation over the grasp's duration; 150 as the paper, 150 steps x 4 sensors = 600 values)
and scales each channel to 0-1 with the minimum and maximum that :meth:`~TactileModality.
fit_prepare` measured on the **pre-training samples only** (the runner passes that state), so
test data never shapes the preprocessing.

The extractor is the paper's Table 1 "domain 2" stack: three Conv1d -> BatchNorm1d ->
LeakyReLU(0.01) blocks (512, 256, 128 channels), then a Flatten / Linear 256 + ReLU / Linear
classes head used only for pre-training. LeakyReLU lets features go (slightly) negative;
:func:`clfusion_strategies.common.prototypes.tukey` keeps the sign, so FeCAM's transform stays
monotonic.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.core.errors import DataError, SampleError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.modality import ModalityBase, dry_run

if TYPE_CHECKING:  # torch is imported where the network is built, not by `clfusion list`
    from torch import nn

#: (out_channels, kernel, stride, padding) of each block, as in the paper's Table 1 (domain 2).
CONV_LAYERS: tuple[tuple[int, int, int, int], ...] = (
    (512, 3, 1, 1),
    (256, 3, 2, 1),
    (128, 3, 2, 1),
)
#: hidden width of the pre-training head (Table 1: Linear 256 + ReLU, Linear classes).
HEAD_HIDDEN = 256
#: negative slope of every block's LeakyReLU (Table 1).
LEAKY_SLOPE = 0.01


FLOAT32_MAX = float(np.finfo(np.float32).max)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_csv(path: Path) -> np.ndarray:
    """Read a tactile CSV: one header row of channel names, then one row per time step.

    Returns float64 ``(steps, channels)``. Rows are numbered as in an editor (the header is row
    1; blank lines count but are skipped). Every problem is a :class:`DataError` naming the
    file, and the row and column where there is one, because a half-read series would
    otherwise train silently on the wrong numbers.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror or type(exc).__name__}") from None
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    records = _records(text, path)
    header_line, header = records[0]
    names = [cell.strip() for cell in header]
    if all(_is_number(name) for name in names):
        raise DataError(
            f"{path} row {header_line}: the first row holds numbers, but it must name the "
            "channels (add a header row such as flex1,flex2,force1,force2)"
        )
    if len(records) == 1:
        raise DataError(f"{path}: no data rows (only the header row {','.join(names)!r})")
    values = np.empty((len(records) - 1, len(names)), dtype=np.float64)
    for r, (number, record) in enumerate(records[1:]):
        if len(record) != len(names):
            raise DataError(
                f"{path} row {number}: {len(record)} cells but the header has {len(names)} "
                "channels (every row must give one value per channel)"
            )
        for c, cell in enumerate(record):
            where = f"{path} row {number}, column {c + 1} ({names[c] or 'unnamed'})"
            values[r, c] = _cell_value(cell.strip(), where)
    return values


def _records(text: str, path: Path) -> list[tuple[int, list[str]]]:
    """The CSV's non-blank records with their editor row numbers; at least one, or raise."""
    reader = csv.reader(io.StringIO(text, newline=""))
    records: list[tuple[int, list[str]]] = []
    line = 1
    try:
        for record in reader:
            if any(cell.strip() for cell in record):
                records.append((line, record))
            line = reader.line_num + 1
    except csv.Error as exc:
        raise DataError(f"{path} row {line}: cannot parse CSV ({exc})") from None
    if not records:
        raise DataError(
            f"{path}: empty CSV (expected a header row of channel names, then one row per "
            "time step)"
        )
    return records


def _cell_value(cell: str, where: str) -> float:
    """One stripped cell as a finite number within float32's range, or a DataError at ``where``."""
    if not cell:
        raise DataError(f"{where}: empty cell (every time step needs every channel)")
    try:
        value = float(cell)
    except ValueError:
        raise DataError(f"{where}: {cell!r} is not a number") from None
    if not math.isfinite(value):
        raise DataError(f"{where}: {cell!r} is not a finite number")
    if abs(value) > FLOAT32_MAX:
        raise DataError(f"{where}: {cell!r} is beyond float32's range (about 3.4e38)")
    return value


def read_npy(path: Path) -> np.ndarray:
    """Read a tactile ``.npy``: ``(steps, channels)`` or ``(steps,)`` for a single channel.

    Loaded with ``allow_pickle=False``: a data file must never be able to run code.
    """
    path = Path(path)
    try:
        array = np.load(path, allow_pickle=False)
    except Exception as exc:  # OSError, ValueError (pickled or corrupt), EOFError, ...
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"cannot read {path}: {reason}") from None
    if not isinstance(array, np.ndarray):  # an .npz archive opens as an NpzFile
        if hasattr(array, "close"):
            array.close()
        raise DataError(f"cannot read {path}: an .npz archive, expected one .npy array")
    try:
        return _as_series(array)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from None


def _as_series(raw: Any) -> np.ndarray:
    """``raw`` as a finite float64 ``(steps, channels)`` array; ``ValueError`` says why not."""
    if not isinstance(raw, np.ndarray):
        raise ValueError(f"expected a (steps, channels) array, got {type(raw).__name__}")
    if raw.ndim == 1:
        raw = raw[:, None]
    if raw.ndim != 2:
        raise ValueError(f"expected a (steps, channels) array, got shape {raw.shape}")
    if raw.shape[0] == 0 or raw.shape[1] == 0:
        raise ValueError(f"no values (shape {raw.shape})")
    if not (raw.dtype == np.bool_ or np.issubdtype(raw.dtype, np.number)) or np.iscomplexobj(raw):
        raise ValueError(f"values must be real numbers, got dtype {raw.dtype}")
    series = raw.astype(np.float64)
    if not np.all(np.isfinite(series)):
        step, channel = (int(v[0]) for v in np.nonzero(~np.isfinite(series)))
        raise ValueError(f"non-finite value at time step {step}, channel {channel}")
    # the network runs in float32: a larger magnitude is no sensor reading, and would
    # become an infinite input (or an infinite scaling span) on the way there
    if np.abs(series).max() > FLOAT32_MAX:
        step, channel = (int(v[0]) for v in np.nonzero(np.abs(series) > FLOAT32_MAX))
        raise ValueError(
            f"value {series[step, channel]:g} at time step {step}, channel {channel} is "
            "beyond float32's range (about 3.4e38)"
        )
    return series


class TactileModality(ModalityBase):
    """Multichannel time series (CSV with a header row, or ``.npy`` T x C) -> Conv1d features.

    ``load`` returns float64 ``(steps, channels)``; :meth:`prepare` returns float32
    ``(N, channels, steps)`` (channels first, as Conv1d expects), each channel min-max scaled
    with the pre-training statistics. Values outside the fitted range are **not** clipped: a
    test grasp pressing harder than any pre-training grasp keeps a value above 1, because
    clipping would make every such grasp look alike and hide exactly the deviation a
    classifier can use. The Gaussian noise of ``clfusion bench --noise`` is in these units.
    """

    name = "tactile"
    description = "time series (csv with header / npy, T x C, any length) -> 150-step Conv1d"
    extensions = (".csv", ".npy")
    #: a sample is a (steps, channels) series: over ROS, one message per reading
    takes_readings = True
    #: time steps every channel is resampled to (paper: 150).
    steps = 150
    # iCub grasps: 40 pre-training series of 9 or 60 channels; about 0.1 s an epoch on 2 CPU
    # cores. Training accuracy reaches 100% well before 40 epochs; the rest steadies BatchNorm.
    epochs = 40
    batch_size = 16
    lr = 1e-3

    def load(self, path: Path) -> np.ndarray:
        """Decode one ``.csv`` or ``.npy`` file into float64 ``(steps, channels)``."""
        path = Path(path)
        if path.suffix.lower() == ".csv":
            return read_csv(path)
        return read_npy(path)

    # -- preparation ---------------------------------------------------------------------
    def _series(self, raws: Sequence[Any]) -> list[np.ndarray]:
        out = []
        for i, raw in enumerate(raws):
            try:
                out.append(_as_series(raw))
            except ValueError as exc:
                raise SampleError(self.name, i, str(exc)) from None
        return out

    def _check_channels(self, series: list[np.ndarray], expected: int | None, why: str) -> int:
        """Every sample must have ``expected`` channels (default: the most common count).

        A domain is one sensor: a file with another channel count is a different sensor or a
        broken export, and resampling it alongside the others would mix meanings silently.
        """
        if expected is None:
            counts = Counter(s.shape[1] for s in series)
            top = max(counts.values())
            expected = next(s.shape[1] for s in series if counts[s.shape[1]] == top)
            why = "the rest of its domain has"
        for i, s in enumerate(series):
            if s.shape[1] != expected:
                raise SampleError(
                    self.name, i, f"{s.shape[1]} channels, but {why} {expected} channels"
                )
        return expected

    def _resample(self, series: np.ndarray) -> np.ndarray:
        """Linear interpolation of every channel onto :attr:`steps` evenly spaced instants
        spanning the whole series (first and last step kept); one step becomes a constant."""
        n = series.shape[0]
        if n == 1:
            return np.repeat(series, self.steps, axis=0)
        old = np.linspace(0.0, 1.0, n)
        new = np.linspace(0.0, 1.0, self.steps)
        return np.stack([np.interp(new, old, series[:, c]) for c in range(series.shape[1])], 1)

    def fit_prepare(self, raws: Sequence[Any]) -> dict[str, np.ndarray] | None:
        """Per-channel minimum and maximum of the resampled pre-training series.

        Measured after resampling, so the pre-training inputs span exactly [0, 1].
        """
        series = self._series(raws)
        if not series:
            return None
        self._check_channels(series, None, "")
        stacked = np.concatenate([self._resample(s) for s in series])
        return {"min": stacked.min(axis=0), "max": stacked.max(axis=0)}

    def prepare(self, raws: Sequence[Any], state: dict[str, np.ndarray] | None) -> np.ndarray:
        """Return float32 ``(N, channels, steps)``.

        With ``state`` (from :meth:`fit_prepare`) each channel becomes ``(x - min) / (max -
        min)``; a channel constant in pre-training (max = min) is only shifted by its minimum.
        With ``state=None`` the series are resampled but not scaled.
        """
        series = self._series(raws)
        if not series:
            channels = 0 if state is None else len(state["min"])
            return np.empty((0, channels, self.steps), dtype=np.float32)
        if state is None:
            self._check_channels(series, None, "")
        else:
            self._check_channels(series, len(state["min"]), "pre-training samples have")
        out = np.stack([self._resample(s) for s in series])  # (N, steps, C)
        if state is not None:
            lo = np.asarray(state["min"], dtype=np.float64)
            span = np.asarray(state["max"], dtype=np.float64) - lo
            with np.errstate(over="ignore", invalid="ignore"):
                out = (out - lo) / np.where(span > 0, span, 1.0)
        with np.errstate(over="ignore", invalid="ignore"):
            prepared = np.ascontiguousarray(out.transpose(0, 2, 1), dtype=np.float32)
        # finite float64 values can still leave float32's range (1e300 in a CSV), or overflow
        # when scaled: refused here, never handed to the network as infinities
        finite = np.isfinite(prepared).reshape(len(prepared), -1).all(axis=1)
        if not finite.all():
            raise SampleError(
                self.name,
                int(np.flatnonzero(~finite)[0]),
                "values too large to prepare (beyond float32's range of about 3.4e38 once "
                "resampled and scaled)",
            )
        return prepared

    # -- network -------------------------------------------------------------------------
    def build_network(
        self, input_shape: tuple[int, ...], n_classes: int
    ) -> tuple[nn.ModuleList, nn.Module]:
        """Table 1 domain-2 blocks for ``input_shape`` = ``(channels, steps)`` and the head.

        The head's input width is found by a dry run in eval mode (no BatchNorm update, no
        random numbers drawn, so the seeded initialisation stays reproducible).
        """
        if len(input_shape) != 2:
            raise ValueError(f"tactile network needs (channels, steps) input, got {input_shape}")
        from torch import nn

        blocks = nn.ModuleList()
        in_ch = input_shape[0]
        for out_ch, kernel, stride, padding in CONV_LAYERS:
            blocks.append(
                nn.Sequential(
                    nn.Conv1d(in_ch, out_ch, kernel_size=kernel, stride=stride, padding=padding),
                    nn.BatchNorm1d(out_ch),
                    nn.LeakyReLU(LEAKY_SLOPE),
                )
            )
            in_ch = out_ch
        x = dry_run(blocks, input_shape)
        head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(int(x[0].numel()), HEAD_HIDDEN),
            nn.ReLU(),
            nn.Linear(HEAD_HIDDEN, n_classes),
        )
        return blocks, head

    def config(self) -> dict[str, Any]:
        """Preprocessing, architecture and optimiser settings: the weight cache key."""
        return {
            **super().config(),
            "steps": self.steps,
            "resample": "linear",
            "scale": "minmax-pretrain-unclipped",
            "conv_layers": [list(layer) for layer in CONV_LAYERS],
            "leaky_slope": LEAKY_SLOPE,
            "head_hidden": HEAD_HIDDEN,
        }


@hookimpl
def clfusion_modalities() -> list[Any]:
    """Register the tactile modality."""
    return [TactileModality()]
