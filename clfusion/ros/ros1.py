"""The ROS 1 binding of the classifying node: everything of ``ros classify`` / ``ros learn``
that calls rospy (node start, private params, subscriptions, the prediction publisher).

The node itself (:class:`clfusion.ros.node.ClassifierNode`: windows, extraction, prediction,
learning, the JSON it publishes) calls no ROS API, so this module is what a ROS 2 port
rewrites with rclpy (``docs/ros.md``, "ROS 2"): a node, one subscription per domain and the
actuation, a ``std_msgs/String`` publisher, parameters declared under the same names, and a
loop or timer that turns :meth:`ClassifierNode.step`.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.ros import decode
from clfusion.ros.node import (
    CAMERA_RATE,
    PREFIX,
    SENSOR_RATE,
    WINDOW,
    ClassifierNode,
    Learning,
    Settings,
    kinds,
)

#: the node's interpreter switch interval (s; :func:`sys.setswitchinterval`, default 0.005)
SWITCH_INTERVAL = 0.0005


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
        rates[name] = float(_rate(model, name, kind, param, args))
    return Settings(
        topics,
        formats,
        rates,
        window=float(param("window", args.window, WINDOW)),
        threshold=float(param("threshold", args.threshold, 0.5)),
        max_frames=int(param("max_frames", args.max_frames, 300)),
        quiet=args.quiet,
    )


def _rate(model: Any, name: str, kind: str, param: Any, args: Any) -> float:
    """A readings domain's messages per second, a frames domain's, or a waveform domain's
    samples per second (default: the modality's own ``sample_rate``)."""
    if kind == "readings":
        return param("sensor_rate", args.sensor_rate, SENSOR_RATE)
    if kind == "frames":
        return param("camera_rate", args.camera_rate, CAMERA_RATE)
    own = registry.lookup("modalities", model.domains[name].modality).sample_rate
    rate = param("audio_rate", getattr(args, "audio_rate", None), own)
    if not float(rate) > 0:
        raise UsageError(f"the audio rate must be a positive number of Hz, got {rate!r}")
    return rate


def run(model: Any, args: Any, learning: Learning | None = None) -> int:
    """Start the node, spin until shutdown (Ctrl-C), print the summary line."""
    import rospy
    from std_msgs.msg import Float32, String

    kinds(model)
    # rospy delivers each message on a thread of its own, which waits for the interpreter
    # lock while the loop extracts: at Python's default switch interval (5 ms) that wait
    # enters every stamped frame's transport delay, and so every window's in-flight wait
    sys.setswitchinterval(SWITCH_INTERVAL)
    rospy.init_node(args.name, anonymous=False)
    settings = settings_for(model, args)
    node = ClassifierNode(model, settings, learning, clock=rospy.get_time)
    if learning is not None and learning.until is not None:
        learning.until = rospy.get_time() + learning.until
    for name, topic in settings.topics.items():
        cls = message_class(settings.formats[name])
        rospy.Subscriber(topic, cls, node.on_message, callback_args=name, queue_size=settings.queue)
    rospy.Subscriber(settings.actuation, Float32, node.on_actuation, queue_size=100)
    pub = rospy.Publisher(settings.prediction, String, queue_size=100)
    listening = ", ".join(f"{n} on {t} ({settings.formats[n]})" for n, t in settings.topics.items())
    print(f"clfusion ros: ready; {listening}", file=sys.stderr, flush=True)
    node.spin(lambda text: pub.publish(String(data=text)), lambda: not rospy.is_shutdown())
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
