"""Grasp windows: the samples of one grasp, delimited by the actuation command or by a fixed
duration, their prediction, and their writing as a manifest folder. No ROS import: the live
node and ``ros export`` (a bag read offline) cut windows with the same :class:`Windower`.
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
from clfusion.experiment import fusion
from clfusion.ros.decode import finite


@dataclass
class Window:
    """One grasp: per domain its samples in arrival order, with their times (seconds)."""

    index: int
    start: float
    end: float = float("nan")
    samples: dict[str, list[np.ndarray]] = field(default_factory=dict)
    #: ``actuation`` (the finger opened) or ``duration`` (no actuation: fixed length)
    closed_by: str = ""
    #: the replayed truth current when the window closed (``ros export``), if any
    truth: dict[str, Any] | None = None
    _seen: dict[str, int] = field(default_factory=dict, repr=False)
    _stride: dict[str, int] = field(default_factory=dict, repr=False)

    def add(self, domain: str, value: np.ndarray, cap: int) -> None:
        """Keep at most ``cap`` samples of a domain (0: all): past it every second kept one
        is dropped and only every ``stride``-th arrival is kept from then on (the stride
        doubles), so a long window stays spread evenly and bounded."""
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


class Windower:
    """Cuts a stream of samples into windows.

    Until an actuation command arrives, a window starts at its first sample and lasts
    ``duration`` seconds. Once one has arrived, a window runs from the command that closes the
    finger (value above ``threshold``) to the one that opens it; samples between grasps are
    counted in :attr:`outside` and not used. ``cap`` bounds the samples kept per domain.
    """

    def __init__(self, duration: float, threshold: float = 0.5, cap: int = 0) -> None:
        self.duration = duration
        self.threshold = threshold
        self.cap = cap
        self.actuated = False
        self.grasping = False
        self.current: Window | None = None
        self.done: deque[Window] = deque()
        self.outside = 0
        self.count = 0
        self.truth: dict[str, Any] | None = None

    def sample(self, domain: str, t: float, value: np.ndarray) -> None:
        self.tick(t)
        if self.actuated and not self.grasping:
            self.outside += 1
            return
        if self.current is None:
            self._open(t)
        assert self.current is not None
        self.current.add(domain, value, self.cap)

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

    def pop(self) -> list[Window]:
        out = list(self.done)
        self.done.clear()
        return out

    def _open(self, t: float) -> None:
        self.current = Window(self.count, t)
        self.count += 1

    def _close(self, t: float, why: str) -> None:
        cur, self.current = self.current, None
        if cur is None:
            return
        cur.end, cur.closed_by, cur.truth = t, why, self.truth
        self.done.append(cur)


# -- prediction ----------------------------------------------------------------------------


def window_raws(modality: Any, samples: list[np.ndarray]) -> list[np.ndarray]:
    """A domain's samples as the modality's raw samples: the readings of a window of a
    ``takes_readings`` modality are one ``(steps, channels)`` series (tactile: the model
    resamples it to its steps); frames are one sample each."""
    return [np.stack(samples)] if capabilities.has(modality, "takes_readings") else list(samples)


def predict_window(model: Any, window: Window, domains: list[str]) -> dict[str, Any]:
    """The JSON record of one window: per domain with samples the mean of its samples'
    scores, its p-value and flag (:meth:`Model.known_pvalue`), and the domains' samples fused
    by :func:`clfusion.experiment.fusion.fuse`, as ``clfusion predict`` fuses a group and
    ``bench`` its fused accuracy; the window is unknown by every domain's p-values combined
    (:meth:`Model.observation_unknown`, ``predict``'s ``fused_unknown``)."""
    per_domain, parts, seen = {}, [], {}
    for name in domains:
        got = window.samples.get(name)
        if not got:
            continue
        modality = registry.lookup("modalities", model.domains[name].modality)
        raws = window_raws(modality, got)
        origins = [f"window {window.index} {name} sample {i}" for i in range(len(raws))]
        scores = model.classify(name, raws, origins)[3]
        mean = np.mean(scores, axis=0)
        p = float(model.known_pvalue(name, mean[None])[0])
        unknown = bool(fusion.unknown(p, model.alpha))
        per_domain[name] = {"label": _best(model, mean), "unknown": unknown, "p_known": p}
        parts.append(scores)
        seen[name] = scores
    if not parts:
        raise ValueError("window has no samples")
    fused = fusion.fuse(parts, [np.zeros(len(p), dtype=np.int64) for p in parts])[0]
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
    }


def _best(model: Any, scores: np.ndarray) -> str | None:
    if not np.isfinite(scores).any():
        return None
    return model.classes[int(model.strategy.classes_[int(np.argmax(scores))])]


# -- windows as a manifest folder -----------------------------------------------------------


def write_windows(
    folder: Path, windows: list[tuple[Window, str, str]], modality_of: dict[str, str]
) -> int:
    """Write ``(window, label, group)`` triples into ``folder`` (created): per window and
    domain the readings of a ``takes_readings`` modality as one CSV (``DOMAIN/GROUP.csv``),
    else one PNG per frame, and ``manifest.csv``
    (split empty, so ``fit`` carves pre-training rows and ``learn`` learns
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
            if capabilities.has(registry.lookup("modalities", modality), "takes_readings"):
                rel = f"{domain}/{group}.csv"
                (folder / rel).write_text(_series_csv(np.stack(samples)))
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


def _series_csv(series: np.ndarray) -> str:
    header = ",".join(f"c{i}" for i in range(series.shape[1]))
    body = "\n".join(",".join(repr(float(v)) for v in row) for row in series)
    return f"{header}\n{body}\n"
