"""The ROS 1 package (``ros/``: ``package.xml``, launch files, the node executable) and the
prediction JSON's contract (``docs/ros.md``, "roslaunch" and "Prediction JSON").

Without ROS: the package and launch XML parse, each launch node runs a real ``clfusion``
entry point with arguments clfusion's parser takes, and its private params are ones the node
reads; the record the node publishes (rospy made unimportable) carries ``version`` and
exactly the documented keys. With Debian's ROS 1: catkin_pkg validates the package, roslaunch
loads the launch files and prints the node's command, and ``replay.launch`` run by roslaunch
on a private roscore publishes one prediction per replayed group."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from types import ModuleType, SimpleNamespace

import numpy as np
import pytest
from needs import installed
from realdata import mnist_files
from roshelp import ROS_AVAILABLE, fit_digits, roscore

import clfusion
from clfusion.cli.main import parse_args
from clfusion.ros import decode, node

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ros"
LAUNCH = PACKAGE / "launch"
needs_ros = pytest.mark.skipif(not ROS_AVAILABLE, reason="ROS 1 (Debian ros-core) not installed")


def _launch_nodes(name: str, **values: str) -> list[tuple[ET.Element, list[str]]]:
    """Each ``<node>`` of a launch file with its ``args`` split, ``$(arg X)`` replaced by
    ``values`` or the arg's default (``<include>`` files are read as roslaunch reads them)."""
    root = ET.parse(LAUNCH / name).getroot()
    given = {a.get("name"): a.get("default") for a in root.iter("arg")}
    given.update(values)
    out = []
    for inc in root.iter("include"):
        passed = {a.get("name"): a.get("value") for a in inc.iter("arg")}
        passed = {
            k: re.sub(r"\$\(arg (\w+)\)", lambda m: given[m[1]], v) for k, v in passed.items()
        }
        out += _launch_nodes(Path(inc.get("file")).name, **passed)
    for n in root.iter("node"):
        for key in ("name", "args"):
            n.set(key, re.sub(r"\$\(arg (\w+)\)", lambda m: given[m[1]] or "", n.get(key, "")))
        out.append((n, shlex.split(n.get("args"))))
    return out


def test_package_xml_names_the_clfusion_package_at_its_version():
    root = ET.parse(PACKAGE / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") in ("2", "3")
    assert root.findtext("name") == "clfusion" and root.findtext("version") == clfusion.__version__
    depends = {d.text for d in root.iter("exec_depend")}
    assert {"rospy", "std_msgs", "sensor_msgs"} <= depends


def test_the_launch_nodes_run_a_clfusion_entry_point_with_the_model():
    """The node executable runs ``clfusion ros`` ("$@"), ``clfusion`` being the distribution's
    console script, and each node's arguments parse with clfusion's own parser."""
    import tomllib

    script = PACKAGE / "scripts" / "clfusion_ros"
    assert os.access(script, os.X_OK)
    [line] = [ln for ln in script.read_text().splitlines() if ln.startswith("exec ")]
    assert shlex.split(line) == ["exec", "clfusion", "ros", "$@"]
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["clfusion"] == "clfusion.cli.main:main"
    nodes = _launch_nodes("replay.launch", model="/robot/model", data="/robot/grasps")
    assert [n.get("name") for n, _ in nodes] == ["clfusion_classifier", "clfusion_replay"]
    assert all((n.get("pkg"), n.get("type")) == ("clfusion", script.name) for n, _ in nodes)
    (_, classify), (_, publish) = nodes
    args, _ = parse_args(["ros", *classify])
    assert (args.ros_command, str(args.model), args.threads) == ("classify", "/robot/model", 1)
    args, _ = parse_args(["ros", *publish])
    assert (args.ros_command, str(args.data)) == ("publish", "/robot/grasps")
    assert ET.parse(LAUNCH / "classifier.launch").getroot().find("arg").get("default") is None


def test_the_launch_params_are_ones_the_node_reads(monkeypatch):
    """``ros1.settings_for`` against a stand-in rospy that records which private params it
    asks for: every ``<param>`` of classifier.launch is one of them."""
    from clfusion.ros import ros1

    asked: list[str] = []
    fake = ModuleType("rospy")
    fake.get_param = lambda name, default=None: asked.append(name.removeprefix("~")) or default
    monkeypatch.setitem(sys.modules, "rospy", fake)
    model = SimpleNamespace(domains={"vision": SimpleNamespace(modality="vision")})
    flags = dict.fromkeys(("window", "threshold", "max_frames", "sensor_rate", "camera_rate"))
    ros1.settings_for(model, SimpleNamespace(topic={}, format={}, quiet=True, **flags))
    [(launched, _)] = _launch_nodes("classifier.launch", model="m")
    params = {p.get("name") for p in launched.iter("param")}
    assert params and params <= set(asked), (params, asked)


# -- the prediction JSON's contract ----------------------------------------------------------


@pytest.fixture(scope="module")
def digits(tmp_path_factory):
    return fit_digits(tmp_path_factory.mktemp("digits"))


def _documented() -> dict[str, str]:
    """The contract table of docs/ros.md's "Prediction JSON": key path to when it is present."""
    text = (ROOT / "docs" / "ros.md").read_text()
    section = text.split("## Prediction JSON\n", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([^`]+)` \| [^|]+ \| ([^|]+) \|", section, re.M)
    return {key: present.strip() for key, present in rows}


def _paths(record: dict, classes: set[str], domains: set[str]) -> set[str]:
    """A record's key paths, class names as ``CLASS`` and domain names as ``DOMAIN``."""
    out: set[str] = set()

    def walk(value, prefix: str) -> None:
        if not isinstance(value, dict) or not value:
            out.add(prefix)
            return
        for key, inner in value.items():
            name = "CLASS" if prefix == "scores" else "DOMAIN" if key in domains else key
            walk(inner, f"{prefix}.{name}" if prefix else name)

    walk(record, "")
    return out


def _published(model_path: Path, learning=None) -> dict:
    """One window of six real digit frames through the node, rospy unimportable."""
    from clfusion import Model

    model = Model.load(model_path)
    settings = node.Settings({"vision": "/clfusion/vision"}, {"vision": "image"},
                             {"vision": 20.0}, window=1.0, quiet=True)  # fmt: skip
    now = [0.0]
    cls = node.ClassifierNode(model, settings, learning, clock=lambda: now[0])
    published: list[str] = []
    for i, (_, path) in enumerate(mnist_files(2, labels=[0, 1, 2])):
        import cv2

        now[0] = i / 10
        frame = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cls.on_message(decode.encode_frame("image", frame, SimpleNamespace), "vision")
        cls.step(published.append)
    now[0] = 1.0
    cls.step(published.append)
    [record] = [json.loads(p) for p in published]
    return record


def test_the_published_record_has_the_version_and_the_documented_keys(
    digits, monkeypatch, caplog, tmp_path
):
    monkeypatch.setitem(sys.modules, "rospy", None)  # import rospy fails: no ROS here
    documented = _documented()
    assert documented["version"] == "always" and "learning" in documented
    record = _published(digits.model)
    assert record["version"] == node.MESSAGE_VERSION == 1
    from clfusion import Model

    names = set(Model.load(digits.model).classes)
    assert set(record["scores"]) == names and sum(record["scores"].values()) == pytest.approx(1)
    paths = _paths(record, names, {"vision"})
    assert paths == {k for k, when in documented.items() if k != "learning"}
    plan = node.Learning("9", tmp_path / "out", windows=3)  # records, never due here
    learned = _published(digits.model, plan)
    assert learned["learning"] == "9" and _paths(learned, names, {"vision"}) == set(documented)
    settings = node.Settings({"vision": "/v"}, {"vision": "image"}, {"vision": 20.0})
    cls = node.ClassifierNode(Model.load(digits.model), settings, None, clock=lambda: 0.0)
    cls.on_message(SimpleNamespace(data=b"", height=2, width=2, encoding="x", step=2), "vision")
    cls.on_message(SimpleNamespace(data=b"", height=2, width=2, encoding="x", step=2), "vision")
    warned = [r for r in caplog.records if "malformed vision message" in r.getMessage()]
    assert cls.malformed["vision"] == 2 and len(warned) == 1  # through logging, throttled


# -- with ROS 1 -----------------------------------------------------------------------------


@needs_ros
def test_catkin_validates_the_package():
    from catkin_pkg.package import parse_package

    package = parse_package(str(PACKAGE / "package.xml"))
    package.validate()  # raises on what a format-3 package.xml must not hold
    assert (package.name, package.package_format) == ("clfusion", 3)


def _ros_env(base: dict[str, str]) -> dict[str, str]:
    """``ROS_PACKAGE_PATH`` to ``ros/`` and this venv's ``clfusion`` first on ``PATH``."""
    path = f"{Path(sys.executable).parent}{os.pathsep}{base.get('PATH', os.environ['PATH'])}"
    return {**base, "ROS_PACKAGE_PATH": str(PACKAGE), "PATH": path}


@needs_ros
def test_roslaunch_loads_both_and_prints_the_nodes_command(tmp_path):
    env = _ros_env({**os.environ, "ROS_HOME": str(tmp_path)})

    def roslaunch(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(["roslaunch", *argv], env=env, capture_output=True, text=True,
                              timeout=60)  # fmt: skip

    got = roslaunch("--nodes", str(LAUNCH / "replay.launch"), "model:=/m", "data:=/d")
    assert got.stdout.split() == ["/clfusion_classifier", "/clfusion_replay"], got.stderr
    got = roslaunch("--args", "/clfusion_classifier", str(LAUNCH / "classifier.launch"),
                    "model:=/robot/model")  # fmt: skip
    command = shlex.split(got.stdout.strip())
    assert command[1:] == [
        str(PACKAGE / "scripts" / "clfusion_ros"),
        "classify",
        "--model",
        "/robot/model",
        "--threads",
        "1",
        "__name:=clfusion_classifier",
    ]
    missing = roslaunch("--nodes", str(LAUNCH / "classifier.launch"))
    assert missing.returncode != 0 and "requires the 'model' arg to be set" in missing.stderr


@needs_ros
def test_roslaunch_replay_publishes_a_prediction_per_group(digits, tmp_path):
    """``roslaunch replay.launch`` on a private roscore: the classifier and the publisher as
    roslaunch starts them; every replayed group is one prediction of the contract."""
    truths = _truths(digits.test)
    with roscore(tmp_path / "ros") as p:
        p.env = _ros_env(p.env)
        p.start("launch", "roslaunch", str(LAUNCH / "replay.launch"), f"model:={digits.model}",
                f"data:={digits.test}", "publish_args:=--camera-rate 100 --gap 0.1")  # fmt: skip
        records = _records_until(p, "launch", len(truths), timeout=90.0)
        p.stop("launch")
    assert len(records) == len(truths), p.out("launch")[-3000:] + p.err("launch")[-3000:]
    assert all(r["version"] == 1 and r["samples"]["vision"] == 5 for r in records)
    right = np.mean([r["label"] == t for r, t in zip(records, truths, strict=True)])
    assert right >= 0.8, [(r["label"], t) for r, t in zip(records, truths, strict=True)]


def _records_until(p, name: str, n: int, timeout: float) -> list[dict]:
    """The predictions a process printed, once there are ``n`` (or it ended, or time ran out)."""
    deadline = time.time() + timeout
    while True:
        lines = p.out(name).splitlines()
        records = [json.loads(ln) for ln in lines if ln.startswith('{"version"')]
        if len(records) >= n or p.procs[name].poll() is not None or time.time() > deadline:
            return records
        time.sleep(0.2)


def _truths(folder: Path) -> list[str]:
    """The labels of a manifest's groups in replay order (columns path, label, _, group)."""
    rows = [ln.split(",") for ln in (folder / "manifest.csv").read_text().splitlines()[1:]]
    return [label for _, label in dict.fromkeys((r[3], r[1]) for r in rows)]


# -- ROS 2, offline ---------------------------------------------------------------------------


@installed("rosbags")
def test_a_ros2_bag_converted_by_rosbags_exports_as_a_ros1_one(tmp_path, capsys):
    """docs/ros.md's offline way for a ROS 2 user: a ROS 2 bag (CDR messages, as ``ros2 bag
    record`` writes one) converted by ``rosbags-convert`` exports one grasp window whose CSV
    holds the readings sent."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from clfusion.cli.main import main

    store = get_typestore(Stores.ROS2_HUMBLE)
    f32, arr = "std_msgs/msg/Float32", "std_msgs/msg/Float32MultiArray"
    layout = store.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    readings = np.random.default_rng(0).normal(size=(10, 4)).astype(np.float32)
    with Writer(tmp_path / "ros2bag", version=8) as writer:
        act = writer.add_connection("/clfusion/actuation", f32, typestore=store)
        finger = writer.add_connection("/clfusion/finger", arr, typestore=store)
        for t, value in ((0.0, 1.0), (1.2, 0.0)):  # the finger closes, then opens
            writer.write(
                act, int((100 + t) * 1e9), store.serialize_cdr(store.types[f32](data=value), f32)
            )
        for k, r in enumerate(readings):
            msg = store.types[arr](layout=layout, data=r)
            writer.write(finger, int((100.01 + k * 0.1) * 1e9), store.serialize_cdr(msg, arr))
    convert = Path(sys.executable).parent / "rosbags-convert"
    subprocess.run([str(convert), "--src", str(tmp_path / "ros2bag"), "--dst",
                    str(tmp_path / "run.bag")], check=True, timeout=120)  # fmt: skip
    argv = ["ros", "export", str(tmp_path / "run.bag"), "--label", "cup"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["windows"] == 1
    got = np.loadtxt(tmp_path / "out" / "finger" / "w0000.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(got, readings, rtol=1e-6)
