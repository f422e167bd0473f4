"""``clfusion ros classify`` and ``ros learn``: the classifying subscriber, without ROS.

Callbacks (rospy runs one thread per subscription) only decode a message and append it to
the current window under a lock; the main loop extracts the open window's frames a few at a
time (:func:`clfusion.ros.windows.extract_pending`: a window holds features, not raw frames)
and its series so far after each new reading (:func:`clfusion.ros.windows.extract_ahead`),
closes windows, predicts and publishes, so a slow prediction delays the next one but never a
message. A closing command wakes the loop at once, and a closed window is handed out the
moment its wait for in-flight samples is over, so the close costs what is left: the last
frames if any, the scoring of the window, the fusion. Times are the node's clock (under ROS
1 ``rospy.get_time``: the wall clock, or ``/clock`` under ``/use_sim_time``), a message's
``header.stamp`` where it has one. A malformed message is counted and skipped; a domain
without samples in a window that closes is logged, and windows without it are predicted from
the others (``silent`` in the JSON). Message formats and the prediction JSON's contract
(:data:`MESSAGE_VERSION`): ``docs/ros.md``.

This module calls no ROS API: the node is handed its clock, a ``publish`` callable and a
``running`` predicate, and reads message fields ROS 1 and ROS 2 share
(:mod:`clfusion.ros.decode`). What calls rospy (node start, subscriptions, the publisher,
private params) is :mod:`clfusion.ros.ros1`; :func:`_log` uses rospy's logger where rospy is
installed. A ROS 2 port replaces those two, nothing else.
"""

from __future__ import annotations

import copy
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import registry
from clfusion.core.errors import ClfusionError, UsageError
from clfusion.ros import decode
from clfusion.ros.outliers import outlier_windows
from clfusion.ros.windows import (
    Window,
    Windower,
    extract_ahead,
    extract_pending,
    predict_window,
)

#: the paper's rates (Hz) and grasp cycle (s)
SENSOR_RATE, CAMERA_RATE, ACTUATION_RATE, WINDOW = 10.0, 20.0, 0.2, 15.0
PREFIX = "/clfusion"
#: longest sleep of the node's loop between turns (s)
POLL = 0.005
#: the prediction JSON's layout version (``docs/ros.md``, "Prediction JSON"): raised when a
#: documented key is removed, renamed or changes meaning; a new key leaves it as it is
MESSAGE_VERSION = 1
#: seconds between two warnings about malformed messages of one domain
WARN_EVERY = 5.0


@dataclass
class Settings:
    """Where and how the node listens; every field has a flag and a private ROS param."""

    topics: dict[str, str]
    formats: dict[str, str]
    rates: dict[str, float]
    window: float = WINDOW
    threshold: float = 0.5
    max_frames: int = 300
    actuation: str = f"{PREFIX}/actuation"
    prediction: str = f"{PREFIX}/prediction"
    queue: int = 1000
    quiet: bool = False


@dataclass
class Learning:
    """``ros learn``: the windows of one object to learn, then the bundle to write."""

    label: str
    out: Path
    windows: int | None = None
    until: float | None = None
    recorded: list[Window] = field(default_factory=list)
    done: bool = False
    #: the bundle the node loaded: where ``out`` is it, the learn adds to what is there then
    #: (another process may have learned into it meanwhile: no lost update)
    model_path: Path | None = None
    #: wait for the bundle's lock (``--no-wait``: refuse, model unchanged)
    wait: bool = True

    def wants(self, window: Window) -> bool:
        if self.done or (self.windows is not None and len(self.recorded) >= self.windows):
            return False
        return self.until is None or window.end <= self.until

    def due(self, now: float) -> bool:
        if self.done:
            return False
        if self.windows is not None and len(self.recorded) >= self.windows:
            return True
        return self.until is not None and now >= self.until and bool(self.recorded)


def kinds(model: Any) -> dict[str, str]:
    """What each domain's messages carry (:func:`clfusion.ros.decode.kind`), read from the
    modality the model records for it; a domain whose modality no message carries is refused,
    before any ROS call."""
    out = {}
    for name, part in model.domains.items():
        found = decode.kind(registry.lookup("modalities", part.modality))
        if found is None:
            raise UsageError(
                f"domain {name!r} is {part.modality}: ros classify reads domains of a modality "
                "that takes readings, frames or a waveform (docs/ros.md); fit a model without it"
            )
        out[name] = found
    return out


class ClassifierNode:
    """The subscriber: see the module docstring. ``clock`` gives the node's time (seconds):
    ``rospy.get_time`` under ROS."""

    def __init__(
        self,
        model: Any,
        settings: Settings,
        learning: Learning | None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.model, self.settings, self.learning = model, settings, learning
        self.clock = clock
        self.domains = list(model.domains)
        self.kinds = kinds(model)
        waves = frozenset(d for d, k in self.kinds.items() if k == "waveform")
        self.frames = [d for d, k in self.kinds.items() if k == "frames"]
        self.series = [d for d, k in self.kinds.items() if k == "readings"]
        self.windower = Windower(
            settings.window, settings.threshold, settings.max_frames, uncapped=waves
        )
        self.lock = threading.Lock()
        #: set when the actuation closes a window: the loop wakes at once instead of sleeping
        self.wake = threading.Event()
        self.received = dict.fromkeys(self.domains, 0)
        self.malformed = dict.fromkeys(self.domains, 0)
        self.last: dict[str, float | None] = dict.fromkeys(self.domains, None)
        self.silent: set[str] = set()
        self.predicted = 0
        self.failed = 0
        #: when each domain's last malformed-message warning was logged (node clock)
        self.warned: dict[str, float] = {}

    # -- callbacks (subscriber threads) ---------------------------------------------------
    def on_message(self, msg: Any, domain: str) -> None:
        arrival = self.clock()
        part = self.model.domains[domain]
        try:
            value = decode.sample(
                self.kinds[domain], self.settings.formats[domain], msg, int(part.input_shape[0])
            )
        except Exception as exc:  # untrusted bytes: whatever fails, the message is skipped
            with self.lock:
                self.malformed[domain] += 1
                quiet = arrival - self.warned.get(domain, -WARN_EVERY) < WARN_EVERY
                if not quiet:
                    self.warned[domain] = arrival
            if not quiet:  # at most one warning every WARN_EVERY s per domain
                _log("logwarn", f"clfusion: malformed {domain} message skipped: {exc}")
            return
        t, stamped = decode.timed(msg, arrival)
        with self.lock:
            self.received[domain] += 1
            self.last[domain] = arrival
            self.windower.sample(domain, t, value, stamped, arrival)

    def on_actuation(self, msg: Any) -> None:
        t = self.clock()
        with self.lock:
            self.windower.actuation(t, float(msg.data))
            closed = bool(self.windower.done)
        if closed:
            self.wake.set()

    # -- main loop ------------------------------------------------------------------------
    def step(self, publish: Callable[[str], None]) -> None:
        """One turn of the loop: extract what has arrived in the windows not yet handed out
        (closed ones waiting for in-flight samples first, then the open one), close what is
        due, predict and publish closed windows, learn when the recording is complete."""
        with self.lock:
            waiting = [*self.windower.done, self.windower.current]
        for window in waiting:
            if window is not None:
                self._ahead(window)
        now = self.clock()
        with self.lock:
            self.windower.tick(now)
            windows = self.windower.pop(now)
        for window in windows:
            self._handle(window, publish)
        if self.learning is not None and self.learning.due(self.clock()):
            self._learn()

    def _ahead(self, window: Window) -> None:
        """The work of a window's close that can be done before it: its new frames extracted
        and scored, its series so far extracted and scored (exact: the close reuses either
        only for the very samples it was computed from)."""
        for name in self.frames:
            extract_pending(self.model, window, name, self.lock)
        for name in self.series:
            extract_ahead(self.model, window, name, self.lock)

    def spin(self, publish: Callable[[str], None], running: Callable[[], bool]) -> None:
        """Turn the loop while ``running()`` (ROS 1: until rospy shuts down)."""
        while running():
            self.step(publish)
            self.wake.wait(self.pause())
            self.wake.clear()

    def pause(self) -> float:
        """How long the loop may sleep: :data:`POLL`, or less where a closed window falls
        due sooner (its in-flight wait over), so it is handed out then and not up to a poll
        later; a closing command wakes the loop at once (:attr:`wake`)."""
        with self.lock:
            due = self.windower.due()
        if due is None:
            return POLL
        return min(POLL, max(0.0, due - self.clock()))

    def _handle(self, window: Window, publish: Callable[[str], None]) -> None:
        handed_out = self.clock()
        self._watch_silence(window)
        try:
            record = predict_window(self.model, window, self.domains, self.settings.rates)
        except (ClfusionError, ValueError) as exc:
            self.failed += 1
            _log("logwarn", f"clfusion: window {window.index} not predicted: {exc}")
            return
        record = {"version": MESSAGE_VERSION, **record}
        window.samples.clear()  # the features are kept (window.features); raw samples go,
        window.ahead.clear()  # and the readings an ahead extraction held
        if self.learning is not None and self.learning.wants(window):
            self.learning.recorded.append(window)
            record["learning"] = self.learning.label
        with self.lock:
            record["counts"] = {
                "received": dict(self.received),
                "malformed": dict(self.malformed),
                "outside_windows": self.windower.outside,
                "late": self.windower.late,
            }
        record["waited_ms"] = round((handed_out - window.end) * 1000.0, 3)
        record["latency_ms"] = round((self.clock() - window.end) * 1000.0, 3)
        text = json.dumps(record)
        publish(text)
        self.predicted += 1
        if not self.settings.quiet:
            print(text, flush=True)

    def _watch_silence(self, window: Window) -> None:
        """At a window's close: a domain without samples in it is silent (logged once, and
        once when it is back). Nothing is said before a window closes, so a node started
        before its publishers is not reported silent."""
        with self.lock:
            last = dict(self.last)
        for d in self.domains:
            quiet = not window.samples.get(d)
            if quiet and d not in self.silent:
                self.silent.add(d)
                ago = "none yet" if last[d] is None else f"the last {window.end - last[d]:.3g} s"
                _log(
                    "logwarn",
                    f"clfusion: domain {d} silent (no message in window {window.index}; {ago} "
                    "before its end); predicting from the others",
                )
            elif not quiet and d in self.silent:
                self.silent.discard(d)
                _log("loginfo", f"clfusion: domain {d} arriving again")

    def _learn(self) -> None:
        """Learn the recorded windows' feature rows under the label, as ``learn`` learns a
        manifest folder's rows, leaving out the windows that are outliers among them
        (:func:`clfusion.ros.outliers.outlier_windows`: a slipped or failed grasp); then save
        the bundle atomically, under its lock. Classification goes on with the updated model."""
        from clfusion.model.locking import bundle_lock

        plan = self.learning
        assert plan is not None
        plan.done = True
        started = time.time()
        left_out = outlier_windows(plan.recorded, self.domains)
        kept = [w for i, w in enumerate(plan.recorded) if i not in left_out]
        rows = {
            d: np.concatenate([w.features[d] for w in kept if d in w.features])
            for d in self.domains
            if any(d in w.features for w in kept)
        }
        note = {"ros learn": plan.label, "windows": len(kept), "left_out": len(left_out)}
        try:
            with bundle_lock(plan.out, wait=plan.wait):
                updated = self._base_for(plan)
                updated.learn_features(rows, plan.label, note)
                path = updated.save(plan.out)
        except ClfusionError as exc:
            _log("logerr", f"clfusion: learning {plan.label} failed, model unchanged: {exc}")
            return
        self.model = updated
        info = {
            "learned": plan.label,
            "windows": len(kept),
            "left_out": len(left_out),
            "left_out_windows": [plan.recorded[i].index for i in sorted(left_out)],
            "model": str(path),
            "seconds": round(time.time() - started, 3),
        }
        _log("loginfo", f"clfusion: {json.dumps(info)}")
        if not self.settings.quiet:
            print(json.dumps(info), flush=True)

    def _base_for(self, plan: Learning) -> Any:
        """What the learn adds to: the bundle as it is now where ``out`` is the loaded one
        (under its lock), else a copy of the running model (a failed learn leaves it as it
        was)."""
        same = plan.model_path is not None and plan.out.resolve() == plan.model_path.resolve()
        if same and (plan.out / "model.json").exists():
            return type(self.model).load(plan.out)
        return copy.deepcopy(self.model)

    def summary(self) -> dict[str, Any]:
        with self.lock:
            return {
                "windows": self.predicted,
                "failed": self.failed,
                "received": dict(self.received),
                "malformed": dict(self.malformed),
                "outside_windows": self.windower.outside,
                "late": self.windower.late,
            }


def _log(level: str, text: str) -> None:
    """``rospy.logwarn`` and its kin in a ROS 1 node (to stderr and ``/rosout``); where rospy
    is not installed (a ROS 2 port, a machine without ROS) the same line through Python's
    ``logging``, so the node's core runs anywhere."""
    try:
        import rospy
    except ImportError:
        logging.getLogger("clfusion.ros").log(_LEVELS[level], text)
        return
    getattr(rospy, level)(text)


#: rospy's log functions as Python's logging levels
_LEVELS = {"loginfo": logging.INFO, "logwarn": logging.WARNING, "logerr": logging.ERROR}
