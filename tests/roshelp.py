"""A private roscore and the ``clfusion ros`` processes of a test, every one bounded in time.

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
