"""``clfusion tune``: the search space, the validation split that never touches test rows, the
study that resumes where it stopped, and ``bench --params``."""

from __future__ import annotations

import json

import numpy as np
import optuna
import pytest
from needs import has

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.experiment.prepare import prepare
from clfusion.experiment.validation import validation_view
from clfusion.tune import space as tune_space
from clfusion.tune import storage as tune_storage
from clfusion.tune import study as tune


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_parse_space_ranges_choices_and_fixed():
    space, fixed = tune_space.parse_space(
        [
            "threshold=0.3:0.95",
            "buffer_per_class=2:20",
            "floor=1e-5:1e-2:log",
            "mode=exact|paper",
            "layers=2",
            "beta=0.5",
        ]
    )
    assert space["threshold"] == {"type": "float", "low": 0.3, "high": 0.95, "log": False}
    assert space["buffer_per_class"] == {"type": "int", "low": 2, "high": 20, "log": False}
    assert space["floor"]["log"] and space["floor"]["type"] == "float"
    assert space["mode"] == {"type": "categorical", "choices": ["exact", "paper"]}
    assert fixed == {"layers": 2, "beta": 0.5}
    dists = tune_space.distributions(space)
    assert isinstance(dists["buffer_per_class"], optuna.distributions.IntDistribution)
    assert isinstance(dists["mode"], optuna.distributions.CategoricalDistribution)


@pytest.mark.parametrize(
    "items, message",
    [
        (["threshold=0.9:0.3"], "low < high"),
        (["floor=0:1:log"], "bounds > 0"),
        (["threshold=0.1:0.5:lin"], "only be 'log'"),
        (["threshold"], "takes name=low:high"),
        (["mode=exact|exact"], "repeated choice"),
        (["layers=2"], "nothing to tune"),
        (["threshold=0.1:0.2", "threshold=0.3:0.4"], "given twice"),
    ],
)
def test_parse_space_refuses(items, message):
    with pytest.raises(UsageError, match=message):
        tune_space.parse_space(items)


def test_validation_view_holds_no_test_row(digits_npz):
    source = registry.lookup("benchmarks", "folder").build(digits_npz)
    prepared = prepare(source, {1, 2}, progress=False)
    view = validation_view(prepared)
    assert "test rows unused" in view.notes[-1]
    for k in (1, 2):
        for real, val in zip(prepared.domains(k), view.domains(k), strict=True):
            train_rows = {r.tobytes() for r in real.X["train"]}
            test_rows = {r.tobytes() for r in real.X["test"]}
            val_test = {r.tobytes() for r in val.X["test"]}
            val_train = {r.tobytes() for r in val.X["train"]}
            assert val_test and val_train and not val_test & val_train
            assert val_test | val_train == train_rows and not (val_test | val_train) & test_rows
            assert len(val.y["test"]) + len(val.y["train"]) == len(real.y["train"])
            assert set(np.unique(val.y["test"])) == set(range(10))  # stratified
            if real.name == "voice":  # whole speakers are held out
                assert not set(val.groups["test"]) & set(val.groups["train"])


def test_tuning_never_reads_a_test_sample(digits_npz, monkeypatch, tmp_path):
    """Test features replaced by NaN: any prediction on them would raise; tuning must not care,
    and the objective must be the validation A_D, not the test A_D."""
    import clfusion.experiment.experiment as runner  # where Experiment.prepare finds it

    original = runner.prepare_draws
    calls = []

    def poisoned(*args, **kwargs):
        calls.append(1)
        draws = original(*args, **kwargs)
        for prepared in draws.distinct():
            for domains in prepared.features.values():
                for dom in domains:
                    dom.X["test"] = np.full_like(dom.X["test"], np.nan)
        return draws

    monkeypatch.setattr(runner, "prepare_draws", poisoned)
    job = tune.TuneJob(
        strategy="exfecam",
        benchmark="folder",
        data=str(digits_npz),
        space={"threshold": {"type": "float", "low": 0.5, "high": 0.99, "log": False}},
        fixed={},
        trials=2,
        seeds=1,
        experiences=5,
        batch_size=32,
        ssl={"protocol": "random", "labeled": 0.7, "domains": None},
        study="t",
        out=str(tmp_path),
    )
    best = tune.run(job, progress=False)
    assert calls, "tuning did not prepare through the poisoned preparation"
    assert best["complete_trials"] == 2 and 0 < best["value"] <= 100
    # and the poison is real: evaluating the real test rows fails
    draws = poisoned(registry.lookup("benchmarks", "folder").build(digits_npz), {2}, [0])
    prepared = draws.for_seed(0)
    from clfusion.core.errors import DataError
    from clfusion.experiment.loop import run_seed

    with pytest.raises(DataError, match="NaN"):
        run_seed(registry.lookup("strategies", "exfecam")(), prepared, 0, progress=False)


def _tune_argv(data, out, trials, *extra):
    return [
        "tune",
        "--strategy",
        "exfecam",
        "--data",
        str(data),
        "--param",
        "threshold=0.3:0.99",
        "--trials",
        str(trials),
        "--seeds",
        "1",
        "--ssl",
        "random",
        "--quiet",
        "--out",
        str(out),
        *extra,
    ]


def _journal_study(out, name="tune-exfecam-folder"):
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(out / "study.journal"))
    )
    return optuna.load_study(study_name=name, storage=storage)


def test_interrupted_study_resumes_and_continues_its_trial_count(
    digits_npz, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "tune"
    calls = {"n": 0}
    real = tune.evaluate

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(tune, "evaluate", interrupted)
    code, _, err = _run(capsys, *_tune_argv(digits_npz, out, 5))
    assert code == 130 and "interrupted" in err
    assert not (out / "best_params.json").exists()
    study = _journal_study(out)
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE", "FAIL"]
    first = [t.params["threshold"] for t in study.trials]
    monkeypatch.setattr(tune, "evaluate", real)
    code, stdout, err = _run(capsys, *_tune_argv(digits_npz, out, 5))
    assert code == 0, err
    study = _journal_study(out)
    states = [t.state.name for t in study.trials]
    assert states == ["COMPLETE", "COMPLETE", "FAIL", "COMPLETE", "COMPLETE", "COMPLETE"]
    assert [t.number for t in study.trials] == list(range(6))  # numbering continues
    resumed = [t.params["threshold"] for t in study.trials[3:]]
    assert not set(resumed) & set(first)  # the resumed sampler does not replay old points
    best = json.loads((out / "best_params.json").read_text())
    assert best["complete_trials"] == 5 and best["strategy"] == "exfecam"
    complete = [t for t in study.trials if t.state.name == "COMPLETE"]
    top = max(complete, key=lambda t: t.value)
    assert best["params"] == {"threshold": top.params["threshold"]} and best["trial"] == top.number
    assert "best of 5 trials" in stdout
    # a finished study: the same command runs nothing more
    code, _, _ = _run(capsys, *_tune_argv(digits_npz, out, 5))
    assert code == 0 and len(_journal_study(out).trials) == 6
    # other settings under the same study name are refused
    code, _, err = _run(capsys, *_tune_argv(digits_npz, out, 6, "--labeled", "0.5"))
    assert code == 2 and "other settings (ssl" in err


def test_bench_reads_best_params_and_param_wins(digits_npz, tmp_path, capsys):
    params = tmp_path / "best_params.json"
    params.write_text(
        json.dumps({"strategy": "exfecam", "params": {"threshold": 0.91, "mode": "paper"}})
    )
    out = tmp_path / "out"
    code, _, err = _run(
        capsys,
        "bench",
        "--strategy",
        "exfecam",
        "--data",
        str(digits_npz),
        "--seeds",
        "1",
        "--quiet",
        "--out",
        str(out),
        "--params",
        str(params),
        "--param",
        "mode=exact",
    )
    assert code == 0, err
    result = json.loads((out / "results.json").read_text())
    assert result["params"]["threshold"] == 0.91 and result["params"]["mode"] == "exact"
    assert result["ssl"] == {"protocol": "none"}
    flat = tmp_path / "flat.json"
    flat.write_text('{"threshold": 0.55}')
    code, _, err = _run(
        capsys,
        "bench",
        "--strategy",
        "exfecam",
        "--data",
        str(digits_npz),
        "--seeds",
        "1",
        "--quiet",
        "--out",
        str(out),
        "--force",
        "--params",
        str(flat),
    )
    assert (
        code == 0 and json.loads((out / "results.json").read_text())["params"]["threshold"] == 0.55
    )


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bench", "--strategy", "fecam", "--params", "{best}"], "strategy 'exfecam', not 'fecam'"),
        (["bench", "--strategy", "exfecam", "--params", "{missing}"], "no file"),
        (["bench", "--strategy", "exfecam", "--params", "{bad}"], "not a JSON file"),
        (["tune", "--strategy", "exfecam", "--param", "threshold=0.3:1.5"], "threshold is a"),
        (["tune", "--strategy", "exfecam", "--param", "speed=1:2"], "no parameter 'speed'"),
        (
            [
                "tune",
                "--strategy",
                "exfecam",
                "--param",
                "threshold=0.3:0.9",
                "--workers",
                "2",
                "--storage",
                "sqlite:///x.db",
            ],
            "cannot share an SQLite study",
        ),
        (
            ["tune", "--strategy", "exfecam", "--param", "threshold=0.3:0.9", "--trials", "0"],
            "at least 1",
        ),
        (
            [
                "tune",
                "--strategy",
                "exfecam",
                "--param",
                "threshold=0.3:0.9",
                "--storage",
                "postgresql://nobody@127.0.0.1:1/none",
            ],
            # without its driver, the storage is refused before any connection is tried
            "cannot open the study storage" if has("psycopg2") else "install clfusion[postgres]",
        ),
    ],
)
def test_bad_tune_and_params_arguments_exit_2(tmp_path, capsys, argv, message):
    best = tmp_path / "best.json"
    best.write_text(json.dumps({"strategy": "exfecam", "params": {"threshold": 0.5}}))
    bad = tmp_path / "bad.json"
    bad.write_text("{threshold: 0.5")
    paths = {"best": best, "missing": tmp_path / "none.json", "bad": bad}
    argv = [a.format(**paths) for a in argv] + ["--quiet"]
    if argv[0] == "tune":
        argv += ["--out", str(tmp_path / "t")]
    code, _, err = _run(capsys, *argv)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_two_local_workers_share_the_journal_study(digits_npz, tmp_path, capsys):
    out = tmp_path / "tune"
    code, _, err = _run(capsys, *_tune_argv(digits_npz, out, 6, "--workers", "2"))
    assert code == 0, err
    study = _journal_study(out)
    complete = [t for t in study.trials if t.state.name == "COMPLETE"]
    assert len(complete) == 6  # never one past the target (issue 35: two workers made 41 of 40)
    assert len({t.params["threshold"] for t in complete}) == len(complete)
    assert len({t.user_attrs["worker"] for t in complete}) == 2


def test_workers_share_the_threads_instead_of_multiplying_them():
    from clfusion.core.threads import per_worker

    assert per_worker(4, 2) == 2 and per_worker(2, 2) == 1
    assert per_worker(1, 3) == 1  # never below one


def test_a_study_resumed_with_another_thread_count_is_refused(tmp_path):
    """Pre-trained features depend on the thread count, so it is one of the study's settings."""
    import dataclasses

    job = tune.TuneJob(
        strategy="exfecam",
        benchmark="folder",
        data=None,
        space={"threshold": {"type": "float", "low": 0.5, "high": 0.99, "log": False}},
        fixed={},
        trials=1,
        seeds=1,
        experiences=None,
        batch_size=32,
        study="threads",
        out=str(tmp_path),
        threads=1,
    )
    tune.open_study(job, 0)
    tune.open_study(job, 0)  # the same settings resume
    with pytest.raises(UsageError, match="other settings.*threads"):
        tune.open_study(dataclasses.replace(job, threads=2), 0)


@pytest.mark.slow
def test_a_trial_of_a_killed_worker_is_failed_and_retried(digits_npz, tmp_path, capsys):
    """A real worker process killed with SIGKILL mid-trial leaves its trial RUNNING; the next
    start on this machine marks it FAIL and runs its parameters again as a new trial."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "tune"
    url = f"sqlite:///{tmp_path / 'study.db'}"
    argv = _tune_argv(digits_npz, out, 3, "--storage", url, "--study", "s")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CLFUSION_CACHE": str(tmp_path / "cache")}
    proc = subprocess.Popen([sys.executable, "-m", "clfusion.cli", *argv], env=env,
                            stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)  # fmt: skip
    running, end = [], time.monotonic() + 120
    while not running and time.monotonic() < end and proc.poll() is None:
        time.sleep(0.05)
        try:
            study = optuna.load_study(study_name="s", storage=url)
        except Exception:  # the study is not created yet
            continue
        running = [
            t for t in study.trials if t.state.name == "RUNNING" and "worker" in t.user_attrs
        ]
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(60) == -signal.SIGKILL and running
    killed = running[0].number
    study = optuna.load_study(study_name="s", storage=url)
    assert study.trials[killed].state.name == "RUNNING"  # nobody could record its end
    code, _, err = _run(capsys, *argv)
    assert code == 0 and f"trial {killed} was left RUNNING by a killed worker" in err
    trials = optuna.load_study(study_name="s", storage=url).trials
    assert trials[killed].state.name == "FAIL"
    retry = [t for t in trials if t.user_attrs.get("retry_of") == killed]
    assert len(retry) == 1 and retry[0].state.name == "COMPLETE"
    assert retry[0].params == trials[killed].params
    assert not [t for t in trials if t.state.name == "RUNNING"]
    assert len([t for t in trials if t.state.name == "COMPLETE"]) == 3


def test_a_database_trial_without_heartbeat_is_failed_and_retried(tmp_path, monkeypatch):
    """A trial of a worker on another machine (not a process this one can look at) that
    stopped beating is failed by the next reap, and its parameters are queued once more."""
    import time

    monkeypatch.setattr(tune_storage, "HEARTBEAT_S", 1)
    monkeypatch.setattr(tune_storage, "GRACE_S", 1)
    storage, _ = tune_storage.open_storage(f"sqlite:///{tmp_path / 'db.sqlite'}", tmp_path)
    study = optuna.create_study(storage=storage, study_name="s", direction="maximize")
    dists = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
    with pytest.warns(UserWarning, match="Heartbeat"):
        trial = study.ask(dists)
    trial.set_user_attr("worker", "another-machine:1")
    with tune_storage.heartbeat(storage, study, trial):  # beats, then the worker "dies"
        time.sleep(0.2)
    assert tune_storage.reap_dead_trials(study) == []  # beat 0.2 s ago: alive
    time.sleep(2.5)
    assert tune_storage.reap_dead_trials(study) == [trial.number]
    trials = study.get_trials(deepcopy=False)
    assert trials[trial.number].state.name == "FAIL"
    waiting = [t for t in trials if t.state.name == "WAITING"]
    assert len(waiting) == 1 and waiting[0].params == trials[trial.number].params


@pytest.mark.slow
def test_tuning_succeeds_when_a_local_worker_is_killed(digits_npz, tmp_path):
    """``--workers 2`` with worker 1 killed (SIGKILL) mid-trial: its trial is failed and
    retried, the command exits 0 with a warning naming the worker and writes best_params.json."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "tune"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CLFUSION_CACHE": str(tmp_path / "cache")}
    argv = _tune_argv(digits_npz, out, 4, "--workers", "2")
    proc = subprocess.Popen(
        [sys.executable, "-m", "clfusion.cli", *argv],
        env=env,
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    child, end = None, time.monotonic() + 120
    while child is None and time.monotonic() < end and proc.poll() is None:
        time.sleep(0.02)
        try:
            trials = _journal_study(out).trials
        except Exception:  # the study is not created yet
            continue
        pids = {
            int(t.user_attrs["worker"].rpartition(":")[2])
            for t in trials
            if t.state.name == "RUNNING" and "worker" in t.user_attrs
        }
        child = next(iter(pids - {proc.pid}), None)
    assert child is not None, "worker 1 never ran a trial"
    os.kill(child, signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert (
        "clfusion: warning: tuning worker 1 was killed (signal 9); its running trial was "
        "failed and retried" in err
    )
    trials = _journal_study(out).trials
    killed = [t for t in trials if t.user_attrs.get("worker", "").endswith(f":{child}")]
    assert any(t.state.name == "FAIL" for t in killed)
    assert not [t for t in trials if t.state.name == "RUNNING"]
    assert len([t for t in trials if t.state.name == "COMPLETE"]) >= 4
    best = json.loads((out / "best_params.json").read_text())
    assert best["complete_trials"] >= 4
