"""A private roscore and the ``clfusion ros`` processes of a test, every one bounded in time.

Also the models the ROS tests classify with (:func:`fit_icub`, :func:`fit_digits`).

The core listens on 127.0.0.1 on a free port of its own, with ROS_HOME and the logs in the
test's temporary folder, so tests never meet another ROS graph. Every process is started in a
session of its own and stopped by its pid: SIGINT (rospy's shutdown), then SIGKILL of its
process group after a timeout, so a test leaves nothing running however it fails.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager, suppress
from importlib.util import find_spec
from pathlib import Path
from types import SimpleNamespace

#: roscore on the machine and rospy importable here (``.ci/run`` makes both so)
ROS_AVAILABLE = Path("/usr/bin/roscore").exists() and find_spec("rospy") is not None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ros_env(root: Path, port: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROS")}
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}",
        ROS_IP="127.0.0.1",
        ROS_HOME=str(root / "ros_home"),
        ROS_LOG_DIR=str(root / "ros_log"),
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
        PYTHONUNBUFFERED="1",
    )
    return env


class Procs:
    """The processes of one test: started with :meth:`start`, all stopped by :meth:`stop_all`."""

    def __init__(self, root: Path, env: dict[str, str]) -> None:
        self.root, self.env, self.procs = root, env, {}

    def start(self, name: str, *argv: str) -> subprocess.Popen:
        with (
            open(self.root / f"{name}.out", "w") as out,
            open(self.root / f"{name}.err", "w") as err,
        ):
            proc = subprocess.Popen(
                list(argv), stdout=out, stderr=err, env=self.env, start_new_session=True
            )
        self.procs[name] = proc
        return proc

    def clfusion(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, sys.executable, "-m", "clfusion.cli", "ros", *args)

    def wait_for(self, name: str, text: str, timeout: float = 60.0) -> None:
        """Until ``text`` is in the process's stderr; fails if it exits or time runs out."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            if text in self.err(name):
                return
            if self.procs[name].poll() is not None:
                raise AssertionError(
                    f"{name} exited {self.procs[name].returncode}: {self.err(name)[-2000:]}"
                )
            time.sleep(0.1)
        raise AssertionError(f"{name}: no {text!r} within {timeout} s: {self.err(name)[-2000:]}")

    def finish(self, name: str, timeout: float = 60.0) -> int:
        """Wait for a process that ends by itself."""
        try:
            return self.procs[name].wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop(name)
            raise AssertionError(f"{name} did not finish in {timeout} s") from None

    def stop(self, name: str, timeout: float = 20.0) -> int:
        proc = self.procs[name]
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        else:  # its children (roscore's master and rosout) may outlive it
            with suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        return proc.returncode

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name)
            with suppress(ProcessLookupError):  # nothing of the group may outlive the test
                os.killpg(self.procs[name].pid, signal.SIGKILL)

    def out(self, name: str) -> str:
        return (self.root / f"{name}.out").read_text()

    def err(self, name: str) -> str:
        return (self.root / f"{name}.err").read_text()


@contextmanager
def roscore(root: Path, timeout: float = 30.0):
    """A running roscore and the :class:`Procs` of the test; everything stopped on exit."""
    root.mkdir(parents=True, exist_ok=True)
    port = free_port()
    procs = Procs(root, ros_env(root, port))
    try:
        procs.start("roscore", "roscore", "-p", str(port))
        deadline = time.time() + timeout
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    break
            except OSError:
                if time.time() > deadline or procs.procs["roscore"].poll() is not None:
                    raise AssertionError(f"roscore did not start: {procs.err('roscore')}") from None
                time.sleep(0.1)
        yield procs
    finally:
        procs.stop_all()


# -- the models the ROS tests classify with ---------------------------------------------------

KNOWN = ("blue_bear", "empty_coke", "med_coke")
HELD_OUT = range(15, 21)


def fit_icub(root: Path) -> SimpleNamespace:
    """An exfecam model of three iCub objects (three others pre-train only) and manifest
    folders of held-out grasps of those objects and of grasps of ``book``, which it never saw."""
    import torch
    from realdata import icub_manifest

    from clfusion import Model

    torch.set_num_threads(1)
    plan = {o: ("pretrain", range(1, 7)) for o in ("none", "monkey_toy", "lotion")}
    plan.update({o: ("train", range(1, 13)) for o in KNOWN})
    icub_manifest(root / "train", plan)
    model = Model.fit(
        "exfecam", data=root / "train", pretrain_protocol="disjoint", cache=root / "cache"
    )
    test = icub_manifest(root / "test", {o: ("test", HELD_OUT) for o in KNOWN})
    book = icub_manifest(root / "book", {"book": ("train", range(1, 7))})
    book_test = icub_manifest(root / "book_test", {"book": ("test", range(15, 19))})
    return SimpleNamespace(
        model=model.save(root / "model"), test=test, book=book, book_test=book_test, root=root
    )


def fit_digits(root: Path) -> SimpleNamespace:
    """A vision model of three digits (av-digits PNGs, shared pre-training) and a folder of
    other images of those digits, five per group."""
    import torch
    from realdata import mnist_files

    from clfusion import Model

    torch.set_num_threads(1)
    files = mnist_files(40, labels=[0, 1, 2])
    lines = ["path,label,modality,group,split,domain"]
    test = ["path,label,modality,group,split,domain"]
    for i, (label, path) in enumerate(files):
        k = i % 40
        if k < 30:
            split = "pretrain" if k < 15 else "train"
            lines.append(f"{path},{label},vision,,{split},vision")
        else:
            test.append(f"{path},{label},vision,d{label}_{k // 35},,vision")
    for folder, body in ((root / "train", lines), (root / "test", test)):
        folder.mkdir()
        rows = []
        for ln in body[1:]:
            src, rest = ln.split(",", 1)
            os.symlink(src, folder / Path(src).name)
            rows.append(f"{Path(src).name},{rest}")
        (folder / "manifest.csv").write_text("\n".join([body[0], *rows]) + "\n")
    model = Model.fit(
        "exfecam", data=root / "train", pretrain_protocol="shared", cache=root / "cache"
    )
    return SimpleNamespace(model=model.save(root / "model"), test=root / "test")
