"""Message-to-prediction latency of ``clfusion ros classify`` at the paper's rates.

A private roscore (127.0.0.1, a free port), the classifier (one thread), the replay
publisher (``ros publish``, 10 Hz sensor, 20 Hz camera, 0.2 Hz actuation, each grasp held
``--hold`` s: 150 readings and 300 frames at the paper's 15 s) and this script's own listener
node run as separate processes. Reported:

* ``latency_listener_ms``: at the listener, from the arrival of the command that opens the
  finger (the end of a window) to the arrival of that window's prediction: what a robot
  waiting for the answer sees;
* ``latency_node_ms``: the node's own ``latency_ms`` (end of window to publication), each
  window's too, and ``waited_node_ms``: its ``waited_ms``, the part of it spent waiting for
  stamped frames that could still be in flight;
* ``baseline``: the same close without ROS, in this process: ``predict_window`` on a window
  of as many readings and frames (the median of ``--repeats``) with everything extracted at
  the close, with the frames extracted ahead, and with the series too, as the node does now;
* windows processed (predictions against grasps replayed) and messages dropped (sent by the
  publisher, not received by the node), per domain.

No vendored data set pairs a camera with touch, so the model's two domains are paired by
class for timing only: iCub ``encoders`` grasps of an object with av-digits images of a digit
(``c0`` = blue_bear + 0, ...). The accuracy of that pairing means nothing; the timing does.

    OMP_NUM_THREADS=1 python perf/ros_latency.py --windows 8 --hold 15 --out perf/ros-latency.json
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # tests/roshelp.py, put on sys.path by run()
    from roshelp import Procs

ROOT = Path(__file__).resolve().parents[1]
AV = ROOT / "benchmarks" / "data" / "av_digits"
#: (class, iCub object, digit): learned pairs, then pre-training-only pairs
PAIRS = [("c0", "blue_bear", "0"), ("c1", "empty_coke", "1"), ("c2", "med_coke", "2")]
PRETRAIN = [("p0", "none", "3"), ("p1", "lotion", "4"), ("p2", "monkey_toy", "5")]


def build_data(
    folder: Path,
    trials: range,
    split: str,
    pairs: list,
    per_group: int = 5,
    size: tuple[int, int] | None = None,
    camera: str = "vision",
) -> None:
    """A manifest folder: per trial and pair one group, its encoders CSV and ``per_group``
    digit images (symbolic links to the vendored PNGs, or with ``size`` (W, H) copies
    enlarged to it, the camera's resolution)."""
    from clfusion_benchmarks.icub_grasp import load_grasps

    g = load_grasps()
    bounds = np.concatenate([[0], np.cumsum(g["steps"])])
    with open(AV / "manifest.csv", newline="") as fh:
        images = [r for r in csv.DictReader(fh) if r["modality"] == "vision"]
    (folder / "encoders").mkdir(parents=True, exist_ok=True)
    (folder / "vision").mkdir(exist_ok=True)
    lines = ["path,label,modality,group,split,domain"]
    for cls, obj, digit in pairs:
        mine = [r["path"] for r in images if r["label"] == digit]
        for k, trial in enumerate(trials):
            (i,) = np.flatnonzero((g["object"] == obj) & (g["trial"] == trial))
            series = g["encoders"][bounds[i] : bounds[i + 1]]
            rel = f"encoders/{obj}_{trial}.csv"
            body = "\n".join(",".join(repr(float(v)) for v in row) for row in series)
            (folder / rel).write_text(",".join(f"c{j}" for j in range(9)) + "\n" + body + "\n")
            group = f"{cls}_{trial}"
            lines.append(f"{rel},{cls},tactile,{group},{split},encoders")
            for src in mine[k * per_group : (k + 1) * per_group]:
                dst = folder / "vision" / Path(src).name
                if not dst.exists():
                    _place(AV / src, dst, size)
                lines.append(f"vision/{dst.name},{cls},{camera},{group},{split},vision")
    (folder / "manifest.csv").write_text("\n".join(lines) + "\n")


def _place(src: Path, dst: Path, size: tuple[int, int] | None) -> None:
    if size is None:
        os.symlink(src, dst)
        return
    import cv2

    image = cv2.imread(str(src), cv2.IMREAD_COLOR)
    cv2.imwrite(str(dst), cv2.resize(image, size, interpolation=cv2.INTER_LINEAR))


def fit_model(root: Path, camera: str = "vision") -> Path:
    from clfusion import Model

    build_data(root / "train", range(1, 13), "train", PAIRS, camera=camera)
    build_data(root / "pre", range(1, 13), "pretrain", PRETRAIN, camera=camera)
    merged = (root / "train" / "manifest.csv").read_text() + "".join(
        (root / "pre" / "manifest.csv").read_text().splitlines(True)[1:]
    )
    for sub in ("encoders", "vision"):
        for f in (root / "pre" / sub).iterdir():
            if not (root / "train" / sub / f.name).exists():
                shutil.move(str(f), root / "train" / sub / f.name)
    (root / "train" / "manifest.csv").write_text(merged)
    model = Model.fit("exfecam", data=root / "train", cache=root / "cache")
    return model.save(root / "model")


def baseline(model_path: Path, hold: float, rates: tuple[float, float], repeats: int) -> dict:
    """The close of a held grasp's window without ROS, median ms of ``repeats``: with every
    frame extracted at the close (``at_close_ms``, the node before issue 22), with the frames
    extracted while the window was open but the series at the close (``series_at_close_ms``)
    and with the series extracted ahead too, as the node does now (``incremental_ms``: the
    close scores and fuses); and what the window holds, raw and extracted (bytes)."""
    import threading

    from clfusion import Model
    from clfusion.ros.replay import read_groups, schedule
    from clfusion.ros.windows import Window, extract_ahead, extract_pending, predict_window

    model = Model.load(model_path)
    group = read_groups(model_path.parent / "replay", None, None)[0]
    events = schedule(group, {"encoders": rates[0], "vision": rates[1]}, hold)

    def window() -> Window:
        w = Window(0, 0.0)
        for _, domain, value in events:
            w.add(domain, value, 300)
        return w

    raw, lock = window(), threading.Lock()
    raw_bytes = sum(v.nbytes for vs in raw.samples.values() for v in vs)
    times: dict[str, list[float]] = {"at_close": [], "series_at_close": [], "incremental": []}
    feature_bytes = 0
    for _ in range(repeats):
        for way, ms in times.items():
            w = window()
            while way != "at_close" and extract_pending(model, w, "vision", lock):
                pass
            if way == "incremental":
                extract_ahead(model, w, "encoders", lock)
                feature_bytes = sum(_held(v) for vs in w.samples.values() for v in vs)
            t = time.perf_counter()
            predict_window(model, w, list(model.domains))
            ms.append(time.perf_counter() - t)
    return {
        **{f"{way}_ms": round(1000 * float(np.median(ms)), 2) for way, ms in times.items()},
        "window_bytes": {"raw": int(raw_bytes), "extracted": int(feature_bytes)},
    }


def _held(value) -> int:
    """Bytes a window holds for one sample: an extracted frame's feature row and scores."""
    if hasattr(value, "row"):
        return int(value.row.nbytes + value.scores.nbytes)
    return int(value.nbytes)


class Listener:
    """This script's node: arrival times of opening commands and of predictions."""

    def __init__(self) -> None:
        import rospy
        from std_msgs.msg import Float32, String

        rospy.init_node("clfusion_latency", anonymous=True, disable_signals=True)
        self.opened: list[float] = []
        self.predicted: list[tuple[float, dict]] = []
        self.closed = False
        self.lock = threading.Lock()
        rospy.Subscriber("/clfusion/actuation", Float32, self._actuation, queue_size=100)
        rospy.Subscriber("/clfusion/prediction", String, self._prediction, queue_size=100)

    def _actuation(self, msg) -> None:
        t = time.time()
        with self.lock:
            if msg.data > 0.5:
                self.closed = True
            elif self.closed:
                self.closed = False
                self.opened.append(t)

    def _prediction(self, msg) -> None:
        t = time.time()
        with self.lock:
            self.predicted.append((t, json.loads(msg.data)))


def replay(procs: Procs, model: Path, args: argparse.Namespace) -> tuple[Listener, dict, dict]:
    """The classifier and the listener up on the private roscore of ``procs``, then the grasps
    replayed; the listener, the publisher's counts sent and the classifier's summary."""
    root = procs.root
    # this process's own node (the listener) joins the same private graph
    os.environ.update({k: v for k, v in procs.env.items() if k.startswith("ROS")})
    procs.clfusion("classify", "classify", "--model", str(model), "--threads", "1")
    procs.wait_for("classify", "ready", 120)
    listener = Listener()
    flags = ["--hold", str(args.hold), "--subscribers", "2", "--gap", "1.0"]
    data = ["--data", str(root / "replay"), "--groups", str(args.windows)]
    pub = procs.clfusion("publish", "publish", *data, *flags)
    pub.wait(args.windows * (args.hold + 4) + 60)
    _wait(lambda: len(listener.predicted) >= args.windows, 30 + args.hold, "predictions")
    procs.stop("classify")
    sent = json.loads(procs.out("publish"))["replayed"]["sent"]
    lines = procs.out("classify").splitlines()
    summary = [json.loads(ln) for ln in lines if ln.startswith('{"summary"')][0]["summary"]
    return listener, sent, summary


def run(args: argparse.Namespace, root: Path) -> dict:
    model = fit_model(root, args.camera_modality)
    groups = range(15, 15 + -(-args.windows // len(PAIRS)))
    build_data(
        root / "replay", groups, "test", PAIRS, size=args.frame_size, camera=args.camera_modality
    )
    sys.path.insert(0, str(ROOT / "tests"))
    from roshelp import roscore  # the tests' private roscore: 127.0.0.1, a free port

    load_before = os.getloadavg()
    try:
        with roscore(root) as procs:
            listener, sent, summary = replay(procs, model, args)
    except AssertionError as exc:  # a process that did not start or ended early: one line
        raise SystemExit(f"ros_latency: {' '.join(str(exc).split())[:2000]}") from None
    load_after = os.getloadavg()
    lat_l = [1000 * (t - o) for (t, _), o in zip(listener.predicted, listener.opened, strict=False)]
    lat_n = [r["latency_ms"] for _, r in listener.predicted]
    base = baseline(model, args.hold, (10.0, 20.0), args.repeats)
    first = listener.predicted[0][1] if listener.predicted else {}
    return {
        "threads": 1,
        "hold_s": args.hold,
        "frame_size": list(args.frame_size) if args.frame_size else "28x28 (av-digits)",
        "camera_modality": args.camera_modality,
        "rates_hz": {"sensor": 10.0, "camera": 20.0, "actuation": 0.2},
        "load_average_1_5_15": {"before": load_before, "after": load_after},
        "windows_replayed": args.windows,
        "windows_predicted": len(listener.predicted),
        "samples_per_window": first.get("samples", {}),
        "clock": first.get("clock"),
        "sent": sent,
        "received": summary["received"],
        "dropped": {d: sent[d] - summary["received"].get(d, 0) for d in sent},
        "latency_listener_ms": _stats(lat_l),
        "latency_node_ms": _stats(lat_n),
        "latency_node_each_ms": [round(v, 2) for v in lat_n],
        "waited_node_ms": _stats([r.get("waited_ms", 0.0) for _, r in listener.predicted]),
        "baseline": base,
    }


def _stats(values: list[float]) -> dict:
    if not values:
        return {}
    return {
        "median": round(float(np.median(values)), 2),
        "p99": round(float(np.percentile(values, 99)), 2),
        "n": len(values),
    }


def _wait(ready, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while not ready():
        if time.time() > deadline:
            raise SystemExit(f"ros_latency: {what} not ready within {timeout:g} s")
        time.sleep(0.1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=8, help="grasps replayed")
    parser.add_argument("--hold", type=float, default=15.0, help="seconds per grasp (paper 15)")
    parser.add_argument("--repeats", type=int, default=5, help="baseline repeats")
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write")
    parser.add_argument(
        "--frame-size",
        type=lambda t: tuple(int(v) for v in t.lower().split("x")),
        default=None,
        metavar="WxH",
        help="replay the images at this size (e.g. 640x480; default their own 28x28)",
    )
    parser.add_argument(
        "--camera-modality",
        default="vision",
        help="the camera's modality: vision (the CNN clfusion pre-trains) or vision-backbone "
        "(the frozen pretrained EfficientNet-Lite0, docs/backbone.md)",
    )
    args = parser.parse_args()
    from clfusion.core.threads import limit_threads

    limit_threads(1)
    with tempfile.TemporaryDirectory(prefix="clfusion-ros-latency-") as tmp:
        result = run(args, Path(tmp))
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        from clfusion.core.files import atomic_write

        atomic_write(args.out, text + "\n")


if __name__ == "__main__":
    main()
