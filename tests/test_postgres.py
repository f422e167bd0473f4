"""Two ``clfusion tune`` processes share one study on a real PostgreSQL server.

The server is a private cluster made with ``initdb`` in a temporary folder, listening on a free
loopback port, and stopped when the test ends (also when it fails). ``initdb`` refuses to run
as root, so as root the server runs as the ``postgres`` system user (created as
``clfusion-pg`` when there is none). The cluster lives under the system temporary folder, not
pytest's ``tmp_path``: pytest makes that folder private to the user running the tests, so the
server user could not enter it.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from clfusion.tune import storage as tune_storage


def _bindir() -> Path | None:
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(p.split("/")[4])
    )
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


def _server_user() -> str:
    for name in ("postgres", "clfusion-pg"):
        try:
            pwd.getpwnam(name)
            return name
        except KeyError:
            pass
    subprocess.run(
        ["useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", "clfusion-pg"],
        check=True,
    )
    return "clfusion-pg"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def postgres_url():
    bindir = _bindir()
    if bindir is None:
        pytest.skip("PostgreSQL server binaries (initdb, pg_ctl) are not installed")
    psycopg2 = pytest.importorskip("psycopg2")
    root = Path(tempfile.mkdtemp(prefix="clfusion-pg-"))
    data, log = root / "data", root / "server.log"
    as_server: list[str] = []
    if os.geteuid() == 0:
        user = _server_user()
        as_server = ["runuser", "-u", user, "--"]
        shutil.chown(root, user)
    subprocess.run(
        [
            *as_server,
            str(bindir / "initdb"),
            "-D",
            str(data),
            "-U",
            "clfusion",
            "-A",
            "trust",
            "-E",
            "UTF8",
        ],
        check=True,
        capture_output=True,
    )
    port = _free_port()
    options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1"
    ctl = [*as_server, str(bindir / "pg_ctl"), "-D", str(data)]
    subprocess.run(
        [*ctl, "-l", str(log), "-w", "-t", "60", "-o", options, "start"],
        check=True,
        capture_output=True,
    )
    try:
        conn = psycopg2.connect(host="127.0.0.1", port=port, user="clfusion", dbname="postgres")
        conn.autocommit = True
        with conn.cursor() as cur:
            cur.execute("CREATE DATABASE tune")
        conn.close()
        yield f"postgresql://clfusion@127.0.0.1:{port}/tune"
    finally:
        subprocess.run([*ctl, "-m", "fast", "-w", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def _load(url: str):
    import optuna

    storage, _ = tune_storage.open_storage(url, Path("."))
    return optuna.load_study(study_name="shared", storage=storage)


def _complete(url: str) -> list:
    try:
        return [t for t in _load(url).trials if t.state.name == "COMPLETE"]
    except KeyError:  # the study is not created yet
        return []


@pytest.mark.slow
def test_two_worker_processes_share_a_postgresql_study(postgres_url, digits_npz, tmp_path):
    def worker(name: str, trials: int, seed: int) -> subprocess.Popen:
        argv = [
            sys.executable,
            "-m",
            "clfusion.cli",
            "tune",
            "--strategy",
            "exfecam",
            "--data",
            str(digits_npz),
            "--param",
            "threshold=0.3:0.99",
            "--seeds",
            "1",
            "--ssl",
            "random",
            "--quiet",
            "--storage",
            postgres_url,
            "--study",
            "shared",
            "--trials",
            str(trials),
            "--sampler-seed",
            str(seed),
            "--out",
            str(tmp_path / name),
        ]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        return subprocess.Popen(
            argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )

    # A stops once the study holds 3 completed trials, B once it holds 6; B starts after A's
    # first trial, so A has at least one trial and B at least 6 - 3 = 3, whatever the timing.
    a = worker("a", 3, 0)
    deadline = time.monotonic() + 180
    while not _complete(postgres_url):
        assert a.poll() is None, a.communicate()[1]
        assert time.monotonic() < deadline, "worker A completed no trial in 180 s"
        time.sleep(0.2)
    b = worker("b", 6, 1)
    for proc in (a, b):
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    trials = _complete(postgres_url)
    assert 6 <= len(trials) <= 7
    host = socket.gethostname()
    by_worker = {t.user_attrs["worker"] for t in trials}
    assert by_worker == {f"{host}:{a.pid}", f"{host}:{b.pid}"}
    assert sorted(t.number for t in _load(postgres_url).trials) == list(
        range(len(_load(postgres_url).trials))
    )
    best = (tmp_path / "b" / "best_params.json").read_text()
    assert '"complete_trials": ' + str(len(trials)) in best
    assert "127.0.0.1" in best and "shared" in best
