"""Grasp windows: the samples of one grasp, delimited by the actuation command or by a fixed
duration, their prediction, and their writing as a manifest folder. No ROS import: the live
node and ``ros export`` (a bag read offline) cut windows with the same :class:`Windower`.

The live node extracts a frames domain's samples while the window is still open
(:func:`extract_pending`, a few frames at a time as they arrive), so a window holds feature
rows (:class:`Extracted`), not raw frames, and a readings domain's series so far after each
reading (:func:`extract_ahead`, kept as :class:`Ahead`), so its close costs only what is
left: the last frames, a series that got a reading since, one clip per waveform domain, and
the scoring.
Extractors are frozen and in eval mode, so a frame's features do not depend on when, or in
which batch, it was extracted.
"""

from __future__ import annotations

import csv
import io
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.errors import ClfusionError
from clfusion.experiment import fusion
from clfusion.ros.decode import finite

#: frames extracted at most per call of :func:`extract_pending` (the node's loop runs every
#: 5 ms, so at 20 Hz a call finds one or two)
BATCH = 16


@dataclass(frozen=True)
class Extracted:
    """One frame already through its domain's extractor and scored: its feature row, its
    class scores and the model that scored it (a model ``ros learn`` replaced meanwhile
    scores it again at the close)."""

    row: np.ndarray
    scores: np.ndarray
    model: Any = field(repr=False, compare=False)


@dataclass(frozen=True)
class Ahead:
    """A readings domain's feature row and scores computed while its window was open (or
    waiting for in-flight samples), from exactly ``samples`` (held, so compared by identity
    and never mistaken for others) by ``model``: the close uses them when the window still
    holds just those samples for that model, and extracts afresh otherwise. A series is
    resampled over its whole length, so its features cannot be built up reading by reading;
    the series so far is extracted again after each new reading instead, and the close
    usually finds the result ready. ``rows`` ``None``: it could not be extracted (the close
    extracts again and says why)."""

    samples: tuple[Any, ...]
    rows: np.ndarray | None
    scores: np.ndarray | None
    model: Any = field(repr=False, compare=False)

    def fits(self, got: list[Any] | tuple[Any, ...], model: Any) -> bool:
        """Whether this was computed by ``model`` from exactly the samples ``got``."""
        return (
            self.model is model
            and len(got) == len(self.samples)
            and all(a is b for a, b in zip(got, self.samples, strict=True))
        )


@dataclass
class Window:
    """One grasp: per domain its samples in arrival order (raw, or :class:`Extracted`), with
    their times (seconds)."""

    index: int
    start: float
    end: float = float("nan")
    samples: dict[str, list[Any]] = field(default_factory=dict)
    #: ``actuation`` (the finger opened) or ``duration`` (no actuation: fixed length)
    closed_by: str = ""
    #: the replayed truth current when the window closed (``ros export``), if any
    truth: dict[str, Any] | None = None
    #: per domain, samples timed by their ``header.stamp`` (the others: by their arrival)
    stamped: dict[str, int] = field(default_factory=dict)
    #: per domain, the feature rows the prediction used (set by :func:`predict_window`)
    features: dict[str, np.ndarray] = field(default_factory=dict)
    #: why a sample of the window could not be extracted (the window is then not predicted)
    error: str | None = None
    #: per readings domain, its series extracted ahead of the close (:func:`extract_ahead`)
    ahead: dict[str, Ahead] = field(default_factory=dict, repr=False)
    _seen: dict[str, int] = field(default_factory=dict, repr=False)
    _stride: dict[str, int] = field(default_factory=dict, repr=False)

    def add(self, domain: str, value: Any, cap: int, stamped: bool = False) -> None:
        """Keep at most ``cap`` samples of a domain (0: all): past it every second kept one
        is dropped and only every ``stride``-th arrival is kept from then on (the stride
        doubles), so a long window stays spread evenly and bounded."""
        self.stamped[domain] = self.stamped.get(domain, 0) + bool(stamped)
        seen = self._seen.get(domain, 0)
        self._seen[domain] = seen + 1
        stride = self._stride.get(domain, 1)
        if seen % stride:
            return
        kept = self.samples.setdefault(domain, [])
        kept.append(value)
        if cap and len(kept) > cap:
            del kept[1::2]
            self._stride[domain] = 2 * stride

    def counts(self) -> dict[str, int]:
        return {d: len(v) for d, v in self.samples.items()}

    def clock(self) -> str:
        """``header.stamp`` when every sample was timed by its stamp, ``arrival`` when none
        was, ``mixed`` otherwise (the prediction JSON's ``clock``)."""
        seen, stamped = sum(self._seen.values()), sum(self.stamped.values())
        if seen and stamped == seen:
            return "header.stamp"
        return "mixed" if stamped else "arrival"

    def pending(self, domain: str, limit: int = BATCH) -> list[np.ndarray]:
        """Up to ``limit`` raw samples of ``domain`` not yet extracted, oldest first."""
        return [s for s in self.samples.get(domain, []) if not isinstance(s, Extracted)][:limit]

    def replace(self, domain: str, raws: list[Any], done: list[Extracted] | None) -> None:
        """Put the extracted ``done`` of ``raws`` where those samples are still kept (one may
        have been dropped by the cap meanwhile: its row is then dropped too); ``done``
        ``None`` drops them (they could not be extracted)."""
        where = {id(r): i for i, r in enumerate(raws)}  # raws hold them: the ids stay unique
        kept = self.samples.get(domain, [])
        out = []
        for s in kept:
            i = where.get(id(s))
            if i is None:
                out.append(s)
            elif done is not None:
                out.append(done[i])
        kept[:] = out


class Windower:
    """Cuts a stream of samples into windows.

    Until an actuation command arrives, a window starts at its first sample and lasts
    ``duration`` seconds. Once one has arrived, a window runs from the command that closes the
    finger (value above ``threshold``) to the one that opens it; samples between grasps are
    counted in :attr:`outside` and not used. ``cap`` bounds the samples kept per domain,
    except the domains in ``uncapped`` (a waveform's chunks are all kept: dropping one would
    cut the sound).

    Samples are placed by their time: a stamped one (``header.stamp``) may arrive after the
    window it was taken in has closed. So a closed window is handed out by :meth:`pop` only
    once the longest recent transport delay of stamped samples (arrival minus stamp) has
    passed, and a sample arriving meanwhile joins it; one timed before any window still open
    to it is counted in :attr:`late` and not used.
    """

    def __init__(
        self,
        duration: float,
        threshold: float = 0.5,
        cap: int = 0,
        uncapped: frozenset[str] = frozenset(),
    ) -> None:
        self.duration = duration
        self.threshold = threshold
        self.cap = cap
        self.uncapped = uncapped
        self.actuated = False
        self.grasping = False
        self.current: Window | None = None
        self.done: deque[Window] = deque()
        self.outside = 0
        self.late = 0
        self.count = 0
        self.last_end = -float("inf")
        #: recent transport delays of stamped samples (s)
        self.lags: deque[float] = deque(maxlen=100)
        self.truth: dict[str, Any] | None = None

    def sample(
        self,
        domain: str,
        t: float,
        value: Any,
        stamped: bool = False,
        arrival: float | None = None,
    ) -> None:
        if stamped and arrival is not None:
            self.lags.append(max(0.0, arrival - t))
        self.tick(t)
        cap = 0 if domain in self.uncapped else self.cap
        opened = self.current.start if self.current is not None else self.last_end
        if t < opened:
            closed = next((w for w in self.done if w.start <= t < w.end), None)
            if closed is None:
                self.late += 1
            else:
                closed.add(domain, value, cap, stamped)
            return
        if self.actuated and not self.grasping:
            self.outside += 1
            return
        if self.current is None:
            self._open(t)
        assert self.current is not None
        self.current.add(domain, value, cap, stamped)

    def actuation(self, t: float, value: float) -> None:
        closing = value > self.threshold
        if not self.actuated:
            self.actuated = True
            if self.current is not None:  # a fixed window cut short: actuation takes over
                self._close(t, "duration")
        if closing and not self.grasping:
            self._open(t)
        elif not closing and self.grasping and self.current is not None:
            self._close(t, "actuation")
        self.grasping = closing

    def tick(self, t: float) -> None:
        """Close a fixed-duration window whose time is up (called by the node's loop)."""
        cur = self.current
        if cur is not None and not self.actuated and t >= cur.start + self.duration:
            self._close(cur.start + self.duration, "duration")

    def flush(self, t: float) -> None:
        """Close the open window (the end of a bag)."""
        if self.current is not None and self.current.samples:
            self._close(t, "actuation" if self.actuated else "duration")

    def pop(self, now: float | None = None) -> list[Window]:
        """The closed windows whose stamped samples cannot still be in flight at ``now``
        (``None``: every closed window, as at the end of a bag)."""
        wait = max(self.lags, default=0.0)
        out = []
        while self.done and (now is None or self.done[0].end + wait <= now):
            out.append(self.done.popleft())
        return out

    def due(self) -> float | None:
        """When :meth:`pop` will hand out the first closed window at the earliest (``None``:
        none is closed): its end plus the longest recent transport delay."""
        if not self.done:
            return None
        return self.done[0].end + max(self.lags, default=0.0)

    def _open(self, t: float) -> None:
        self.current = Window(self.count, t)
        self.count += 1

    def _close(self, t: float, why: str) -> None:
        cur, self.current = self.current, None
        if cur is None:
            return
        cur.end, cur.closed_by, cur.truth = t, why, self.truth
        self.last_end = max(self.last_end, t)
        self.done.append(cur)


# -- prediction ----------------------------------------------------------------------------


def window_raws(modality: Any, samples: list[np.ndarray]) -> list[np.ndarray]:
    """A domain's samples as the modality's raw samples: the readings of a window of a
    ``takes_readings`` modality are one ``(steps, channels)`` series (tactile: the model
    resamples it to its steps); frames are one sample each."""
    return [np.stack(samples)] if capabilities.has(modality, "takes_readings") else list(samples)


def waveform(modality: Any, chunks: list[np.ndarray], rate: float | None) -> np.ndarray:
    """A ``takes_waveform`` domain's chunks as one waveform at the modality's own rate: joined
    in arrival order and resampled from ``rate`` (the publisher's declared rate, Hz) by the
    modality's ``resample`` (the one its ``load`` uses for a file at another rate)."""
    wave = np.concatenate([np.asarray(c, dtype=np.float32).ravel() for c in chunks])
    if rate is None or float(rate) == float(modality.sample_rate):
        return wave
    return modality.resample(wave, rate)


def extract(model: Any, window: Window, name: str, raws: list[Any], first: int = 0) -> np.ndarray:
    """Feature rows of raw samples of ``name`` (through the model's frozen extractor);
    ``first``: the number of the first one in the window (for an error's origin)."""
    origins = [f"window {window.index} {name} sample {first + i}" for i in range(len(raws))]
    return model.domains[name].features(raws, model.layers, origins)


def extract_pending(model: Any, window: Window, name: str, lock: Any, limit: int = BATCH) -> int:
    """Extract and score up to ``limit`` raw frames of ``name`` in the open ``window``: taken
    under ``lock`` (the callbacks append under it), extracted outside it, put back under it
    (a frame's scores depend on that frame only, so they can be computed early). Returns
    how many; frames the extractor refuses are dropped and set ``window.error`` (the window is
    then not predicted, as it would not have been at its close)."""
    with lock:
        raws = window.pending(name, limit)
        first = sum(isinstance(s, Extracted) for s in window.samples.get(name, []))
    if not raws:
        return 0
    try:
        rows = extract(model, window, name, raws, first)
        scores = model.strategy.decision_function(rows, name)
    except ClfusionError as exc:
        with lock:
            window.error = str(exc)
            window.replace(name, raws, None)
        return 0
    done = [Extracted(r, c, model) for r, c in zip(rows, scores, strict=True)]
    with lock:
        window.replace(name, raws, done)
    return len(raws)


def extract_ahead(model: Any, window: Window, name: str, lock: Any) -> bool:
    """Extract and score the series of readings domain ``name`` held so far in ``window``
    (snapshot taken under ``lock``), unless that was done for exactly these samples already
    (:class:`Ahead`). Returns whether it extracted. A failure is kept as such, not retried
    until a reading more arrives: the close extracts again and reports it."""
    with lock:
        got = tuple(window.samples.get(name) or ())
        ahead = window.ahead.get(name)
    if not got or (ahead is not None and ahead.fits(got, model)):
        return False
    modality = registry.lookup("modalities", model.domains[name].modality)
    rows: np.ndarray | None
    scores: np.ndarray | None
    try:
        rows = extract(model, window, name, window_raws(modality, list(got)))
        scores = model.strategy.decision_function(rows, name)
    except (ClfusionError, ValueError):
        rows = scores = None
    with lock:
        window.ahead[name] = Ahead(got, rows, scores, model)
    return True


def _ready(model: Any, window: Window, name: str) -> Ahead | None:
    """The domain's :class:`Ahead` where it fits the window's samples now and was extracted
    and scored (both, or neither: :func:`extract_ahead`), else ``None``."""
    ahead = window.ahead.get(name)
    got = window.samples.get(name) or []
    if ahead is None or ahead.rows is None or ahead.scores is None or not ahead.fits(got, model):
        return None
    return ahead


def domain_features(model: Any, window: Window, name: str, rate: float | None = None) -> np.ndarray:
    """The feature rows of a domain's samples in the window, in order: rows extracted while
    it was open (:class:`Extracted`) and the rest extracted now (a series extracted ahead,
    :class:`Ahead`, is :func:`predict_window`'s to reuse, with its scores)."""
    got = window.samples.get(name) or []
    modality = registry.lookup("modalities", model.domains[name].modality)
    if capabilities.has(modality, "takes_waveform"):
        return extract(model, window, name, [waveform(modality, got, rate)])
    done = sum(isinstance(s, Extracted) for s in got)
    raws = window_raws(modality, [s for s in got if not isinstance(s, Extracted)])
    fresh = extract(model, window, name, raws, done) if raws else None
    if not done:
        assert fresh is not None
        return fresh
    rest = iter(fresh if fresh is not None else [])  # frames: keep the window's order
    return np.stack([s.row if isinstance(s, Extracted) else next(rest) for s in got])


def predict_window(
    model: Any, window: Window, domains: list[str], rates: dict[str, float] | None = None
) -> dict[str, Any]:
    """The JSON record of one window: per domain with samples the mean of its samples'
    scores, its p-value and flag (:meth:`Model.known_pvalue`), and the domains' samples fused
    by :meth:`Model.fuse` (the fused posterior), as ``clfusion predict`` fuses a group and
    ``bench`` its fused accuracy; the window is unknown by every domain's p-values combined
    (:meth:`Model.observation_unknown`, ``predict``'s ``fused_unknown``). The feature rows
    used are kept in ``window.features`` (``ros learn`` learns them). ``rates``: a waveform
    domain's declared sample rate."""
    if window.error is not None:
        raise ValueError(window.error)
    per_domain, parts, seen = {}, [], {}
    for name in domains:
        if not window.samples.get(name):
            continue
        ahead = _ready(model, window, name)
        if ahead is not None:  # the series extracted and scored while the window was open
            F, scores = ahead.rows, ahead.scores
        else:
            F = domain_features(model, window, name, (rates or {}).get(name))
            scores = _scores(model, window.samples[name], F, name)
        window.features[name] = F
        mean = np.mean(scores, axis=0)
        p = float(model.known_pvalue(name, mean[None])[0])
        unknown = bool(fusion.unknown(p, model.alpha))
        per_domain[name] = {"label": _best(model, mean), "unknown": unknown, "p_known": p}
        parts.append(scores)
        seen[name] = scores
    if not parts:
        raise ValueError("window has no samples")
    fused = model.fuse(seen, one=True)[0]
    scored = any(np.isfinite(p).any() for p in parts)
    classes = model.strategy.classes_
    p_known, unknown = model.observation_unknown(seen)
    return {
        "window": window.index,
        "label": _best(model, fused) if scored else None,
        "scores": {model.classes[int(c)]: finite(v) for c, v in zip(classes, fused, strict=True)},
        "unknown": unknown,
        "p_known": p_known,
        "domains": list(per_domain),
        "per_domain": per_domain,
        "samples": {d: len(window.samples.get(d, [])) for d in domains},
        "silent": [d for d in domains if not window.samples.get(d)],
        "closed_by": window.closed_by,
        "clock": window.clock(),
    }


def _scores(model: Any, got: list[Any], F: np.ndarray, name: str) -> np.ndarray:
    """The class scores of a domain's rows ``F``: those of frames scored when extracted, by
    this same model, are kept; the others are computed now."""
    ready = [isinstance(s, Extracted) and s.model is model for s in got]
    if len(got) != len(F) or not any(ready):
        return model.strategy.decision_function(F, name)
    fresh = np.flatnonzero(~np.asarray(ready))
    rows = iter(model.strategy.decision_function(F[fresh], name) if len(fresh) else [])
    return np.stack([s.scores if r else next(rows) for s, r in zip(got, ready, strict=True)])


def _best(model: Any, scores: np.ndarray) -> str | None:
    if not np.isfinite(scores).any():
        return None
    return model.classes[int(model.strategy.classes_[int(np.argmax(scores))])]


# -- windows as a manifest folder -----------------------------------------------------------


def write_windows(
    folder: Path,
    windows: list[tuple[Window, str, str]],
    modality_of: dict[str, str],
    rates: dict[str, float] | None = None,
) -> int:
    """Write ``(window, label, group)`` triples into ``folder`` (created): per window and
    domain the readings of a ``takes_readings`` modality as one CSV (``DOMAIN/GROUP.csv``), a
    ``takes_waveform`` domain's chunks as one WAV at the modality's rate (``DOMAIN/GROUP.wav``;
    ``rates``: the chunks' declared rate, default the modality's), else one PNG per frame, and
    ``manifest.csv`` (split empty, so ``fit`` carves pre-training rows and ``learn`` learns
    them; ``unlabeled`` without a label). Returns the rows written."""
    import cv2

    rows = []
    for window, label, group in windows:
        for domain, samples in window.samples.items():
            if not samples:
                continue
            (folder / domain).mkdir(parents=True, exist_ok=True)
            modality = modality_of[domain]
            split = "" if label else "unlabeled"
            plugin = registry.lookup("modalities", modality)
            if capabilities.has(plugin, "takes_readings"):
                rel = f"{domain}/{group}.csv"
                (folder / rel).write_text(_series_csv(np.stack(samples)))
                rows.append((rel, label, modality, group, split, domain))
                continue
            if capabilities.has(plugin, "takes_waveform"):
                rel = f"{domain}/{group}.wav"
                _write_wav(folder / rel, plugin, samples, (rates or {}).get(domain))
                rows.append((rel, label, modality, group, split, domain))
                continue
            for i, image in enumerate(samples):
                rel = f"{domain}/{group}_{i:04d}.png"
                bgr = (
                    image
                    if image.ndim == 2
                    else np.ascontiguousarray(image[:, :, _BGR[image.shape[2]]])
                )
                cv2.imwrite(str(folder / rel), bgr)
                rows.append((rel, label, modality, group, split, domain))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(("path", "label", "modality", "group", "split", "domain"))
    writer.writerows(rows)
    (folder / "manifest.csv").write_text(buf.getvalue())
    return len(rows)


#: channel order of an RGB(A) frame as OpenCV writes it (BGR(A))
_BGR = {3: [2, 1, 0], 4: [2, 1, 0, 3]}


def _write_wav(path: Path, modality: Any, chunks: list[np.ndarray], rate: float | None) -> None:
    """A waveform domain's chunks as the float WAV the node would classify: joined and
    resampled to the modality's own rate (:func:`waveform`), so ``load`` reads them back
    unchanged."""
    import soundfile as sf

    sf.write(str(path), waveform(modality, chunks, rate), int(modality.sample_rate), "FLOAT")


def _series_csv(series: np.ndarray) -> str:
    header = ",".join(f"c{i}" for i in range(series.shape[1]))
    body = "\n".join(",".join(repr(float(v)) for v in row) for row in series)
    return f"{header}\n{body}\n"
