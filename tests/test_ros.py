"""``clfusion ros``: message decoding and grasp windows without ROS, then the nodes as separate
processes on a real roscore (``tests/roshelp.py``) over real recordings: vendored iCub grasps
exported as a manifest folder (tactile CSVs, one group per grasp, two domains) and av-digits
images for the camera message types. No real data set pairs a camera with touch, so the
issue's "camera silent" case is run as one tactile domain's publisher silent.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from needs import installed
from realdata import icub_grasp, icub_manifest, mnist_files
from roshelp import ROS_AVAILABLE, fit_digits, fit_icub, roscore

from clfusion.ros import decode
from clfusion.ros.windows import Windower

needs_ros = pytest.mark.skipif(not ROS_AVAILABLE, reason="ROS 1 (Debian ros-core) not installed")
#: ``ros record`` and ``ros export`` write and read bags through the rosbags package
needs_bags = installed("rosbags")
FAST = ("--sensor-rate", "100", "--gap", "0.1")


# -- without ROS ----------------------------------------------------------------------------


def test_readings_decode_and_malformed_ones_are_refused():
    grasp = icub_grasp("book_3")[:, :9]
    msg = SimpleNamespace(data=",".join(repr(float(v)) for v in grasp[0]))
    np.testing.assert_array_equal(decode.reading("csv", msg, 9), grasp[0])
    arr = SimpleNamespace(data=[float(v) for v in grasp[1]])
    np.testing.assert_array_equal(decode.reading("array", arr, 9), grasp[1])
    for bad in ("1,2", "a,b,c,d,e,f,g,h,i", ",".join(["nan"] * 9)):
        with pytest.raises(decode.Malformed):
            decode.reading("csv", SimpleNamespace(data=bad), 9)


@pytest.mark.parametrize("encoding", ["mono8", "rgb8", "bgr8", "compressed"])
def test_frames_round_trip_every_encoding(encoding):
    import cv2

    [(_, path)] = mnist_files(1, labels=[7])
    gray = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    rgb = np.ascontiguousarray(np.stack([gray, gray // 2, 255 - gray], axis=-1))
    fmt = "compressed" if encoding == "compressed" else "image"
    msg = decode.encode_frame(fmt, gray if encoding == "mono8" else rgb, SimpleNamespace, encoding)
    got = decode.frame(fmt, msg)
    np.testing.assert_array_equal(got, gray if encoding == "mono8" else rgb)


def test_broken_frames_are_malformed():
    from clfusion.ros.replay import malformed

    image = np.zeros((4, 5, 3), dtype=np.uint8)
    for n in (1, 2):
        with pytest.raises(decode.Malformed):
            decode.frame("image", malformed("image", SimpleNamespace, image, n))
    with pytest.raises(decode.Malformed):
        decode.frame("compressed", malformed("compressed", SimpleNamespace, image, 1))


def test_windows_by_actuation_and_by_duration():
    w = Windower(duration=1.0)
    for t in (0.0, 0.5, 0.9):
        w.sample("s", t, np.zeros(2))
    w.sample("s", 1.2, np.ones(2))  # past the fixed duration: a new window
    [first] = w.pop()
    assert (first.start, first.end, first.closed_by, first.counts()) == (
        0.0,
        1.0,
        "duration",
        {"s": 3},
    )
    w.actuation(1.5, 1.0)  # the first command: the fixed window closes, a grasp opens
    w.sample("s", 1.6, np.zeros(2))
    w.actuation(2.0, 0.0)
    w.sample("s", 2.1, np.zeros(2))  # between grasps: not used
    w.tick(10.0)
    second, third = w.pop()
    assert second.counts() == {"s": 1} and second.closed_by == "duration"
    assert third.counts() == {"s": 1} and third.closed_by == "actuation" and w.outside == 1


def test_a_long_window_keeps_its_frames_evenly():
    w = Windower(duration=100.0, cap=8)
    for i in range(40):
        w.sample("cam", float(i), np.array([i]))
    kept = [int(v[0]) for v in w.current.samples["cam"]]
    assert len(kept) <= 8 and kept[0] == 0 and np.all(np.diff(kept) == kept[1] - kept[0])


@needs_bags
def test_export_of_a_missing_bag_is_one_line(tmp_path, capsys):
    from clfusion.cli.main import main

    assert main(["ros", "export", str(tmp_path / "no.bag"), "--out", str(tmp_path / "x")]) == 2
    assert "bag not found" in capsys.readouterr().err


# -- on a real roscore ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def icub(tmp_path_factory):
    return fit_icub(tmp_path_factory.mktemp("icub"))


def _truths(folder: Path) -> list[str]:
    """Labels of the manifest's groups in replay order."""
    rows = list(csv.DictReader((folder / "manifest.csv").read_text().splitlines()))
    return [label for _, label in dict.fromkeys((r["group"], r["label"]) for r in rows)]


def _records(text: str, key: str = "window") -> list[dict]:
    lines = [json.loads(ln) for ln in text.splitlines() if ln.startswith("{")]
    return [r for r in lines if key in r]


def _summary(text: str) -> dict:
    [s] = _records(text, "summary")
    return s["summary"]


@pytest.fixture(scope="module")
def pipeline(icub, tmp_path_factory):
    """roscore, the classifier, a recorder and the replay publisher of the held-out grasps
    as four processes; what they printed, and the bag."""
    root = tmp_path_factory.mktemp("pipeline")
    bag = root / "run.bag"
    topics = "/clfusion/encoders,/clfusion/taxels,/clfusion/actuation,/clfusion/replay/truth,"
    with roscore(root / "ros") as p:
        p.clfusion("classify", "classify", "--model", str(icub.model))
        p.clfusion(
            "record", "record", "--out", str(bag), "--topics", topics + "/clfusion/prediction"
        )
        p.wait_for("classify", "ready")
        p.wait_for("record", "recording")
        p.clfusion("publish", "publish", "--data", str(icub.test), *FAST, "--subscribers", "2")
        assert p.finish("publish") == 0
        _wait_windows(p, "classify", len(_truths(icub.test)))
        p.stop("classify")
        p.stop("record")
    return SimpleNamespace(classify=p.out("classify"), publish=p.out("publish"), bag=bag)


def _replay(p, model, data, classify=(), publish=(), windows: int = 6) -> None:
    """Start the classifier on ``model``, replay the first ``windows`` groups of ``data`` and
    wait for their predictions (the classifier is left running)."""
    p.clfusion("classify", "classify", "--model", str(model), *classify)
    p.wait_for("classify", "ready")
    p.clfusion("publish", "publish", "--data", str(data), *publish, "--groups", str(windows))
    assert p.finish("publish") == 0
    _wait_windows(p, "classify", windows)


def _right_share(records: list[dict], data) -> float:
    """The share of predictions that name the replayed group's class, in replay order."""
    truths = _truths(data)[: len(records)]
    return float(np.mean([r["label"] == t for r, t in zip(records, truths, strict=True)]))


@needs_bags
@needs_ros
@pytest.mark.slow  # the icub fixture pre-trains two tactile extractors (~25 s)
def test_pipeline_predicts_every_held_out_grasp(icub, pipeline):
    """Every replayed grasp gives one prediction on /clfusion/prediction (read back from the
    recorded bag), most of them right, and no message is dropped."""
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_typestore

    truths = _truths(icub.test)
    records = _records(pipeline.classify)
    assert len(records) == len(truths)
    assert all(r["closed_by"] == "actuation" and not r["silent"] for r in records)
    right = np.mean([r["label"] == t for r, t in zip(records, truths, strict=True)])
    assert right >= 0.75, [(r["label"], t) for r, t in zip(records, truths, strict=True)]
    sent = json.loads(pipeline.publish)["replayed"]["sent"]
    assert _summary(pipeline.classify)["received"] == sent  # nothing dropped
    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader(pipeline.bag) as reader:
        on_topic = [
            json.loads(store.deserialize_ros1(raw, c.msgtype).data)
            for c, _, raw in reader.messages()
            if c.topic == "/clfusion/prediction"
        ]
    assert [r["label"] for r in on_topic] == [r["label"] for r in records]
    assert set(on_topic[0]) >= {"label", "scores", "unknown", "domains", "samples", "latency_ms"}


def _wait_windows(p, name: str, n: int, timeout: float = 30.0) -> None:
    deadline = time.time() + timeout
    while len(_records(p.out(name))) < n and time.time() < deadline:
        time.sleep(0.1)


@needs_ros
@pytest.mark.slow  # the icub fixture pre-trains two tactile extractors (~25 s)
def test_silent_domain_is_reported_and_the_other_predicts(icub, tmp_path):
    with roscore(tmp_path / "ros") as p:
        _replay(p, icub.model, icub.test, publish=(*FAST, "--domains", "encoders"))
        p.stop("classify")
    records = _records(p.out("classify"))
    assert len(records) == 6
    assert all(r["domains"] == ["encoders"] and r["silent"] == ["taxels"] for r in records)
    assert all(r["samples"]["taxels"] == 0 and r["samples"]["encoders"] > 0 for r in records)
    assert _right_share(records, icub.test) >= 0.5
    assert "domain taxels silent" in p.err("classify")


@needs_ros
@pytest.mark.slow  # the icub fixture pre-trains two tactile extractors (~25 s)
def test_malformed_messages_are_counted_and_skipped(icub, tmp_path):
    with roscore(tmp_path / "ros") as p:
        publish = (*FAST, "--format", "taxels=csv", "--malformed-every", "3")
        _replay(p, icub.model, icub.test, classify=("--format", "taxels=csv"), publish=publish)
        assert p.procs["classify"].poll() is None  # still running
        p.stop("classify")
    replayed = json.loads(p.out("publish"))["replayed"]
    summary = _summary(p.out("classify"))
    assert summary["malformed"] == replayed["malformed_sent"]
    assert min(summary["malformed"].values()) > 0
    assert summary["windows"] == 6 and summary["failed"] == 0
    for d in ("encoders", "taxels"):
        assert summary["received"][d] == replayed["sent"][d] - replayed["malformed_sent"][d]


@needs_ros
@pytest.mark.slow
def test_learn_a_new_object_then_classify_it(icub, tmp_path):
    """``ros learn`` records six grasps of ``book`` (unknown to the model), learns them into
    the bundle, and the next, held-out book grasps are classified as book."""
    from clfusion import Model

    model = tmp_path / "model"
    with roscore(tmp_path / "ros") as p:
        p.clfusion(
            "learn",
            "learn",
            "--model",
            str(icub.model),
            "--label",
            "book",
            "--windows",
            "6",
            "--out",
            str(model),
        )
        p.wait_for("learn", "ready")
        p.clfusion("publish", "publish", "--data", str(icub.book), *FAST)
        assert p.finish("publish") == 0
        _wait_windows(p, "learn", 6)
        deadline = time.time() + 60
        while '"learned"' not in p.out("learn") and time.time() < deadline:
            time.sleep(0.2)
        p.clfusion("publish2", "publish", "--data", str(icub.book_test), *FAST)
        assert p.finish("publish2") == 0
        _wait_windows(p, "learn", 10)
        p.stop("learn")
    records = _records(p.out("learn"))
    assert len(records) == 10
    assert all(r["learning"] == "book" for r in records[:6])
    assert all(r["label"] != "book" for r in records[:6])  # the old model cannot say book
    assert sum(r["unknown"] for r in records[:6]) >= 3  # and mostly flags it unknown
    after = [r["label"] for r in records[6:]]
    assert after.count("book") >= 3, after
    assert "book" in Model.load(model).learned_classes
    assert "book" not in Model.load(icub.model).learned_classes  # --out: the old one kept


@needs_bags
@needs_ros
@pytest.mark.slow
def test_recorded_bag_exports_a_folder_fit_accepts(icub, pipeline, tmp_path):
    """The pipeline's bag becomes a manifest folder: one window per replayed grasp, its label
    the replayed truth, its series the grasp's own readings; ``clfusion fit`` fits it."""
    bag = pipeline.bag
    out = tmp_path / "exported"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cli = [sys.executable, "-m", "clfusion.cli"]
    done = subprocess.run(
        [*cli, "ros", "export", str(bag), "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader((out / "manifest.csv").read_text().splitlines()))
    truths = _truths(icub.test)
    assert len(rows) == 2 * len(truths)
    for r in rows:
        obj_trial = r["group"].split("_", 1)[1]
        grasp = icub_grasp(obj_trial)
        cols = slice(0, 9) if r["domain"] == "encoders" else slice(14, 74)
        got = np.loadtxt(out / r["path"], delimiter=",", skiprows=1, ndmin=2)
        np.testing.assert_array_equal(got, grasp[:, cols])
        assert r["label"] == obj_trial.rsplit("_", 1)[0] and r["split"] == ""
    fit = subprocess.run(
        [
            *cli,
            "fit",
            "--strategy",
            "exfecam",
            "--data",
            str(out),
            "--pretrain",
            "shared",
            "--out",
            str(tmp_path / "m"),
            "--quiet",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert fit.returncode == 0, fit.stderr
    assert "learned encoders" in fit.stdout


@pytest.fixture(scope="module")
def digits(tmp_path_factory):
    return fit_digits(tmp_path_factory.mktemp("digits"))


@needs_ros
@pytest.mark.parametrize(
    "fmt,encoding",
    [
        ("image", "bgr8"),
        pytest.param("image", "mono8", marks=pytest.mark.slow),
        pytest.param("image", "rgb8", marks=pytest.mark.slow),
        pytest.param("compressed", "rgb8", marks=pytest.mark.slow),
    ],
)
def test_camera_messages_classify_digits(digits, tmp_path, fmt, encoding):
    """sensor_msgs/Image and CompressedImage of real digit images: each group of five frames
    is one window, classified from its frames."""
    topic = "/clfusion/vision" + ("/compressed" if fmt == "compressed" else "")
    with roscore(tmp_path / "ros") as p:
        p.clfusion(
            "classify",
            "classify",
            "--model",
            str(digits.model),
            "--format",
            f"vision={fmt}",
            "--topic",
            f"vision={topic}",
        )
        p.wait_for("classify", "ready")
        p.clfusion(
            "publish",
            "publish",
            "--data",
            str(digits.test),
            "--camera-rate",
            "100",
            "--gap",
            "0.1",
            "--format",
            f"vision={fmt}",
            "--encoding",
            encoding,
            "--topic",
            f"vision={topic}",
        )
        assert p.finish("publish") == 0
        truths = _truths(digits.test)
        _wait_windows(p, "classify", len(truths))
        p.stop("classify")
    records = _records(p.out("classify"))
    assert len(records) == len(truths) and all(r["samples"]["vision"] == 5 for r in records)
    right = np.mean([r["label"] == t for r, t in zip(records, truths, strict=True)])
    assert right >= 0.8, [(r["label"], t) for r, t in zip(records, truths, strict=True)]


@needs_ros
@pytest.mark.slow
def test_fixed_windows_without_actuation_from_a_ros_param(icub, tmp_path):
    """No P3: windows last the ``~window`` ROS param (given as ``_window:=1.0``, as rosrun
    passes private params), one per replayed grasp, each held 0.6 s."""
    with roscore(tmp_path / "ros") as p:
        publish = ("--sensor-rate", "100", "--gap", "0.3", "--hold", "0.6", "--no-actuation")
        _replay(p, icub.model, icub.test, classify=("_window:=1.0",), publish=publish)
        p.stop("classify")
    records = _records(p.out("classify"))
    assert len(records) == 6 and all(r["closed_by"] == "duration" for r in records)
    assert all(50 <= r["samples"]["encoders"] <= 60 for r in records)
    assert _right_share(records, icub.test) >= 0.5


def test_a_domain_no_message_carries_is_refused_at_start(digits_npz, tmp_path, capsys):
    """A model over feature vectors has no ROS message type: one line, exit 2."""
    from clfusion import Model
    from clfusion.cli.main import main

    path = Model.fit("exfecam", data=digits_npz).save(tmp_path / "m")
    assert main(["ros", "classify", "--model", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "a modality that takes readings, frames or a waveform" in err and "\n" not in err


@needs_bags
@needs_ros
def test_no_master_is_one_line_not_a_wait(tmp_path):
    """rospy waits for a master forever; the commands say there is none and exit 1."""
    from roshelp import free_port, ros_env

    env = ros_env(tmp_path, free_port())  # nothing listens there
    cmd = [sys.executable, "-m", "clfusion.cli", "ros", "record", "--out", str(tmp_path / "b")]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "no ROS master at http://127.0.0.1:" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_windows_written_as_a_manifest_read_back_unchanged(tmp_path):
    """``write_windows`` (``ros learn`` and ``ros export``): the folder benchmark reads the
    same series and frames back, one group per window."""
    import cv2

    from clfusion.core import registry
    from clfusion.ros.windows import Window, write_windows

    grasp = icub_grasp("lotion_4")[:, :9]
    [(_, path)] = mnist_files(1, labels=[3])
    frame = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), cv2.COLOR_GRAY2RGB)
    frame[:, :, 0] //= 2  # not gray: the channel order is checked
    other = icub_grasp("lotion_5")[:, :9]
    windows = [
        (Window(0, 0.0, samples={"enc": list(grasp), "cam": [frame, 255 - frame]}), "lotion", "g0"),
        (Window(1, 1.0, samples={"enc": list(other), "cam": [frame]}), "lotion", "g1"),
    ]
    assert write_windows(tmp_path / "w", windows, {"enc": "tactile", "cam": "vision"}) == 5
    source = registry.lookup("benchmarks", "folder").build(tmp_path / "w")
    enc, cam = sorted(source.domains, key=lambda d: d.name != "enc")
    assert list(enc.groups) == ["g0", "g1"] and list(cam.groups) == ["g0", "g0", "g1"]
    tactile, vision = (registry.lookup("modalities", m) for m in ("tactile", "vision"))
    np.testing.assert_array_equal(tactile.load(enc.items[0]), grasp)
    np.testing.assert_array_equal(tactile.load(enc.items[1]), other)
    np.testing.assert_array_equal(vision.load(cam.items[0]), frame)
    np.testing.assert_array_equal(vision.load(cam.items[1]), 255 - frame)


def test_replay_groups_in_manifest_order_with_video_frames(tmp_path):
    """``ros publish`` reads a grasp's CSV as readings and a video as its frames (10 per s),
    groups in the order the manifest first names them."""
    import cv2
    from test_video import write_clip

    from clfusion.ros.replay import read_groups, schedule

    [(_, path)] = mnist_files(1, labels=[5])
    write_clip(tmp_path / "clip.avi", cv2.imread(str(path), cv2.IMREAD_UNCHANGED), seconds=2.0)
    icub_manifest(tmp_path, {"lotion": ("test", range(2, 3)), "book": ("test", range(1, 2))})
    lines = (tmp_path / "manifest.csv").read_text().splitlines()
    lines.append("clip.avi,book,vision,book_1,test,camera")
    (tmp_path / "manifest.csv").write_text("\n".join(lines) + "\n")
    lotion, book = read_groups(tmp_path, "test", None)
    assert (lotion.name, book.name, book.label) == ("lotion_2", "book_1", "book")
    readings = book.streams["encoders"][1]
    np.testing.assert_array_equal(np.stack(readings), icub_grasp("book_1")[:, :9])
    frames = book.streams["camera"][1]
    assert len(frames) == 20 and frames[0].shape == (48, 64, 3)
    events = schedule(book, {"encoders": 10.0, "taxels": 10.0, "camera": 20.0}, hold=3.0)
    assert sum(d == "camera" for _, d, _ in events) == 60  # cycled to fill 3 s at 20 Hz
    assert [t for t, _, _ in events] == sorted(t for t, _, _ in events)
