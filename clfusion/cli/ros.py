"""``clfusion ros classify|learn|publish|record|export``: the arguments, and the dispatch to
modules that import rospy (only when a ``ros`` command runs; ``export`` needs no ROS)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from clfusion.core.errors import ClfusionError, UsageError

#: the paper's values (duplicated from :mod:`clfusion.ros.node`, which this module does not
#: import, so the parser stays light)
SENSOR_RATE, CAMERA_RATE, ACTUATION_RATE, WINDOW = 10.0, 20.0, 0.2, 15.0


def _pairs(flag: str) -> Any:
    def parse(text: str) -> tuple[str, str]:
        name, sep, value = text.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise UsageError(f"{flag} takes NAME=VALUE, got {text!r}")
        return name.strip(), value.strip()

    return parse


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise UsageError(f"expected a positive number, got {text!r}")
    return value


def _listen_options(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument("--model", type=Path, required=True, help="a model folder (clfusion fit)")
    cmd.add_argument(
        "--topic",
        type=_pairs("--topic"),
        action="append",
        default=[],
        metavar="DOMAIN=TOPIC",
        help="topic of a domain (default /clfusion/DOMAIN)",
    )
    cmd.add_argument(
        "--format",
        type=_pairs("--format"),
        action="append",
        default=[],
        metavar="DOMAIN=FORMAT",
        help="readings (tactile): array (Float32MultiArray, default) or csv (String); "
        "frames (vision): image (Image, default) or compressed (CompressedImage); "
        "waveform (audio): array (Float32MultiArray chunks)",
    )
    cmd.add_argument(
        "--window",
        type=_positive,
        default=None,
        help=f"window length (s) when no actuation arrives (default {WINDOW:g})",
    )
    cmd.add_argument(
        "--sensor-rate",
        type=_positive,
        default=None,
        help=f"rate of readings domains (Hz; default {SENSOR_RATE:g}; informative)",
    )
    cmd.add_argument(
        "--camera-rate",
        type=_positive,
        default=None,
        help=f"rate of frames domains, the camera's (Hz; default {CAMERA_RATE:g}; informative)",
    )
    cmd.add_argument(
        "--audio-rate",
        type=_positive,
        default=None,
        help="samples per second of waveform domains' chunks (Hz; default the modality's "
        "own, audio: 8000)",
    )
    cmd.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="actuation above it closes the finger (default 0.5)",
    )
    cmd.add_argument(
        "--max-frames",
        type=int,
        default=None,
        help="frames kept per window and frames domain, evenly spread (default 300)",
    )
    cmd.add_argument("--name", default="clfusion_classifier", help="ROS node name")
    cmd.add_argument("--threads", type=int, default=1, help="torch/BLAS threads (default 1)")
    cmd.add_argument("--quiet", action="store_true", help="no JSON lines on stdout")


def add_commands(sub: Any) -> None:
    """``ros`` and its five subcommands on the main parser's subparsers."""
    ros = sub.add_parser("ros", help="real time under ROS 1: classify, learn, publish, bags")
    rsub = ros.add_subparsers(dest="ros_command", required=True, parser_class=type(ros))
    _add_classify(rsub)
    _add_learn(rsub)
    _add_publish(rsub)
    _add_record(rsub)
    _add_export(rsub)


def _add_classify(rsub: Any) -> None:
    classify = rsub.add_parser("classify", help="the classifying subscriber")
    _listen_options(classify)


def _add_learn(rsub: Any) -> None:
    learn = rsub.add_parser("learn", help="record windows of one object, learn it, classify on")
    _listen_options(learn)
    learn.add_argument("--label", required=True, help="the object's class name")
    learn.add_argument(
        "--duration",
        type=_positive,
        default=None,
        help="record windows closing within S seconds of the start",
    )
    learn.add_argument("--windows", type=int, default=None, help="record N windows")
    learn.add_argument("--out", type=Path, default=None, help="model folder (default --model)")
    learn.add_argument(
        "--no-wait",
        action="store_true",
        help="where another process holds the bundle's lock when learning, give up (model "
        "unchanged) instead of waiting",
    )


def _add_publish(rsub: Any) -> None:
    publish = rsub.add_parser("publish", help="replay a manifest folder as P1/P2/P3")
    publish.add_argument("--data", type=Path, required=True, help="a manifest folder")
    publish.add_argument("--split", default=None, help="only rows of this split (e.g. test)")
    publish.add_argument(
        "--domains",
        type=lambda t: [d for d in t.split(",") if d],
        default=None,
        help="only these domains (comma-separated)",
    )
    publish.add_argument("--groups", type=int, default=None, help="only the first N groups")
    publish.add_argument(
        "--topic", type=_pairs("--topic"), action="append", default=[], metavar="DOMAIN=TOPIC"
    )
    publish.add_argument(
        "--format", type=_pairs("--format"), action="append", default=[], metavar="DOMAIN=FORMAT"
    )
    publish.add_argument(
        "--encoding",
        choices=("mono8", "rgb8", "bgr8"),
        default="rgb8",
        help="raw image encoding (format image)",
    )
    publish.add_argument("--sensor-rate", type=_positive, default=SENSOR_RATE)
    publish.add_argument("--camera-rate", type=_positive, default=CAMERA_RATE)
    publish.add_argument("--actuation-rate", type=_positive, default=ACTUATION_RATE)
    publish.add_argument(
        "--audio-chunk",
        type=_positive,
        default=0.1,
        help="seconds of a waveform per message (audio; default 0.1)",
    )
    publish.add_argument(
        "--gap",
        type=float,
        default=None,
        help="seconds between command and data (default 2 periods)",
    )
    publish.add_argument("--no-actuation", action="store_true", help="no P3 (fixed windows)")
    publish.add_argument(
        "--malformed-every",
        type=int,
        default=0,
        metavar="N",
        help="fault injection: every Nth message of a domain is malformed",
    )
    publish.add_argument(
        "--wait", type=float, default=10.0, help="seconds to wait for subscribers before replaying"
    )
    publish.add_argument(
        "--hold",
        type=_positive,
        default=None,
        help="each group lasts S seconds, its samples cycled (default: each sent once)",
    )
    publish.add_argument(
        "--subscribers", type=int, default=1, help="subscribers each topic waits for (default 1)"
    )


def _add_record(rsub: Any) -> None:
    record = rsub.add_parser("record", help="record topics under /clfusion to a ROS 1 bag")
    record.add_argument("--out", type=Path, required=True, help="the bag file")
    record.add_argument(
        "--topics",
        type=lambda t: [x for x in t.split(",") if x],
        default=None,
        help="comma-separated topics (default: all under /clfusion)",
    )
    record.add_argument("--duration", type=_positive, default=None, help="stop after S seconds")
    record.add_argument("--force", action="store_true", help="replace an existing bag")


def _add_export(rsub: Any) -> None:
    export = rsub.add_parser("export", help="a bag to a manifest folder of grasp windows")
    export.add_argument("bag", type=Path)
    export.add_argument("--out", type=Path, required=True, help="the folder to write (new)")
    export.add_argument("--label", default=None, help="label of every window (default: truth)")
    export.add_argument(
        "--window",
        type=_positive,
        default=WINDOW,
        help=f"window length without actuation (default {WINDOW:g} s)",
    )
    export.add_argument("--threshold", type=float, default=0.5)
    export.add_argument(
        "--domain",
        type=_pairs("--domain"),
        action="append",
        default=[],
        metavar="TOPIC=DOMAIN",
        help="domain name of a topic",
    )
    export.add_argument(
        "--modality",
        type=_pairs("--modality"),
        action="append",
        default=[],
        metavar="DOMAIN=MODALITY",
        help="modality of a domain in the manifest (default: the one installed modality that "
        "takes the domain's readings or frames: tactile, vision; audio: written as WAV)",
    )
    export.add_argument(
        "--audio-rate",
        type=_positive,
        default=None,
        help="samples per second of waveform domains' chunks (Hz; default the modality's own)",
    )


def _ros_available() -> None:
    try:
        import rospy  # noqa: F401
    except ImportError:
        raise UsageError(
            "rospy is not importable: install ROS 1 (Debian: apt-get install python3-rospy "
            "python3-sensor-msgs python3-std-msgs ros-core) and make /usr/lib/python3/"
            "dist-packages visible to this Python (docs/ros.md)"
        ) from None
    import rosgraph

    if not rosgraph.is_master_online():  # rospy would wait for it forever
        uri = rosgraph.get_master_uri()
        raise ClfusionError(f"no ROS master at {uri} (start roscore, or set ROS_MASTER_URI)")


def _rosbags_available(command: str) -> None:
    """``record`` and ``export`` write and read bags with rosbags, the ``ros`` extra."""
    try:
        import rosbags.rosbag1  # noqa: F401
    except ImportError:
        raise UsageError(
            f"ros {command} needs the rosbags package: pip install 'clfusion[ros]'"
        ) from None


def strip_ros_args(argv: list[str]) -> list[str]:
    """The arguments without ROS's own (``_window:=2``, ``__name:=x``, ``from:=to``), which
    ``rospy.init_node`` reads from ``sys.argv`` itself (as ``rospy.myargv`` does)."""
    return [a for a in argv if ":=" not in a]


def run(args: argparse.Namespace) -> int:
    for name in ("topic", "format", "domain", "modality"):
        if hasattr(args, name):
            setattr(args, name, dict(getattr(args, name)))
    if args.ros_command in ("export", "record"):
        _rosbags_available(args.ros_command)
    if args.ros_command == "export":
        from clfusion.ros import bag

        return bag.export(args)
    if args.ros_command in ("classify", "learn"):
        return _listen(args)
    _ros_available()
    if args.ros_command == "publish":
        from clfusion.ros import replay

        return replay.run(args)
    from clfusion.ros import bag  # record

    return bag.record(args)


def _listen(args: argparse.Namespace) -> int:
    from clfusion.core.threads import limit_threads
    from clfusion.model.model import Model
    from clfusion.ros import node, ros1

    limit_threads(args.threads)
    model = Model.load(args.model)
    node.kinds(model)  # before any ROS call: a model the node cannot serve is one line
    _ros_available()
    learning = None
    if args.ros_command == "learn":
        if (args.duration is None) == (args.windows is None):
            raise UsageError("ros learn takes one of --duration S or --windows N")
        if args.windows is not None and args.windows < 2:
            raise UsageError("ros learn needs at least 2 windows (a class needs 2 samples)")
        learning = node.Learning(
            args.label,
            args.out or args.model,
            args.windows,
            args.duration,
            model_path=args.model,
            wait=not args.no_wait,
        )
    return ros1.run(model, args, learning)
