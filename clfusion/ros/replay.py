"""``clfusion ros publish``: simulated P1 (sensor), P2 (camera) and P3 (actuation) replaying a
manifest folder group by group at the real rates, so a demo or a test runs without a robot.

Per group, in the order the manifest first names the groups: the truth JSON on
``/clfusion/replay/truth``, the actuation command closing the finger, a gap, every domain's
samples interleaved at their rates (the rows of a readings file, tactile's, at the sensor
rate; images and video frames at the camera rate, each stamped (``header.stamp``) when sent;
a waveform, audio's, in chunks of ``--audio-chunk`` s at the modality's sample rate, in real
time; :func:`clfusion.ros.decode.kind`), a gap,
the command opening the finger, a gap. The actuation command is repeated at its own rate
(0.2 Hz) in between, as P3 does.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import registry
from clfusion.core.errors import DataError, UsageError
from clfusion.ros import decode
from clfusion.ros.node import PREFIX

CLOSE, OPEN = 1.0, 0.0


@dataclass
class Group:
    name: str
    label: str
    #: per domain: what its messages carry (readings, frames or waveform) and its samples
    #: (a waveform's chunks) in order
    streams: dict[str, tuple[str, list[np.ndarray]]]


def read_groups(
    folder: Path, split: str | None, domains: list[str] | None, chunk: float = 0.1
) -> list[Group]:
    """The manifest's rows as groups (a row without a group is a group of its own); a
    waveform cut into chunks of ``chunk`` seconds."""
    from clfusion.experiment.data import MANIFEST, check_relative, read_manifest
    from clfusion.experiment.decode import load_raw

    manifest = folder / MANIFEST
    if not manifest.is_file():
        raise DataError(f"{folder}: no {MANIFEST} in this folder")
    groups: dict[str, Group] = {}
    for line, cells in read_manifest(manifest):
        at = f"{manifest} row {line}"
        if split is not None and cells["split"].strip() != split:
            continue
        modality_name = cells["modality"].strip().lower()
        domain = cells["domain"].strip() or modality_name
        if domains is not None and domain not in domains:
            continue
        modality = registry.lookup("modalities", modality_name)
        kind = decode.kind(modality)
        if kind is None:
            raise DataError(
                f"{at}: ros publish replays rows of a modality that takes readings, frames or a "
                "waveform, "
                f"not {modality_name!r}"
            )
        rel = check_relative(cells["path"], at)
        file = folder / rel
        if not file.is_file():
            raise DataError(f"{at}: {rel} does not exist")
        key = cells["group"].strip() or f"row{line}"
        group = groups.setdefault(key, Group(key, cells["label"].strip(), {}))
        frames = modality.expand(file) if hasattr(modality, "expand") else None
        raw = frames if frames is not None else [load_raw(modality, file, f"{at} ({rel})")]
        samples = list(raw[0]) if kind == "readings" else list(raw)
        if kind == "waveform":
            step = max(1, round(chunk * modality.sample_rate))
            samples = [raw[0][i : i + step] for i in range(0, len(raw[0]), step)]
        group.streams.setdefault(domain, (kind, []))[1].extend(samples)
    if not groups:
        which = f" with split {split}" if split else ""
        raise DataError(f"{manifest}: no rows to replay{which}")
    return list(groups.values())


def schedule(
    group: Group, rates: dict[str, float], hold: float | None = None
) -> list[tuple[float, str, np.ndarray]]:
    """``(offset s, domain, sample)`` of a group, merged in time order. With ``hold``, each
    domain's samples are cycled to fill ``hold`` seconds at its rate (a grasp held for the
    paper's 15 s cycle: 150 readings, 300 frames); otherwise each is sent once."""
    events = []
    for domain, (_, samples) in group.streams.items():
        n = len(samples) if hold is None else max(1, round(hold * rates[domain]))
        events += [(i / rates[domain], domain, samples[i % len(samples)]) for i in range(n)]
    return sorted(events, key=lambda e: e[0])


class Replayer:
    """The three publishers and the clock that paces them."""

    def __init__(self, args: Any, groups: list[Group]) -> None:
        import rospy
        from std_msgs.msg import Float32, String

        from clfusion.ros.ros1 import message_class

        self.args, self.groups = args, groups
        domains = dict.fromkeys(d for g in groups for d in g.streams)
        kind = {d: k for g in groups for d, (k, _) in g.streams.items()}
        self.formats = {d: args.format.get(d) or decode.FORMATS[kind[d]][0] for d in domains}
        for d, fmt in self.formats.items():
            if fmt not in decode.FORMATS[kind[d]]:
                raise UsageError(
                    f"domain {d!r} ({kind[d]}) takes formats "
                    f"{', '.join(decode.FORMATS[kind[d]])}, not {fmt!r}"
                )
        per_kind = {
            "readings": args.sensor_rate,
            "frames": args.camera_rate,
            "waveform": 1.0 / getattr(args, "audio_chunk", 0.1),
        }
        self.rates = {d: per_kind[kind[d]] for d in domains}
        self.kind = kind
        self.classes = {d: message_class(f) for d, f in self.formats.items()}
        self.pubs = {
            d: rospy.Publisher(
                args.topic.get(d) or f"{PREFIX}/{d}", self.classes[d], queue_size=1000
            )
            for d in domains
        }
        self.truth = rospy.Publisher(f"{PREFIX}/replay/truth", String, queue_size=100, latch=True)
        self.actuation = None
        if not args.no_actuation:
            self.actuation = rospy.Publisher(f"{PREFIX}/actuation", Float32, queue_size=100)
        self.Float32, self.String = Float32, String
        self.sent = dict.fromkeys(domains, 0)
        self.bad = dict.fromkeys(domains, 0)
        self.command = OPEN
        self.lock = threading.Lock()

    def wait_for_subscribers(self) -> None:
        import rospy

        pubs = [*self.pubs.values(), *([self.actuation] if self.actuation else [])]
        deadline = time.time() + self.args.wait
        while time.time() < deadline and not rospy.is_shutdown():
            if all(p.get_num_connections() >= self.args.subscribers for p in pubs):
                time.sleep(0.2)  # the connection is up; give the subscriber's side a moment
                return
            time.sleep(0.05)
        lonely = [p.resolved_name for p in pubs if p.get_num_connections() < self.args.subscribers]
        print(
            f"clfusion ros publish: no subscriber yet on {', '.join(lonely)}; publishing anyway",
            file=sys.stderr,
            flush=True,
        )

    def command_to(self, value: float) -> None:
        if self.actuation is None:
            return
        with self.lock:
            self.command = value
            self.actuation.publish(self.Float32(data=value))

    def keep_commanding(self, stop: threading.Event) -> None:
        """P3 repeats the current command at its rate."""
        period = 1.0 / self.args.actuation_rate
        while not stop.wait(period):
            self.command_to(self.command)

    def play(self) -> dict[str, Any]:
        import rospy

        stop = threading.Event()
        threading.Thread(target=self.keep_commanding, args=(stop,), daemon=True).start()
        gap = self.args.gap if self.args.gap is not None else 2.0 / min(self.rates.values())
        try:
            for n, group in enumerate(self.groups):
                if rospy.is_shutdown():
                    break
                self.truth.publish(
                    self.String(
                        data=json.dumps({"group": group.name, "label": group.label, "index": n})
                    )
                )
                self.command_to(CLOSE)
                time.sleep(gap)
                self._stream(group)
                time.sleep(gap)
                self.command_to(OPEN)
                time.sleep(gap)
        finally:
            stop.set()
        return {"groups": len(self.groups), "sent": self.sent, "malformed_sent": self.bad}

    def _stream(self, group: Group) -> None:
        """Publish at absolute deadlines, so the rates hold however long a publish takes."""
        start = time.time()
        for offset, domain, value in schedule(group, self.rates, self.args.hold):
            delay = start + offset - time.time()
            if delay > 0:
                time.sleep(delay)
            self.pubs[domain].publish(self._message(domain, value))

    def _message(self, domain: str, value: np.ndarray) -> Any:
        fmt, cls = self.formats[domain], self.classes[domain]
        self.sent[domain] += 1
        every = self.args.malformed_every
        if every and self.sent[domain] % every == 0:
            self.bad[domain] += 1
            return malformed(fmt, cls, value, self.bad[domain])
        if self.kind[domain] != "frames":
            return decode.encode_reading(fmt, value, cls)
        import rospy

        msg = decode.encode_frame(fmt, value, cls, self.args.encoding)
        msg.header.stamp = rospy.Time.now()  # when the frame is taken: now, in a replay
        return msg


def malformed(fmt: str, cls: Any, value: np.ndarray, n: int) -> Any:
    """A message the node must count and skip (fault injection, ``--malformed-every``): by
    turns a wrong channel count, a non-finite value, text that is not numbers; for images
    truncated pixels, an unknown encoding, bytes that decode as no image."""
    if fmt in ("array", "csv"):
        kind = n % 3
        values = [float(v) for v in value]
        bad = [values + [1.0], [float("nan")] + values[1:], None][kind]
        if fmt == "csv":
            return cls(data="grasp,not,numbers" if bad is None else ",".join(map(repr, bad)))
        return cls(data=bad if bad is not None else values[:-1])
    if fmt == "compressed":
        return cls(format="jpeg", data=b"\xff\xd8 not a jpeg")
    good = decode.encode_frame("image", value, cls, "rgb8")
    if n % 2:
        good.data = good.data[: len(good.data) // 2]
    else:
        good.encoding = "yuv422_yuy2x"
    return good


def run(args: Any) -> int:
    import rospy

    groups = read_groups(Path(args.data), args.split, args.domains, args.audio_chunk)
    if args.groups is not None:
        groups = groups[: args.groups]
    rospy.init_node("clfusion_replay", anonymous=True)
    player = Replayer(args, groups)
    player.wait_for_subscribers()
    print(json.dumps({"replayed": player.play()}), flush=True)
    time.sleep(0.5)  # let the last messages leave before the node's sockets close
    return 0
