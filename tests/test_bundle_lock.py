"""No lost update (:mod:`clfusion.model.locking`): ``learn`` and ``merge`` hold the bundle's
lock from reading it to writing it, so of two processes learning into one bundle the second
waits, says who it waits for, then learns on top of the first's result; ``--no-wait``
refuses in one line; ``fit --out`` over an existing bundle needs ``--force``."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from featurefolder import rows_folder

from clfusion import Model
from clfusion.cli.main import main
from clfusion.model.locking import bundle_lock, lock_path


@pytest.fixture
def bundle(tmp_path):
    """A saved model of digits 0-3 and two folders, one of digit 8 and one of digit 9."""
    from sklearn.datasets import load_digits

    X, y = load_digits(return_X_y=True)
    y = y.astype(str)
    low = np.isin(y, list("0123"))
    Model.fit(
        "exfecam",
        X=X[low],
        y=y[low],
        domain="pixels",
        modalities={"pixels": "features"},
        splits="train",
    ).save(tmp_path / "m")
    eights = rows_folder(tmp_path / "eights", X[y == "8"], y[y == "8"])
    nines = rows_folder(tmp_path / "nines", X[y == "9"], y[y == "9"])
    return tmp_path / "m", eights, nines


@pytest.mark.slow  # two CLI processes, each importing torch
def test_two_learning_processes_lose_no_update(bundle):
    path, eights, nines = bundle
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with bundle_lock(path):  # both must wait: the test holds the lock until they do
        procs = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "clfusion.cli",
                    "learn",
                    "--model",
                    str(path),
                    "--data",
                    str(data),
                    "--quiet",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
            )  # fmt: skip
            for data in (eights, nines)
        ]
        waited = [proc.stderr.readline() for proc in procs]  # blocks until each says it waits
        for line in waited:
            assert (
                line.strip()
                == f"clfusion: waiting for the lock on {path} held by pid {os.getpid()}"
            )
        time.sleep(0.2)
        assert all(proc.poll() is None for proc in procs)  # still waiting, nothing written
    for proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        assert f"wrote {path}" in out
    learned = Model.load(path).learned_classes
    assert {"8", "9"} <= set(learned) and {"0", "1", "2", "3"} <= set(learned)
    assert not lock_path(path).with_suffix(".lock.pid").exists()


def test_no_wait_refuses_in_one_line(bundle, capsys):
    path, eights, _ = bundle
    before = sorted(p.name for p in path.iterdir())
    with bundle_lock(path):
        assert main(["learn", "--model", str(path), "--data", str(eights), "--no-wait"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"clfusion: error: {path} is locked by pid {os.getpid()}")
        assert "\n" not in err
        args = ["merge", str(path), str(path), "--out", str(path), "--no-wait"]
        assert main(args) == 2
    assert sorted(p.name for p in path.iterdir()) == before
    assert "8" not in Model.load(path).learned_classes
    assert main(["learn", "--model", str(path), "--data", str(eights), "--no-wait"]) == 0
    assert "8" in Model.load(path).learned_classes


def test_fit_over_an_existing_bundle_needs_force(bundle, capsys):
    path, eights, nines = bundle
    both = nines.parent / "both"
    data = rows_folder(both, *_rows_of(eights, nines))
    args = ["fit", "--strategy", "exfecam", "--data", str(data), "--out", str(path), "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err == f"clfusion: error: {path} holds a model bundle already: pass --force to replace it"
    )
    assert "0" in Model.load(path).learned_classes  # untouched
    assert main([*args, "--force"]) == 0
    assert sorted(Model.load(path).learned_classes) == ["8", "9"]


def _rows_of(*folders: Path) -> tuple[np.ndarray, np.ndarray]:
    X, y = [], []
    for folder in folders:
        for row in csv.DictReader((folder / "manifest.csv").read_text().splitlines()):
            X.append(np.load(folder / row["path"]))
            y.append(row["label"])
    return np.array(X), np.array(y)


def test_ros_learn_adds_to_the_bundle_as_it_is_when_it_learns(bundle, capsys, monkeypatch):
    """``ros learn`` into the bundle it loaded: a ``learn`` that wrote into it meanwhile is
    kept (the node reloads it under the lock), and the windows' class is added. The node's
    learn path runs without ROS: its log lines (rospy's, in a running node) are collected."""
    from types import SimpleNamespace

    from clfusion.ros import node as ros_node
    from clfusion.ros.node import ClassifierNode, Learning
    from clfusion.ros.windows import Window, domain_features

    said: list[tuple[str, str]] = []
    monkeypatch.setattr(ros_node, "_log", lambda level, text: said.append((level, text)))

    path, eights, nines = bundle
    running = Model.load(path)  # what the node serves
    assert main(["learn", "--model", str(path), "--data", str(nines), "--quiet"]) == 0
    X, _ = _rows_of(eights)
    windows = []
    for i in range(3):
        w = Window(i, 0.0)
        for x in X[i::3][:10]:
            w.add("pixels", x, 0)
        w.features["pixels"] = domain_features(running, w, "pixels")  # as the node extracts
        windows.append(w)
    node = ClassifierNode.__new__(ClassifierNode)  # no subscriptions: only the learn path
    node.model, node.settings = running, SimpleNamespace(quiet=True)
    node.domains = list(running.domains)
    node.learning = Learning("8", path, 3, None, windows, model_path=path)
    node._learn()
    learned = set(Model.load(path).learned_classes)
    assert {"0", "1", "2", "3", "8", "9"} <= learned and set(node.model.learned_classes) == learned
    [(level, text)] = said
    assert level == "loginfo" and json.loads(text.removeprefix("clfusion: "))["learned"] == "8"
