"""ROS messages to the samples a modality reads, and back (no ROS import: messages are
duck-typed, so the rules are tested without a roscore).

What a domain's messages carry follows from its modality's capabilities
(:mod:`clfusion.core.capabilities`), never from its name. A ``takes_readings`` modality
(tactile) gets one reading per message, one value per channel: ``std_msgs/Float32MultiArray``
or, as the authors' serial bridge sends it, ``std_msgs/String`` of comma-separated numbers. A
``takes_frames`` modality (vision) gets one frame per message: ``sensor_msgs/Image`` (mono8,
rgb8, bgr8, rgba8, bgra8) or ``sensor_msgs/CompressedImage`` (JPEG/PNG), decoded to the RGB
(or gray) array the vision modality's ``load`` gives. A ``takes_waveform`` modality (audio)
gets a chunk of samples per message, ``std_msgs/Float32MultiArray`` at a rate the node is told
(``--audio-rate``); a layout of two dimensions (frames, channels) is averaged to mono.
Anything else raises :class:`Malformed`, which the node counts and skips.

A message with a ``header`` is timed by its ``header.stamp`` (when the sample was taken), one
without by its arrival (:func:`timed`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from clfusion.core import capabilities

#: message formats per kind of sample (:func:`kind`); the first is the default
FORMATS = {
    "readings": ("array", "csv"),
    "frames": ("image", "compressed"),
    "waveform": ("array",),
}
#: a stamp further than this from the arrival (s) is not trusted: the publisher's clock is
#: another (a bag replayed without ``/use_sim_time``), and its arrival times the sample
STAMP_SKEW = 1.0
#: ROS message type of each format
MSG_TYPES = {
    "array": "std_msgs/Float32MultiArray",
    "csv": "std_msgs/String",
    "image": "sensor_msgs/Image",
    "compressed": "sensor_msgs/CompressedImage",
}
#: channels per pixel of the raw encodings read, and whether the order is BGR
ENCODINGS = {
    "mono8": (1, False),
    "rgb8": (3, False),
    "bgr8": (3, True),
    "rgba8": (4, False),
    "bgra8": (4, True),
}


class Malformed(ValueError):
    """A message that cannot be one sample of its domain; the text says why (for the log)."""


def reading(fmt: str, msg: Any, channels: int) -> np.ndarray:
    """One reading as float64 ``(channels,)``."""
    if fmt == "csv":
        cells = str(msg.data).strip().split(",")
        try:
            values = np.array([float(c) for c in cells], dtype=np.float64)
        except ValueError:
            raise Malformed(f"not comma-separated numbers: {str(msg.data)[:40]!r}") from None
    else:
        values = np.asarray(msg.data, dtype=np.float64).ravel()
    if values.size != channels:
        raise Malformed(f"{values.size} values, the model's domain has {channels} channels")
    if not np.all(np.isfinite(values)):
        raise Malformed("a value is not finite")
    return values


def frame(fmt: str, msg: Any) -> np.ndarray:
    """One image as uint8 ``(H, W)`` gray or ``(H, W, 3|4)`` RGB(A)."""
    import cv2

    if fmt == "compressed":
        data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if image is None or image.ndim not in (2, 3):
            raise Malformed(f"cannot decode the {msg.format or 'unnamed'} image")
        if image.dtype != np.uint8:
            raise Malformed(f"decoded image is {image.dtype}, expected 8-bit")
        if image.ndim == 3 and image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        elif image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
        return image
    if msg.encoding not in ENCODINGS:
        raise Malformed(f"encoding {msg.encoding!r} (read: {', '.join(ENCODINGS)})")
    depth, bgr = ENCODINGS[msg.encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = bytes(msg.data)
    if not height or not width or step < width * depth or len(data) < height * step:
        raise Malformed(
            f"{width}x{height} {msg.encoding} with step {step} needs {height * step} bytes, "
            f"got {len(data)}"
        )
    rows = np.frombuffer(data, dtype=np.uint8, count=height * step).reshape(height, step)
    image = rows[:, : width * depth].reshape(height, width, depth)
    image = image[:, :, 0] if depth == 1 else image
    if bgr:
        image = image[:, :, [2, 1, 0, 3][:depth]]
    return np.ascontiguousarray(image)


def chunk(msg: Any) -> np.ndarray:
    """A chunk of a waveform as float32 ``(n,)``, mono (a ``(frames, channels)`` layout is
    averaged over its channels)."""
    values = np.asarray(msg.data, dtype=np.float32).ravel()
    dims = list(getattr(getattr(msg, "layout", None), "dim", None) or [])
    if len(dims) == 2 and int(dims[1].size) > 1:
        channels = int(dims[1].size)
        if values.size % channels:
            raise Malformed(f"{values.size} values do not make frames of {channels} channels")
        values = values.reshape(-1, channels).mean(axis=1, dtype=np.float32)
    if not values.size:
        raise Malformed("no samples")
    if not np.all(np.isfinite(values)):
        raise Malformed("a value is not finite")
    return values


def kind(modality: Any) -> str | None:
    """``readings``, ``frames`` or ``waveform``: what a modality's messages carry (its
    capabilities); ``None`` for a modality ROS carries no message of (features)."""
    if capabilities.has(modality, "takes_readings"):
        return "readings"
    if capabilities.has(modality, "takes_frames"):
        return "frames"
    if capabilities.has(modality, "takes_waveform"):
        return "waveform"
    return None


def sample(kind: str, fmt: str, msg: Any, channels: int) -> np.ndarray:
    """A message of ``fmt`` as one sample of a domain whose messages carry ``kind``."""
    if kind == "readings":
        return reading(fmt, msg, channels)
    return frame(fmt, msg) if kind == "frames" else chunk(msg)


def stamp(msg: Any) -> float | None:
    """The message's ``header.stamp`` in seconds (rospy's ``secs``/``nsecs`` or rosbags'
    ``sec``/``nanosec``); ``None`` without a header or with a zero stamp (not set)."""
    st = getattr(getattr(msg, "header", None), "stamp", None)
    if st is None:
        return None
    secs = getattr(st, "secs", getattr(st, "sec", 0))
    nsecs = getattr(st, "nsecs", getattr(st, "nanosec", 0))
    t = float(secs) + float(nsecs) * 1e-9
    return t if t > 0 else None


def timed(msg: Any, arrival: float, skew: float = STAMP_SKEW) -> tuple[float, bool]:
    """``(time, stamped)``: the message's stamp where it has one within ``skew`` of its
    arrival, else its arrival."""
    t = stamp(msg)
    if t is None or abs(t - arrival) > skew:
        return arrival, False
    return t, True


# -- the other way: what the replay publisher and the tests send --------------------------


def encode_reading(fmt: str, values: np.ndarray, msg_cls: Any) -> Any:
    """One reading (or one waveform chunk, format ``array``) as a message."""
    if fmt == "csv":
        return msg_cls(data=",".join(repr(float(v)) for v in values))
    return msg_cls(data=[float(v) for v in values])


def encode_frame(fmt: str, image: np.ndarray, msg_cls: Any, encoding: str = "rgb8") -> Any:
    """``image`` (gray or RGB uint8) as ``fmt``: ``compressed`` is PNG (lossless, so the
    node sees the file's pixels), ``image`` a raw image in ``encoding`` (mono8, rgb8, bgr8)."""
    import cv2

    image = _as_uint8(image)
    if fmt == "compressed":
        bgr = image if image.ndim == 2 else cv2.cvtColor(image[:, :, :3], cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".png", bgr)
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
            raise Malformed("cannot encode PNG")
        return msg_cls(format="png", data=buf.tobytes())
    if encoding == "mono8":
        pixels = image if image.ndim == 2 else cv2.cvtColor(image[:, :, :3], cv2.COLOR_RGB2GRAY)
    else:
        rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else image[:, :, :3]
        pixels = rgb[:, :, ::-1] if encoding == "bgr8" else rgb
    pixels = np.ascontiguousarray(pixels)
    depth = 1 if pixels.ndim == 2 else 3
    return msg_cls(
        height=pixels.shape[0],
        width=pixels.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=pixels.shape[1] * depth,
        data=pixels.tobytes(),
    )


def _as_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    top = 65535.0 if image.dtype == np.uint16 else 1.0
    return np.clip(np.rint(image.astype(np.float64) / top * 255.0), 0, 255).astype(np.uint8)


def finite(value: float) -> float | None:
    """JSON has no infinities: a score no class reaches is ``null``."""
    return float(value) if math.isfinite(value) else None
