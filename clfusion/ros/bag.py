"""``clfusion ros record`` (topics to a ROS 1 bag) and ``ros export`` (a bag to a manifest
folder of grasp windows). Both write bags and read them with the ``rosbags`` package, so
``export`` runs on a machine without ROS; ``record`` needs rospy to subscribe.

``record`` subscribes to every topic under ``/clfusion`` (or those named) as raw messages and
writes each with the type, checksum and definition its publisher announced, so any message
type round-trips. ``export`` cuts the bag's messages into windows with the node's own
:class:`~clfusion.ros.windows.Windower` (actuation, or a fixed duration), labels a window with
``--label`` or the replayed truth current when it closed, and writes the windows as a manifest
folder (:func:`~clfusion.ros.windows.write_windows`).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any

from clfusion.core.errors import DataError, UsageError
from clfusion.core.files import atomic_write
from clfusion.ros import decode
from clfusion.ros.node import PREFIX
from clfusion.ros.windows import Windower, write_windows

#: bag message types that carry samples, and the kind of sample (:func:`decode.kind`) and
#: format of each
SAMPLE_TYPES = {
    "std_msgs/msg/Float32MultiArray": ("readings", "array"),
    "std_msgs/msg/String": ("readings", "csv"),
    "sensor_msgs/msg/Image": ("frames", "image"),
    "sensor_msgs/msg/CompressedImage": ("frames", "compressed"),
}
TRUTH = f"{PREFIX}/replay/truth"
ACTUATION = f"{PREFIX}/actuation"
PREDICTION = f"{PREFIX}/prediction"


# -- record ---------------------------------------------------------------------------------


class Recorder:
    """Raw messages of the watched topics into a rosbags writer, one connection per topic."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.lock = threading.Lock()

    def on_message(self, msg: Any, topic: str) -> None:
        from rosbags.typesys.msg import normalize_msgtype

        header = msg._connection_header
        stamp = time.time_ns()
        with self.lock:
            conn = self.connections.get(topic)
            if conn is None:
                conn = self.writer.add_connection(
                    topic,
                    normalize_msgtype(header["type"]),
                    msgdef=header.get("message_definition", ""),
                    md5sum=header["md5sum"],
                    callerid=header.get("callerid"),
                )
                self.connections[topic] = conn
            self.writer.write(conn, stamp, bytes(msg._buff))
            self.counts[topic] = self.counts.get(topic, 0) + 1


def record(args: Any) -> int:
    """Record until Ctrl-C or ``--duration``; the bag appears whole at ``--out`` (written
    beside it, then renamed), so an interrupted run never leaves half a bag there."""
    import rospy
    from rosbags.rosbag1 import Writer

    out = Path(args.out)
    if out.exists() and not args.force:
        raise UsageError(f"{out} exists (--force replaces it)")
    partial = out.with_name(f".{out.name}.{os.getpid()}.partial")
    partial.unlink(missing_ok=True)
    rospy.init_node("clfusion_record", anonymous=True)
    subscribed: dict[str, Any] = {}
    with Writer(partial) as writer:
        recorder = Recorder(writer)
        until = time.time() + args.duration if args.duration else None
        print(f"clfusion ros record: recording to {out}", file=sys.stderr, flush=True)
        while not rospy.is_shutdown() and (until is None or time.time() < until):
            for topic in _topics(args.topics):
                if topic not in subscribed:
                    subscribed[topic] = rospy.Subscriber(
                        topic,
                        rospy.AnyMsg,
                        recorder.on_message,
                        callback_args=topic,
                        queue_size=1000,
                    )
            time.sleep(0.2)
        for sub in subscribed.values():
            sub.unregister()
        with recorder.lock:
            counts = dict(recorder.counts)
    atomic_write(out, lambda tmp: os.replace(partial, tmp))
    print(json.dumps({"recorded": str(out), "messages": counts}), flush=True)
    return 0


def _topics(named: list[str] | None) -> list[str]:
    """The topics named, or every topic now published under ``/clfusion`` (looked up again
    each time, so publishers that start later are recorded too)."""
    import rospy

    if named:
        return named
    return [t for t, _ in rospy.get_published_topics(PREFIX)]


# -- export ---------------------------------------------------------------------------------


def domain_of(topic: str, names: dict[str, str]) -> str:
    """``--domain TOPIC=NAME``, else the topic's last name (``/clfusion/encoders`` ->
    ``encoders``; a trailing ``/compressed`` or ``/image_raw`` is not the name)."""
    if topic in names:
        return names[topic]
    parts = [p for p in topic.split("/") if p and p not in ("compressed", "image_raw")]
    return parts[-1] if parts else topic


def modality_for(domain: str, kind: str, named: dict[str, str]) -> str:
    """The manifest's modality of a domain whose messages carry ``kind``: ``--modality
    DOMAIN=NAME`` (a modality of that kind; a waveform modality for ``Float32MultiArray``
    readings, which carry its chunks), else the one installed modality of that kind."""
    from clfusion.core import registry

    if domain in named:
        takes = decode.kind(registry.lookup("modalities", named[domain]))
        if takes != kind and (takes, kind) != ("waveform", "readings"):
            raise UsageError(f"--modality {domain}={named[domain]}: it does not take {kind}")
        return named[domain]
    found = sorted(n for n, m in registry.modalities().items() if decode.kind(m) == kind)
    if len(found) != 1:
        have = ", ".join(found) or "none installed"
        raise UsageError(
            f"domain {domain!r} carries {kind}: name its modality with --modality "
            f"{domain}=NAME ({have})"
        )
    return found[0]


def export(args: Any) -> int:
    """Read the bag, cut windows, write the folder beside ``--out`` and rename it there."""
    from rosbags.rosbag1 import Reader, ReaderError
    from rosbags.typesys import Stores, get_typestore

    bag, out = Path(args.bag), Path(args.out)
    if not bag.is_file():
        raise UsageError(f"bag not found: {bag}")
    if out.exists():
        raise UsageError(f"{out} exists: export writes a new folder")
    store = get_typestore(Stores.ROS1_NOETIC)
    windower = Windower(args.window, args.threshold, 0)
    modality_of: dict[str, str] = {}
    width: dict[str, int] = {}
    bad = 0
    try:
        with Reader(bag) as reader:
            for conn, stamp, raw in reader.messages():
                t = stamp / 1e9
                msg = store.deserialize_ros1(raw, conn.msgtype)
                if conn.topic == TRUTH:
                    windower.truth = _truth(msg.data)
                elif conn.topic == ACTUATION:
                    windower.actuation(t, float(msg.data))
                elif conn.topic != PREDICTION and conn.msgtype in SAMPLE_TYPES:
                    bad += not _add_sample(windower, (modality_of, width), args, conn, t, msg)
                windower.tick(t)
            windower.flush(reader.end_time / 1e9 if reader.end_time else 0.0)
    except ReaderError as exc:
        raise DataError(f"{bag}: not a readable ROS 1 bag ({exc})") from None
    windows = windower.pop()
    if not windows:
        raise DataError(f"{bag}: no sample messages in windows (topics under {PREFIX}?)")
    named = [(w, _label(w, args.label), _group(w)) for w in windows]
    tmp = out.with_name(f".{out.name}.{os.getpid()}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        rates = {d: args.audio_rate for d in modality_of} if args.audio_rate else {}
        rows = write_windows(tmp, named, modality_of, rates)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    info = {
        "exported": str(out),
        "windows": len(windows),
        "rows": rows,
        "malformed": bad,
        "outside_windows": windower.outside,
    }
    print(json.dumps(info), flush=True)
    return 0


def _add_sample(
    windower: Windower,
    seen: tuple[dict[str, str], dict[str, int]],
    args: Any,
    conn: Any,
    t: float,
    msg: Any,
) -> bool:
    """Add one sample message, timed as the node times it (its ``header.stamp``, else its
    recording time); ``False`` when it is malformed (a readings domain's channel count is
    that of its first reading; a waveform domain's messages are chunks of any length)."""
    from clfusion.core import registry

    modality_of, width = seen
    kind, fmt = SAMPLE_TYPES[conn.msgtype]
    domain = domain_of(conn.topic, args.domain)
    if domain not in modality_of:
        modality_of[domain] = modality_for(domain, kind, getattr(args, "modality", {}))
    try:
        if decode.kind(registry.lookup("modalities", modality_of[domain])) == "waveform":
            value = decode.chunk(msg)
        elif kind == "readings":
            n = len(str(msg.data).split(",")) if fmt == "csv" else len(msg.data)
            value = decode.reading(fmt, msg, width.setdefault(domain, n))
        else:
            value = decode.frame(fmt, msg)
    except decode.Malformed:
        return False
    at, stamped = decode.timed(msg, t)
    windower.sample(domain, at, value, stamped, t)
    return True


def _truth(text: str) -> dict[str, Any] | None:
    try:
        truth = json.loads(text)
    except json.JSONDecodeError:
        return None
    return truth if isinstance(truth, dict) else None


def _label(window: Any, label: str | None) -> str:
    if label is not None:
        return label
    return str((window.truth or {}).get("label") or "")


def _group(window: Any) -> str:
    name = str((window.truth or {}).get("group") or "")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
    return f"w{window.index:04d}" + (f"_{safe}" if safe else "")
