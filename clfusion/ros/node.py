"""``clfusion ros classify`` and ``ros learn``: the classifying subscriber.

Callbacks (rospy runs one thread per subscription) only decode a message and append it to
the current window under a lock; the main loop closes windows, predicts and publishes, so a
slow prediction delays the next one but never a message. A malformed message is counted and
skipped; a domain that stops arriving is logged, and windows without it are predicted from
the others (``silent`` in the JSON). Message formats and JSON: ``docs/ros.md``.
"""

from __future__ import annotations

import copy
import json
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import registry
from clfusion.core.errors import ClfusionError, UsageError
from clfusion.ros import decode
from clfusion.ros.windows import Window, Windower, predict_window

#: the paper's rates (Hz) and grasp cycle (s)
SENSOR_RATE, CAMERA_RATE, ACTUATION_RATE, WINDOW = 10.0, 20.0, 0.2, 15.0
PREFIX = "/clfusion"
#: a domain is reported silent after this many of its periods without a message (at least 1 s)
SILENT_PERIODS = 5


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


def window_samples(
    model: Any, windows: list[Window], label: str
) -> tuple[dict[str, list[Any]], dict[str, list[str]], dict[str, list[str]]]:
    """Recorded windows as the array ``learn`` takes them: per domain its samples (a window's
    readings as one ``(steps, channels)`` series, each frame an image), labels and groups (one
    group per window)."""
    from clfusion.core import capabilities

    X: dict[str, list[Any]] = {}
    groups: dict[str, list[str]] = {}
    for i, window in enumerate(windows):
        for domain, samples in window.samples.items():
            if not samples:
                continue
            modality = registry.lookup("modalities", model.domains[domain].modality)
            rows = [np.stack(samples)] if capabilities.has(modality, "takes_readings") else samples
            X.setdefault(domain, []).extend(rows)
            groups.setdefault(domain, []).extend([f"{label}_ros{i}"] * len(rows))
    return X, {d: [label] * len(v) for d, v in X.items()}, groups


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
                "that takes readings or frames (docs/ros.md); fit a model without it"
            )
        out[name] = found
    return out


def settings_for(model: Any, args: Any) -> Settings:
    """Flags over private ROS params over defaults (call after ``init_node``)."""
    import rospy

    def param(name: str, flag: Any, default: Any) -> Any:
        return flag if flag is not None else rospy.get_param(f"~{name}", default)

    topics, formats, rates = {}, {}, {}
    for name, kind in kinds(model).items():
        topics[name] = args.topic.get(name) or param(f"topics/{name}", None, f"{PREFIX}/{name}")
        fmt = args.format.get(name) or param(f"formats/{name}", None, None)
        formats[name] = fmt or decode.FORMATS[kind][0]
        if formats[name] not in decode.FORMATS[kind]:
            raise UsageError(
                f"domain {name!r} ({model.domains[name].modality}) takes formats "
                f"{', '.join(decode.FORMATS[kind])}, not {formats[name]!r}"
            )
        rates[name] = float(
            param("sensor_rate", args.sensor_rate, SENSOR_RATE)
            if kind == "readings"
            else param("camera_rate", args.camera_rate, CAMERA_RATE)
        )
    return Settings(
        topics,
        formats,
        rates,
        window=float(param("window", args.window, WINDOW)),
        threshold=float(param("threshold", args.threshold, 0.5)),
        max_frames=int(param("max_frames", args.max_frames, 300)),
        quiet=args.quiet,
    )


class ClassifierNode:
    """The subscriber: see the module docstring."""

    def __init__(self, model: Any, settings: Settings, learning: Learning | None) -> None:
        self.model, self.settings, self.learning = model, settings, learning
        self.domains = list(model.domains)
        self.kinds = kinds(model)
        self.windower = Windower(settings.window, settings.threshold, settings.max_frames)
        self.lock = threading.Lock()
        now = time.time()
        self.received = dict.fromkeys(self.domains, 0)
        self.malformed = dict.fromkeys(self.domains, 0)
        self.last = dict.fromkeys(self.domains, now)
        self.silent: set[str] = set()
        self.predicted = 0
        self.failed = 0

    # -- callbacks (subscriber threads) ---------------------------------------------------
    def on_message(self, msg: Any, domain: str) -> None:
        t = time.time()
        part = self.model.domains[domain]
        try:
            value = decode.sample(
                self.kinds[domain], self.settings.formats[domain], msg, int(part.input_shape[0])
            )
        except Exception as exc:  # untrusted bytes: whatever fails, the message is skipped
            import rospy

            with self.lock:
                self.malformed[domain] += 1
            rospy.logwarn_throttle(5.0, f"clfusion: malformed {domain} message skipped: {exc}")
            return
        with self.lock:
            self.received[domain] += 1
            self.last[domain] = t
            self.windower.sample(domain, t, value)

    def on_actuation(self, msg: Any) -> None:
        t = time.time()
        with self.lock:
            self.windower.actuation(t, float(msg.data))

    # -- main loop ------------------------------------------------------------------------
    def spin(self, publish: Any) -> None:
        import rospy

        while not rospy.is_shutdown():
            now = time.time()
            with self.lock:
                self.windower.tick(now)
                windows = self.windower.pop()
            self._watch_silence(now)
            for window in windows:
                self._handle(window, publish)
            if self.learning is not None and self.learning.due(time.time()):
                self._learn()
            time.sleep(0.005)

    def _handle(self, window: Window, publish: Any) -> None:
        import rospy

        try:
            record = predict_window(self.model, window, self.domains)
        except (ClfusionError, ValueError) as exc:
            self.failed += 1
            rospy.logwarn(f"clfusion: window {window.index} not predicted: {exc}")
            return
        if self.learning is not None and self.learning.wants(window):
            self.learning.recorded.append(window)
            record["learning"] = self.learning.label
        with self.lock:
            record["counts"] = {
                "received": dict(self.received),
                "malformed": dict(self.malformed),
                "outside_windows": self.windower.outside,
            }
        record["latency_ms"] = round((time.time() - window.end) * 1000.0, 3)
        text = json.dumps(record)
        publish(text)
        self.predicted += 1
        if not self.settings.quiet:
            print(text, flush=True)

    def _watch_silence(self, now: float) -> None:
        import rospy

        for d in self.domains:
            limit = max(1.0, SILENT_PERIODS / self.settings.rates[d])
            if now - self.last[d] > limit and d not in self.silent:
                self.silent.add(d)
                rospy.logwarn(
                    f"clfusion: domain {d} silent (no message for {limit:g} s); "
                    "predicting from the others"
                )
            elif now - self.last[d] <= limit and d in self.silent:
                self.silent.discard(d)
                rospy.loginfo(f"clfusion: domain {d} arriving again")

    def _learn(self) -> None:
        """Learn the recorded windows with the model's array ``learn`` (each window's readings
        one series, each frame one image, as ``ros export`` writes them), then save the bundle
        atomically, under its lock; classification goes on with it."""
        import rospy

        from clfusion.model.locking import bundle_lock

        plan = self.learning
        assert plan is not None
        plan.done = True
        started = time.time()
        try:
            with bundle_lock(plan.out, wait=plan.wait):
                updated = self._base_for(plan)
                X, y, groups = window_samples(updated, plan.recorded, plan.label)
                updated.learn(X, y, groups=groups)
                path = updated.save(plan.out)
        except ClfusionError as exc:
            rospy.logerr(f"clfusion: learning {plan.label} failed, model unchanged: {exc}")
            return
        self.model = updated
        info = {
            "learned": plan.label,
            "windows": len(plan.recorded),
            "model": str(path),
            "seconds": round(time.time() - started, 3),
        }
        rospy.loginfo(f"clfusion: {json.dumps(info)}")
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
            }


def run(model: Any, args: Any, learning: Learning | None = None) -> int:
    """Start the node, spin until shutdown (Ctrl-C), print the summary line."""
    import rospy
    from std_msgs.msg import Float32, String

    kinds(model)
    rospy.init_node(args.name, anonymous=False)
    settings = settings_for(model, args)
    node = ClassifierNode(model, settings, learning)
    if learning is not None and learning.until is not None:
        learning.until = time.time() + learning.until
    for name, topic in settings.topics.items():
        cls = message_class(settings.formats[name])
        rospy.Subscriber(topic, cls, node.on_message, callback_args=name, queue_size=settings.queue)
    rospy.Subscriber(settings.actuation, Float32, node.on_actuation, queue_size=100)
    pub = rospy.Publisher(settings.prediction, String, queue_size=100)
    listening = ", ".join(f"{n} on {t} ({settings.formats[n]})" for n, t in settings.topics.items())
    print(f"clfusion ros: ready; {listening}", file=sys.stderr, flush=True)
    node.spin(lambda text: pub.publish(String(data=text)))
    print(json.dumps({"summary": node.summary()}), flush=True)
    return 0


def message_class(fmt: str) -> Any:
    """The rospy message class of a format (:data:`clfusion.ros.decode.MSG_TYPES`)."""
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import Float32MultiArray, String

    return {
        "array": Float32MultiArray,
        "csv": String,
        "image": Image,
        "compressed": CompressedImage,
    }[fmt]
