"""The smaller items of issue 35 (item 8): wrong argument types from Python are one line, not
``TypeError``/``AttributeError``; ``Model.fit`` without data is refused (it fitted av-digits
silently); two tune workers never complete one trial past ``--trials``; ``fit --out`` on a
read-only folder names the folder asked for; a killed holder's pid file names no one and the
next holder clears it; ``predict`` checks a row's extension as ``fit`` does."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from smallbundle import small_bundle

from clfusion import Experiment, Model
from clfusion.cli.main import main
from clfusion.core.errors import DataError, UsageError


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> tuple[Path, Path]:
    return small_bundle(tmp_path_factory.mktemp("small"))


PATH = "must be a path (str or pathlib.Path), got int"
WRONG = [
    (lambda: Experiment("exfecam", data=123), f"data {PATH}"),
    (lambda: Experiment("exfecam", out=5), f"out {PATH}"),
    (lambda: Experiment("exfecam", params=[1, 2]), "params must be a mapping of parameter"),
    (lambda: Model.load(None), "a model path must be a str or pathlib.Path, got NoneType"),
    (lambda: Model.fit("exfecam"), "fit needs data: data= (a folder or .npz), benchmark= or"),
    (lambda: Model.fit("exfecam", X=[[1.0]], y=["a"]), "X is one domain's samples: name the"),
]


@pytest.mark.parametrize("call, message", WRONG)
def test_wrong_arguments_are_one_line(call, message):
    with pytest.raises(UsageError) as raised:
        call()
    assert str(raised.value).startswith(message) and "\n" not in str(raised.value)


@pytest.mark.parametrize("other", [None, "path/to/model", 3])
def test_merging_something_that_is_not_a_model_is_one_line(saved, other):
    model = Model.load(saved[0])
    with pytest.raises(UsageError, match="merge takes models \\(Model.load\\(path\\) reads one\\)"):
        model.merge(other)


def test_two_workers_never_complete_a_trial_past_the_target(tmp_path, monkeypatch):
    """Two workers on one journal, trials of no cost: each asks as fast as it can, so the race
    the surplus check closes (both seeing 39 of 40 complete) is run many times over."""
    from clfusion.tune import study as tune

    monkeypatch.setattr(tune, "evaluate", lambda job, params, view, source: (50.0, {}))
    job = tune.TuneJob(
        strategy="exfecam", benchmark="folder", data=None,
        space={"threshold": {"type": "float", "low": 0.5, "high": 0.99, "log": False}},
        fixed={}, trials=40, seeds=1, experiences=None, batch_size=32, study="race",
        out=str(tmp_path), threads=1,
    )  # fmt: skip
    workers = [tune.Worker(job, w, progress=False) for w in range(2)]
    for worker in workers:
        worker.study = tune.open_study(job, worker.worker)[0]
    threads = [threading.Thread(target=w.loop) for w in workers]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    study = tune.open_study(job, 0)[0]
    states = [t.state.name for t in study.trials]
    assert states.count("COMPLETE") == 40 and states.count("RUNNING") == 0
    assert all(t.user_attrs.get("surplus") for t in study.trials if t.state.name == "FAIL")


def test_fit_out_on_a_read_only_folder_names_the_folder(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI runs as root; chmod would not stop root)")
    mount = tmp_path / "ro"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(mount)])
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        data = tmp_path / "s.npz"
        rng = np.random.default_rng(0)
        np.savez(data, X=rng.normal(size=(30, 4)), y=np.arange(30) % 3,
                 domain=np.array(["a"] * 30), group=np.array([""] * 30),
                 split=np.array(["train"] * 30))  # fmt: skip
        code = subprocess.run(
            [sys.executable, "-m", "clfusion", "fit", "--strategy", "exfecam", "--data",
             str(data), "--quiet", "--out", str(mount / "m")],
            capture_output=True, text=True,
        )  # fmt: skip
        assert code.returncode == 1 and code.stderr.strip() == (
            f"clfusion: error: {mount / 'm'}: Read-only file system; write elsewhere or make "
            "the file system writable"
        )
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_killed_holders_pid_file_names_no_one_and_goes_with_the_next_lock(tmp_path):
    from clfusion.model.locking import bundle_lock, holder, lock_path

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()  # a pid whose process is gone, as a SIGKILLed learn's
    pid_file = lock_path(tmp_path / "m").with_suffix(".lock.pid")
    pid_file.write_text(f"{child.pid}\n")
    assert holder(tmp_path / "m") == "another process"
    pid_file.write_text(f"{os.getpid()}\n")
    assert holder(tmp_path / "m") == f"pid {os.getpid()}"
    pid_file.write_text(f"{child.pid}\n")
    with bundle_lock(tmp_path / "m", wait=False):
        assert pid_file.read_text().strip() == str(os.getpid())
    assert not pid_file.exists()


def test_predict_checks_a_rows_extension(saved, tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (tmp_path / "manifest.csv").write_text(
        "path,label,modality,split,domain\na/x.png,0,features,test,a\n"
    )
    assert main(["predict", "--model", str(saved[0]), "--data", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        f"clfusion: error: {tmp_path / 'manifest.csv'} row 2: a/x.png has extension '.png', "
        "which modality 'features' does not load (it loads .npy)"
    )
    with pytest.raises(DataError, match="has extension '.png'"):
        Model.load(saved[0]).predict(tmp_path)
